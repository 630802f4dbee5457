"""Rescuer-team controllers: one protocol, several implementations."""

from fireevac.policies.base import NoRescuers, RandomTeam, TeamPolicy

__all__ = ["NoRescuers", "RandomTeam", "TeamPolicy"]
