"""fireevac: UAV-assisted fire evacuation in a partially observable city.

The TorchRL environments ``TorchEnv`` and ``TorchMultiAgentEnv`` import torch, so they are
loaded on first use (``fireevac.TorchEnv``); ``import fireevac`` does not import torch.
"""

from typing import Any

from fireevac._version import __version__
from fireevac.config import ConfigError, SimConfig
from fireevac.envs import JointEnv, VectorEnv, parallel_env
from fireevac.world.maps import CityMap, MapError, load_map
from fireevac.world.scenario import Scenario, derive_scenario, load_scenario

__all__ = [
    "CityMap",
    "ConfigError",
    "JointEnv",
    "MapError",
    "Scenario",
    "SimConfig",
    "TorchEnv",
    "TorchMultiAgentEnv",
    "VectorEnv",
    "__version__",
    "derive_scenario",
    "load_map",
    "load_scenario",
    "parallel_env",
]

_LAZY = {"TorchEnv": "fireevac.envs.torchrl_env", "TorchMultiAgentEnv": "fireevac.envs.torchrl_env"}
"""Exports loaded on first use (they import torch)."""


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'fireevac' has no attribute {name!r}")
