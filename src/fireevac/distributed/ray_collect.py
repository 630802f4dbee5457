"""Experience collection on Ray: ``fireevac train --set collector=ray --set num_collectors=N``.

``num_collectors`` Ray actors, one CPU each, on this machine or anywhere in a Ray cluster
(``ray_address``), each simulate ``num_envs / num_collectors`` of the training environments with
the package's own :class:`~fireevac.train.collector.RolloutCollector` and a copy of the network.
Before every batch the learner's weights go to all of them (one object in Ray's store), each
collects ``frames_per_batch / num_collectors`` frames, and the learner joins their ``[B_i, T + 1]``
batches along the environment dimension into the ``[B, T + 1]`` batch a local run collects (same
keys, same tail column) and merges their episode statistics.  PPO stays on-policy: collection and
updates alternate as in a local run, and the cluster's CPUs share the collection.

Why not TorchRL's ``torchrl.collectors.distributed.RayCollector``: it runs TorchRL's ``Collector``
in each actor and stacks what they return, so a Ray run would collect through other code than a
local run (the recurrent-state primer, the bootstrap tail column and the episode statistics of
:mod:`fireevac.train.collector` would have to be rebuilt around it).  Actors that run the local
collector keep one implementation of collection, whatever it becomes.

Each actor draws its episodes from its own seed (derived from the run's seed and its index) and
seeds PyTorch's sampling likewise, so the actors never repeat one another.  A run with
``collector=ray`` is reproducible for a given ``num_collectors``; it is not the same run as a local
one with the same seed (the environments are split among generators).  An actor that dies ends the
run with an error; ``fireevac train --resume`` continues it from its newest checkpoint.
"""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from fireevac.config import SimConfig
from fireevac.envs.torchrl_env import FireEvacTorchEnv
from fireevac.train.collector import EpisodeStats, RolloutCollector
from fireevac.train.config import TrainConfig


def actor_seed(seed: int, index: int) -> int:
    """The seed of collector actor ``index`` of a run whose iteration seed is ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


class CollectorActor:
    """What one Ray actor holds: ``num_envs`` environments, a copy of the network, a local collector."""

    def __init__(
        self, where: tuple[str, str, Any], model: Any, num_envs: int, frames_per_batch: int, seed: int
    ):  # fmt: skip
        """``where``: the map, the scenario and the ``SimConfig`` of the learner's run."""
        from fireevac.train.config import configure_threads

        configure_threads(1, 1)  # the actor reserved one CPU
        torch.manual_seed(seed)
        env = FireEvacTorchEnv(num_envs, *where, seed=seed)
        self.model = model  # a copy of the learner's network (the weights follow before every batch)
        self.collector = RolloutCollector(env, self.model, frames_per_batch)

    def collect(self, weights: dict[str, torch.Tensor]) -> tuple[TensorDictBase, EpisodeStats]:
        """Load the learner's weights, then collect one batch."""
        self.model.load_state_dict(weights)
        return self.collector.collect()

    def shutdown(self) -> None:
        """Release the collector."""
        self.collector.shutdown()


class RayRolloutCollector:
    """The :class:`~fireevac.train.collector.RolloutCollector` interface (``collect``, ``shutdown``,
    ``num_envs``, ``steps``, ``frames_per_batch``) over ``cfg.num_collectors`` Ray actors."""

    def __init__(self, cfg: TrainConfig, sim_config: SimConfig, model: Any, seed: int):
        from fireevac.distributed.cluster import RayConfig, require_ray, start_ray

        ray = require_ray("--set collector=ray")
        n = cfg.num_collectors
        self.model = model
        self.num_envs, self.frames_per_batch = cfg.num_envs, cfg.frames_per_batch
        self.steps = cfg.frames_per_batch // cfg.num_envs
        self._started = start_ray(RayConfig(address=cfg.ray_address), "--set collector=ray")
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < n:
            if self._started:
                ray.shutdown()
            raise ValueError(
                f"num_collectors ({n}) is more than the Ray cluster's {cpus} CPUs (one actor per CPU); "
                "lower num_collectors or add nodes"
            )
        remote = ray.remote(num_cpus=1, max_restarts=0)(CollectorActor)
        where, net = (cfg.map, cfg.scenario, sim_config), ray.put(model)
        self._actors = [
            remote.remote(where, net, cfg.num_envs // n, cfg.frames_per_batch // n, actor_seed(seed, i))
            for i in range(n)
        ]

    @torch.no_grad()
    def collect(self) -> tuple[TensorDictBase, EpisodeStats]:
        """One ``[num_envs, T + 1]`` batch, collected by all actors with the learner's current weights."""
        import ray

        weights = ray.put({k: v.detach().cpu() for k, v in self.model.state_dict().items()})
        parts = ray.get([a.collect.remote(weights) for a in self._actors])
        batch = torch.cat([b for b, _ in parts], 0)
        if batch.batch_size != (self.num_envs, self.steps + 1):
            raise RuntimeError(f"the Ray collectors returned a batch of shape {tuple(batch.batch_size)}")
        stats = EpisodeStats()
        for _, s in parts:
            for name in ("returns", "lengths", "intercepted", "capture_steps"):
                getattr(stats, name).extend(getattr(s, name))
        return batch, stats

    def shutdown(self) -> None:
        """Stop the actors (and the Ray this collector started)."""
        import ray

        if not ray.is_initialized():
            return
        with contextlib.suppress(Exception):  # an actor already lost is killed below all the same
            ray.get([a.shutdown.remote() for a in self._actors], timeout=60)
        for a in self._actors:
            ray.kill(a)
        self._actors = []
        if self._started:
            ray.shutdown()
