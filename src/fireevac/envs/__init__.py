"""Environment interfaces, all thin views over the one batched core ``fireevac.core.sim.Sim`` (spec section 5).

- :func:`parallel_env`: PettingZoo ``ParallelEnv``, one agent per rescuer.
- :class:`VectorEnv`: batched environments for trainers (Gymnasium's auto-reset modes, next-step by default).
- :class:`JointEnv`: Gymnasium ``Env`` acting with the team's joint action,
  also registered as ``gymnasium.make("fireevac/Joint-v0")``.
- ``fireevac.envs.torchrl_env``: the TorchRL environments ``TorchEnv`` and
  ``TorchMultiAgentEnv`` (imported on use: they import torch; also ``fireevac.TorchEnv``).

Conventions of all of them: docs/interfaces.md.
"""

from fireevac.envs.gym_env import GYM_ID, JointEnv, register
from fireevac.envs.pettingzoo_env import FireEvacParallelEnv, parallel_env
from fireevac.envs.vector import VectorEnv

register()

__all__ = ["GYM_ID", "FireEvacParallelEnv", "JointEnv", "VectorEnv", "parallel_env"]
