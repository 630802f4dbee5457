"""Rescuer-team controllers: one protocol, several implementations, and the registry
(:mod:`fireevac.policies.registry`) that builds them by name or checkpoint path."""

from fireevac.policies.base import NoRescuers, RandomTeam, TeamPolicy
from fireevac.policies.scripted import ScriptedConfig, ScriptedTeam

__all__ = ["NoRescuers", "RandomTeam", "ScriptedConfig", "ScriptedTeam", "TeamPolicy"]
