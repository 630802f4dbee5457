"""A CleanRL-style single-file PPO on ``fireevac.VectorEnv`` (continuous actions, Gaussian policy).

    python examples/cleanrl_ppo.py --total-steps 50000 --out runs/cleanrl

The structure of CleanRL's ``ppo_continuous_action.py``: Gymnasium's vector wrappers around a
vector env (``FlattenObservation``, ``RecordEpisodeStatistics``, ``ClipAction`` on an action
rescaled to [-1, 1]; ``--obs vector``: the observation vector alone instead of the flattened
vector and grid), a rollout buffer of ``num_steps`` x ``num_envs``, GAE and the clipped
objective, logging ``info["episode"]`` where ``info["_episode"]`` is set.  Writes
``episodes.csv`` (step, return, length and interception of every finished episode) and
``summary.json`` to ``--out``.  ``--time-budget`` stops collecting after that many seconds;
``--eval-episodes N`` then plays the deterministic policy (the Gaussian's mean) and uniformly
random actions on the same N episode seeds of the training distribution (Env-I) and adds both
win rates (interceptions) to the summary.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium.wrappers import vector as vw
from torch import nn
from torch.distributions import Normal

import fireevac
from fireevac.core.outcome import OUTCOME_NAMES

INTERCEPTED = OUTCOME_NAMES.index("intercepted")


def make_envs(num_envs: int, seed: int, obs: str = "all"):
    envs = fireevac.VectorEnv(num_envs, seed=seed)  # next-step auto-reset, as Gymnasium's default
    if obs == "vector":  # the observation vector alone: a much smaller network input than the grid's
        space = envs.single_observation_space["vector"]
        envs = vw.TransformObservation(envs, lambda o: o["vector"], gym.vector.utils.batch_space(space, num_envs))
        envs.single_observation_space = space
    else:
        envs = vw.FlattenObservation(envs)
    envs = vw.RecordEpisodeStatistics(envs)
    envs = vw.RescaleAction(envs, np.float32(-1), np.float32(1))
    return vw.ClipAction(envs)


def win_rate(envs, policy, episodes: int, seed: int) -> float:
    """Share of the first episodes of ``episodes`` envs (seeds ``seed``, ``seed + 1``, ...) that
    end in an interception, each env acting by ``policy(obs) -> actions`` until its episode ends."""
    obs, _ = envs.reset(seed=seed)
    ended, won = np.zeros(episodes, dtype=bool), np.zeros(episodes, dtype=bool)
    while not ended.all():
        obs, _, term, trunc, infos = envs.step(policy(obs))
        new = (term | trunc) & ~ended
        won[new] = infos["outcome"][new] == INTERCEPTED
        ended |= new
    return float(won.mean())


def layer(n_in: int, n_out: int, std: float = np.sqrt(2)) -> nn.Linear:
    lin = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(lin.weight, std)
    nn.init.constant_(lin.bias, 0.0)
    return lin


class Agent(nn.Module):
    def __init__(self, n_obs: int, n_act: int, hidden: int = 64):
        super().__init__()
        self.critic = nn.Sequential(
            layer(n_obs, hidden), nn.Tanh(), layer(hidden, hidden), nn.Tanh(), layer(hidden, 1, 1.0)
        )
        self.actor_mean = nn.Sequential(
            layer(n_obs, hidden), nn.Tanh(), layer(hidden, hidden), nn.Tanh(), layer(hidden, n_act, 0.01)
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, n_act))

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x)

    def act(self, x: torch.Tensor, action: torch.Tensor | None = None):
        mean = self.actor_mean(x)
        dist = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(1), dist.entropy().sum(1), self.critic(x)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--total-steps", type=int, default=200_000, help="environment steps (all envs together)")
    p.add_argument("--out", type=Path, required=True, help="folder for episodes.csv and summary.json")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--num-steps", type=int, default=128, help="rollout length per env")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument(
        "--obs", choices=["all", "vector"], default="all", help="the policy's input: vector and grid, or the vector"
    )
    p.add_argument("--time-budget", type=float, default=None, help="seconds after which no new rollout starts")
    p.add_argument("--eval-episodes", type=int, default=0, help="Env-I episodes for the final win rates")
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    gamma, lam, clip, epochs, minibatches, ent_coef, vf_coef = 0.99, 0.95, 0.2, 4, 4, 0.0, 0.5
    torch.manual_seed(a.seed)

    envs = make_envs(a.num_envs, a.seed, a.obs)
    n_obs, n_act = envs.single_observation_space.shape[0], envs.single_action_space.shape[0]
    agent = Agent(n_obs, n_act)
    opt = torch.optim.Adam(agent.parameters(), lr=a.lr, eps=1e-5)
    N, T = a.num_envs, a.num_steps
    obs_b = torch.zeros(T, N, n_obs)
    act_b = torch.zeros(T, N, n_act)
    logp_b, rew_b, done_b, val_b = (torch.zeros(T, N) for _ in range(4))

    episodes = []
    obs, _ = envs.reset(seed=a.seed)
    next_obs, next_done = torch.as_tensor(obs, dtype=torch.float32), torch.zeros(N)
    step, start = 0, time.monotonic()
    for _ in range(max(1, a.total_steps // (N * T))):
        if a.time_budget is not None and step and time.monotonic() - start > a.time_budget:
            break
        for t in range(T):
            step += N
            obs_b[t], done_b[t] = next_obs, next_done
            with torch.no_grad():
                action, logp, _, value = agent.act(next_obs)
            act_b[t], logp_b[t], val_b[t] = action, logp, value.flatten()
            obs, reward, term, trunc, infos = envs.step(action.numpy())
            rew_b[t] = torch.as_tensor(reward, dtype=torch.float32)
            next_obs = torch.as_tensor(obs, dtype=torch.float32)
            next_done = torch.as_tensor(np.logical_or(term, trunc), dtype=torch.float32)
            if "episode" in infos:
                for i in np.flatnonzero(infos["_episode"]):
                    won = int(infos["outcome"][i] == INTERCEPTED)
                    episodes.append((step, float(infos["episode"]["r"][i]), int(infos["episode"]["l"][i]), won))
        with torch.no_grad():  # GAE; with next-step auto-reset the step after an end is not part of an episode
            next_value = agent.value(next_obs).flatten()
            adv = torch.zeros(T, N)
            last = torch.zeros(N)
            for t in reversed(range(T)):
                nonterminal = 1.0 - (next_done if t == T - 1 else done_b[t + 1])
                nv = next_value if t == T - 1 else val_b[t + 1]
                delta = rew_b[t] + gamma * nv * nonterminal - val_b[t]
                last = delta + gamma * lam * nonterminal * last
                adv[t] = last
            ret = adv + val_b
        valid = (1.0 - done_b).reshape(-1).bool()  # drop the reset transitions of next-step auto-reset
        b_obs, b_act = obs_b.reshape(-1, n_obs)[valid], act_b.reshape(-1, n_act)[valid]
        b_logp, b_adv, b_ret = logp_b.reshape(-1)[valid], adv.reshape(-1)[valid], ret.reshape(-1)[valid]
        idx = np.arange(len(b_obs))
        for _ in range(epochs):
            np.random.default_rng(step).shuffle(idx)
            for mb in np.array_split(idx, minibatches):
                _, logp, ent, value = agent.act(b_obs[mb], b_act[mb])
                ratio = (logp - b_logp[mb]).exp()
                adv_mb = (b_adv[mb] - b_adv[mb].mean()) / (b_adv[mb].std() + 1e-8)
                pg = torch.max(-adv_mb * ratio, -adv_mb * ratio.clamp(1 - clip, 1 + clip)).mean()
                v_loss = 0.5 * ((value.flatten() - b_ret[mb]) ** 2).mean()
                loss = pg - ent_coef * ent.mean() + vf_coef * v_loss
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
                opt.step()

    with (a.out / "episodes.csv").open("w") as f:
        f.write("step,return,length,intercepted\n")
        f.writelines(f"{s},{r},{n},{w}\n" for s, r, n, w in episodes)
    returns = [e[1] for e in episodes]
    summary = {
        "library": "cleanrl-style",
        "steps": step,
        "seconds": round(time.monotonic() - start, 1),
        "episodes": len(episodes),
        "mean_return_last_20": float(np.mean(returns[-20:])) if returns else None,
        "intercepted_share": float(np.mean([e[3] for e in episodes])) if episodes else None,
    }
    if a.eval_episodes:
        rng = np.random.default_rng(a.seed)
        evals = make_envs(a.eval_episodes, 0, a.obs)
        with torch.no_grad():
            mean = lambda o: agent.actor_mean(torch.as_tensor(o, dtype=torch.float32)).numpy()  # noqa: E731
            summary["eval_win_rate"] = win_rate(evals, mean, a.eval_episodes, seed=0)
        uniform = lambda o: rng.uniform(-1.0, 1.0, (len(o), n_act)).astype(np.float32)  # noqa: E731
        summary["eval_random_win_rate"] = win_rate(evals, uniform, a.eval_episodes, seed=0)
        summary["eval_episodes"] = a.eval_episodes
    (a.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
