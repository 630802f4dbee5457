"""fireevac: UAV-assisted fire evacuation in a partially observable city."""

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
    "VectorEnv",
    "__version__",
    "derive_scenario",
    "load_map",
    "load_scenario",
    "parallel_env",
]
