"""fireevac: UAV-assisted fire evacuation in a partially observable city.

The TorchRL environments ``TorchEnv`` and ``TorchMultiAgentEnv`` import torch, so they are
loaded on first use (``fireevac.TorchEnv``); ``import fireevac`` does not import torch, and the
environments, the scripted team and the simulator run without it (torch comes with the ``[train]`` extra).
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

        from fireevac.cliutil import TRAIN_EXTRA, TRAIN_EXTRA_INSTALL

        try:
            module = importlib.import_module(_LAZY[name])
        except ModuleNotFoundError as exc:
            if exc.name is None or exc.name.partition(".")[0] not in TRAIN_EXTRA:
                raise
            raise ModuleNotFoundError(
                f"fireevac.{name} needs {exc.name}, which fireevac's base install leaves out: "
                f"{TRAIN_EXTRA_INSTALL} (torch, TorchRL, TensorDict)",
                name=exc.name,
            ) from exc
        return getattr(module, name)
    raise AttributeError(f"module 'fireevac' has no attribute {name!r}")
