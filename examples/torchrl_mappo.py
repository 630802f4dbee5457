"""Multi-agent PPO (MAPPO) with TorchRL on ``fireevac.TorchMultiAgentEnv``.

    python examples/torchrl_mappo.py --total-steps 50000 --out runs/mappo

The recipe of TorchRL's multi-agent PPO tutorial, one policy and one centralized critic per
group (``"hlr"``, ``"llr"``): ``MultiAgentMLP`` actors with shared parameters over the agents
of a group, a ``TanhNormal`` over the group's action bounds, critics that see every agent of
their group, GAE and ``ClipPPOLoss`` on the group's keys.  The actors read the observation
vector only.  Writes ``summary.json`` (steps, episodes, mean return and interception share
of the episodes that ended) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import fireevac
from fireevac.core.outcome import OUTCOME_NAMES


def group_modules(env, group: str):
    """The actor and the centralized critic of ``group``."""
    n, V = len(env.group_map[group]), env.sim.vector_size
    spec = env.full_action_spec[group, "action"]
    width = spec.shape[-1]
    net = torch.nn.Sequential(
        MultiAgentMLP(V, 2 * width, n, centralized=False, share_params=True, depth=2, num_cells=64),
        NormalParamExtractor(),
    )
    obs = (group, "observation", "vector")
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=[obs], out_keys=[(group, "loc"), (group, "scale")]),
        spec=spec,
        in_keys=[(group, "loc"), (group, "scale")],
        out_keys=[(group, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low[0], "high": spec.space.high[0]},  # one env's bounds
        return_log_prob=True,
        log_prob_key=(group, "sample_log_prob"),
    )
    critic = TensorDictModule(
        MultiAgentMLP(V, 1, n, centralized=True, share_params=True, depth=2, num_cells=64),
        in_keys=[obs],
        out_keys=[(group, "state_value")],
    )
    return actor, critic


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--total-steps", type=int, default=200_000, help="environment steps (all envs together)")
    p.add_argument("--out", type=Path, required=True, help="folder for summary.json")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--num-steps", type=int, default=128, help="rollout length per env")
    p.add_argument("--epochs", type=int, default=4)
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(a.seed)

    env = fireevac.TorchMultiAgentEnv(a.num_envs, seed=a.seed)
    groups = list(env.group_map)
    modules = {g: group_modules(env, g) for g in groups}
    policy = TensorDictSequential(*(actor for actor, _ in modules.values()))
    losses, advantages = {}, {}
    for g, (actor, critic) in modules.items():
        keys = {"value": (g, "state_value"), "done": (g, "done"), "terminated": (g, "terminated")}
        loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.0, normalize_advantage=True)
        loss.set_keys(reward=(g, "reward"), action=(g, "action"), sample_log_prob=(g, "sample_log_prob"), **keys)
        losses[g] = loss
        advantages[g] = GAE(gamma=0.99, lmbda=0.95, value_network=critic)
        advantages[g].set_keys(reward=(g, "reward"), **keys)
    params = [q for loss in losses.values() for q in loss.parameters()]
    opt = torch.optim.Adam(params, lr=3e-4)

    steps, returns, outcomes = 0, [], []
    td = env.reset()
    for _ in range(max(1, a.total_steps // (a.num_envs * a.num_steps))):
        with torch.no_grad():
            data = env.rollout(a.num_steps, policy=policy, tensordict=td, auto_reset=False, break_when_any_done=False)
            td = env.step_mdp(data[:, -1])  # TorchRL resets the finished envs at the next rollout step
            td = env.reset(td.set("_reset", td["done"].clone())) if td["done"].any() else td
            for g in groups:
                advantages[g](data)
        steps += a.num_envs * a.num_steps
        ended = data["next", "done"].squeeze(-1)
        returns += data["next", "info", "episode_return"][ended].flatten().tolist()
        outcomes += data["next", "info", "outcome"][ended].flatten().tolist()
        flat = data.reshape(-1)
        for _ in range(a.epochs):
            for mb in torch.randperm(flat.shape[0]).split(max(1, flat.shape[0] // 4)):
                batch = flat[mb]
                total = 0.0
                for loss in losses.values():
                    out = loss(batch)
                    total = total + out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                opt.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(params, 1.0)
                opt.step()

    intercepted = OUTCOME_NAMES.index("intercepted")
    summary = {
        "library": "torchrl",
        "steps": steps,
        "episodes": len(returns),
        "mean_return_last_20": sum(returns[-20:]) / len(returns[-20:]) if returns else None,
        "intercepted_share": sum(o == intercepted for o in outcomes) / len(outcomes) if outcomes else None,
    }
    (a.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
