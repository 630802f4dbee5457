"""Rescuer-team controllers: one protocol, several implementations."""

from fireevac.policies.base import NoRescuers, RandomTeam, TeamPolicy
from fireevac.policies.scripted import ScriptedConfig, ScriptedTeam

__all__ = ["NoRescuers", "RandomTeam", "ScriptedConfig", "ScriptedTeam", "TeamPolicy"]
