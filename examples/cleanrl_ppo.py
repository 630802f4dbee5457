"""A CleanRL-style single-file PPO on ``fireevac.VectorEnv`` (continuous actions, Gaussian policy).

    python examples/cleanrl_ppo.py --total-steps 5000000 --time-budget 900 --eval-episodes 200 --out runs/cleanrl

The structure of CleanRL's ``ppo_continuous_action.py`` and ``ppo_atari.py``: Gymnasium's vector
wrappers around a vector env (``RecordEpisodeStatistics``, ``ClipAction`` on an action rescaled to
[-1, 1]), a rollout buffer of ``num_steps`` x ``num_envs``, GAE and the clipped objective, logging
``info["episode"]`` where ``info["_episode"]`` is set.  The network is a feed-forward
actor-critic with a shared trunk: a small convolution over the grid (CleanRL's Atari encoder,
scaled down) and an MLP over the vector.

What makes it learn within minutes, beyond plain CleanRL (each computed here, from the
observations only; docs/interfaces.md, "Library by library"):

- a **search memory** (``SearchMemory``): where the evacuee was last seen and how many steps ago
  (a grid channel and, per rescuer, its offset and bearing), and how long ago every cell was last
  in a field of view (a grid channel), updated with every observation and reset with every
  episode.  The observation holds the evacuee only while a rescuer sees it, and a feed-forward
  network cannot remember;
- the previous action as an input (zero at an episode start);
- a small initial action noise (``--init-std``, the Gaussian's std in the [-1, 1] action space) and a
  **noise anneal**: from ``--anneal-start`` of the run (the larger of the step and the time
  fraction) a cap on the std falls geometrically from ``--anneal-from`` to ``--anneal-to``, so that
  the deterministic policy (the mean) is what was trained at the end;
- 64 envs x 64 steps per batch, 4 epochs of 2 minibatches, lr 1e-3, rewards scaled by 0.1 for the
  critic.

Writes ``episodes.csv`` (step, seconds, return, length and interception of every finished
episode) and ``summary.json`` to ``--out``.  ``--time-budget S`` stops before a batch that would
end after S seconds; ``--eval-episodes N`` then plays the deterministic policy (the Gaussian's mean) and
uniformly random actions on the same N episode seeds of the training distribution (Env-I) and
adds both win rates (interceptions) to the summary.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import torch
from gymnasium.wrappers import vector as vw
from torch import nn
from torch.distributions import Normal

import fireevac

INTERCEPTED = 1  # info["outcome"] of an interception (fireevac.core.outcome.OUTCOME_NAMES)
TERRAIN = 4  # the grid's first channels: terrain types I..IV, the same in every step of one map
HORIZON, SPREAD = 50.0, 0.5  # memory: steps until "long ago" saturates; growth of the sighting blob per step


def make_envs(num_envs: int, seed: int):
    envs = fireevac.VectorEnv(num_envs, seed=seed)  # next-step auto-reset, as Gymnasium's default
    envs = vw.RecordEpisodeStatistics(envs)
    envs = vw.RescaleAction(envs, np.float32(-1), np.float32(1))
    return vw.ClipAction(envs)


class SearchMemory:
    """What a search team remembers, from the observations alone, for B envs.

    The observation's layout (docs/interfaces.md, "Spaces and dtypes"): the vector holds per rescuer
    (row, col) in [0, 1] and (cos, sin) of its heading, per evacuee (visible, row, col, cos, sin),
    then t / T_max; the grid's channels are the 4 terrain types, one field of view per rescuer and
    the fire seen.  So M = channels - 5 and N = (len(vector) - 1 - 4 M) / 5."""

    def __init__(self, vector_size: int, grid_shape: tuple[int, int, int]):
        C, self.H, self.W = grid_shape
        self.M = C - TERRAIN - 1
        self.N = (vector_size - 1 - 4 * self.M) // 5
        self.span = torch.tensor([self.H - 1.0, self.W - 1.0])
        self.rows = torch.arange(self.H, dtype=torch.float32).view(1, 1, self.H, 1)
        self.cols = torch.arange(self.W, dtype=torch.float32).view(1, 1, 1, self.W)
        self.vector_size = 4 * self.N + 6 * self.M * self.N
        self.grid_channels = 2

    def reset(self, batch: int) -> None:
        self.age = torch.zeros(batch)
        self.viewed_at = torch.full((batch, self.H, self.W), -math.inf)
        self.last_pos = torch.zeros(batch, self.N, 2)
        self.last_age = torch.full((batch, self.N), -math.inf)

    def update(self, vector: torch.Tensor, grid: torch.Tensor, is_init: torch.Tensor):
        """Take one step's observation (``is_init``: the first of an episode); return the memory's
        ``(vector [B, K], grid [B, 2, H, W])``."""
        B, M, N = vector.shape[0], self.M, self.N
        self.age = torch.where(is_init, 0.0, self.age + 1)
        self.viewed_at = torch.where(is_init.view(B, 1, 1), -math.inf, self.viewed_at)
        self.last_age = torch.where(is_init.view(B, 1), -math.inf, self.last_age)
        in_view = grid[:, TERRAIN : TERRAIN + M].amax(1) > 0
        self.viewed_at = torch.where(in_view, self.age.view(B, 1, 1), self.viewed_at)
        evac = vector[:, 4 * M : 4 * M + 5 * N].reshape(B, N, 5)
        visible = evac[..., 0] > 0.5
        self.last_pos = torch.where(visible.unsqueeze(-1), evac[..., 1:3] * self.span, self.last_pos)
        self.last_age = torch.where(visible, self.age.view(B, 1), self.last_age)

        seen = torch.isfinite(self.last_age)
        since = torch.where(seen, self.age.view(B, 1) - self.last_age, 0.0)
        stale = ((self.age.view(B, 1, 1) - self.viewed_at) / HORIZON).clamp(0, 1)  # never viewed: 1
        sigma = (1.0 + SPREAD * since).view(B, N, 1, 1)
        d2 = (self.rows - self.last_pos[..., 0].view(B, N, 1, 1)) ** 2 + (
            self.cols - self.last_pos[..., 1].view(B, N, 1, 1)
        ) ** 2
        blob = (torch.exp(-d2 / (2 * sigma**2)) * seen.view(B, N, 1, 1)).amax(1)
        last = (self.last_pos / self.span).unbind(-1)
        per_evacuee = torch.stack([seen.float(), (since / HORIZON).clamp(max=1), *last], -1)
        # the last sighting seen from each rescuer: offset, distance, and the bearing in the actions'
        # convention (x = col east, y = -row north)
        rescuers = vector[:, : 4 * M].reshape(B, M, 1, 4)[..., :2] * self.span
        d = (self.last_pos.view(B, 1, N, 2) - rescuers) * seen.view(B, 1, N, 1)
        dist = d.norm(dim=-1, keepdim=True)
        bearing = torch.atan2(-d[..., :1], d[..., 1:2])
        polar = torch.cat([bearing.cos(), bearing.sin(), bearing / math.pi], -1) * (dist > 0)
        scale = max(self.H, self.W)
        relative = torch.cat([d / scale, dist / scale, polar], -1)
        features = torch.cat([(per_evacuee * seen.unsqueeze(-1)).reshape(B, -1), relative.reshape(B, -1)], -1)
        return features, torch.stack([blob, stale], 1)


def layer(n_in: int, n_out: int, std: float = np.sqrt(2)) -> nn.Linear:
    lin = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(lin.weight, std)
    nn.init.constant_(lin.bias, 0.0)
    return lin


class Agent(nn.Module):
    def __init__(self, n_vector: int, grid_shape: tuple[int, int, int], n_act: int, init_std: float):
        super().__init__()
        c, h, w = grid_shape
        conv = nn.Conv2d(c, 8, 5, stride=5)  # cuts the map into 5 x 5 patches
        nn.init.orthogonal_(conv.weight, np.sqrt(2))
        nn.init.constant_(conv.bias, 0.0)
        self.cnn = nn.Sequential(conv, nn.ReLU(), nn.Flatten())
        n_flat = self.cnn(torch.zeros(1, c, h, w)).shape[1]
        self.grid_fc = nn.Sequential(layer(n_flat, 64), nn.ReLU())
        self.vec_fc = nn.Sequential(layer(n_vector, 64), nn.ReLU())
        self.actor_mean = nn.Sequential(layer(128, 64), nn.Tanh(), layer(64, n_act, 0.01))
        self.critic = nn.Sequential(layer(128, 64), nn.Tanh(), layer(64, 1, 1.0))
        self.actor_logstd = nn.Parameter(torch.full((1, n_act), math.log(init_std)))

    def trunk(self, vector: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.vec_fc(vector), self.grid_fc(self.cnn(grid))], 1)

    def value(self, vector: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
        return self.critic(self.trunk(vector, grid))

    def act(self, vector, grid, max_std: float, action=None):
        h = self.trunk(vector, grid)
        mean = self.actor_mean(h)
        std = self.actor_logstd.clamp(max=math.log(max_std)).expand_as(mean).exp()
        dist = Normal(mean, std)
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(1), dist.entropy().sum(1), self.critic(h), mean


class Inputs:
    """The network's inputs from the raw observations of B envs: the vector, the memory's vector and
    the previous action (zero at an episode start); the grid's non-terrain channels and the memory's."""

    def __init__(self, batch: int, vector_size: int, grid_shape: tuple[int, int, int], n_act: int):
        self.memory = SearchMemory(vector_size, grid_shape)
        self.memory.reset(batch)
        self.prev = torch.zeros(batch, n_act)
        self.vector_size = vector_size + self.memory.vector_size + n_act
        self.grid_shape = (grid_shape[0] - TERRAIN + self.memory.grid_channels, *grid_shape[1:])

    def __call__(self, obs: dict, is_init: torch.Tensor):
        vector, grid = torch.as_tensor(obs["vector"]), torch.as_tensor(obs["grid"])
        mem_vector, mem_grid = self.memory.update(vector, grid, is_init)
        prev = torch.where(is_init.view(-1, 1), 0.0, self.prev)
        return torch.cat([vector, mem_vector, prev], 1), torch.cat([grid[:, TERRAIN:].float(), mem_grid], 1)


def win_rate(envs, agent: Agent | None, episodes: int, seed: int, rng: np.random.Generator) -> float:
    """Share of the first episodes of ``episodes`` envs (seeds ``seed``, ``seed + 1``, ...) that end in an
    interception, each env acting by the agent's mean action (``agent=None``: uniformly random
    actions) until its episode ends."""
    obs, _ = envs.reset(seed=seed)
    n_act = envs.single_action_space.shape[0]
    inputs = Inputs(episodes, *obs["vector"].shape[1:], obs["grid"].shape[1:], n_act)
    ended, won = np.zeros(episodes, dtype=bool), np.zeros(episodes, dtype=bool)
    is_init, final = torch.ones(episodes, dtype=torch.bool), torch.zeros(episodes, dtype=torch.bool)
    while not ended.all():
        if agent is None:
            action = rng.uniform(-1.0, 1.0, (episodes, n_act)).astype(np.float32)
        else:
            with torch.no_grad():
                vector, grid = inputs(obs, is_init)
                action = agent.actor_mean(agent.trunk(vector, grid)).clamp(-1, 1)
                inputs.prev = action
                action = action.numpy()
        obs, _, term, trunc, infos = envs.step(action)
        done = term | trunc
        new = done & ~ended
        won[new] = infos["outcome"][new] == INTERCEPTED
        ended |= new
        is_init, final = final, torch.as_tensor(done)
    return float(won.mean())


def noise_cap(frac: float, start: float, hi: float, lo: float) -> float:
    """The cap on the action std at the run's fraction ``frac``: ``hi`` until ``start``, then falling
    geometrically to ``lo`` at the end."""
    if frac <= start:
        return hi
    return hi * (lo / hi) ** min(1.0, (frac - start) / (1.0 - start))


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--total-steps", type=int, default=5_000_000, help="environment steps (all envs together)")
    p.add_argument("--out", type=Path, required=True, help="folder for episodes.csv and summary.json")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--num-steps", type=int, default=64, help="rollout length per env")
    p.add_argument("--num-minibatches", type=int, default=2)
    p.add_argument("--update-epochs", type=int, default=4)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--init-std", type=float, default=0.3, help="initial std of the actions in [-1, 1]")
    p.add_argument("--anneal-start", type=float, default=0.5, help="run fraction at which the std cap falls")
    p.add_argument("--anneal-from", type=float, default=1.0, help="the std cap before the anneal")
    p.add_argument("--anneal-to", type=float, default=0.1, help="the std cap at the end")
    p.add_argument("--time-budget", type=float, default=None, help="training seconds not to overrun")
    p.add_argument("--eval-episodes", type=int, default=0, help="Env-I episodes for the final win rates")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    gamma, lam, clip, ent_coef, vf_coef, reward_scale, max_grad_norm = 0.99, 0.95, 0.2, 0.0, 0.5, 0.1, 1.0
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)

    envs = make_envs(a.num_envs, a.seed)
    N, T, n_act = a.num_envs, a.num_steps, envs.single_action_space.shape[0]
    space = envs.single_observation_space
    inputs = Inputs(N, space["vector"].shape[0], space["grid"].shape, n_act)
    agent = Agent(inputs.vector_size, inputs.grid_shape, n_act, a.init_std)
    opt = torch.optim.Adam(agent.parameters(), lr=a.lr, eps=1e-5)
    vec_b, grid_b = torch.zeros(T, N, inputs.vector_size), torch.zeros(T, N, *inputs.grid_shape)
    act_b = torch.zeros(T, N, n_act)
    logp_b, rew_b, done_b, val_b = (torch.zeros(T, N) for _ in range(4))

    episodes, loads = [], []
    obs, _ = envs.reset(seed=a.seed)
    # next-step auto-reset: after a step that ends an episode the observation is the final one, and the
    # next step ignores its action and returns the first observation of the next episode
    next_done = torch.zeros(N, dtype=torch.bool)  # the observation is a final one
    is_init = torch.ones(N, dtype=torch.bool)  # the observation is the first of an episode
    vector, grid = inputs(obs, is_init)
    step, start, frac, longest = 0, time.monotonic(), 0.0, 0.0
    budget = a.time_budget
    for _ in range(max(1, a.total_steps // (N * T))):
        elapsed = time.monotonic() - start
        if budget is not None and step and elapsed + longest > budget:
            break  # one more batch (as long as the longest so far) would overrun the budget
        frac = max(step / a.total_steps, elapsed / budget if budget else 0.0)
        max_std = noise_cap(frac, a.anneal_start, a.anneal_from, a.anneal_to)
        loads.append(os.getloadavg()[0])
        for t in range(T):
            step += N
            vec_b[t], grid_b[t], done_b[t] = vector, grid, next_done.float()
            with torch.no_grad():
                action, logp, _, value, _ = agent.act(vector, grid, max_std)
            act_b[t], logp_b[t], val_b[t] = action, logp, value.flatten()
            inputs.prev = action.clamp(-1, 1)
            obs, reward, term, trunc, infos = envs.step(action.numpy())
            rew_b[t] = torch.as_tensor(reward, dtype=torch.float32) * reward_scale
            is_init, next_done = next_done, torch.as_tensor(np.logical_or(term, trunc))
            vector, grid = inputs(obs, is_init)
            if "episode" in infos:
                for i in np.flatnonzero(infos["_episode"]):
                    won = int(infos["outcome"][i] == INTERCEPTED)
                    r, n = float(infos["episode"]["r"][i]), int(infos["episode"]["l"][i])
                    episodes.append((step, round(time.monotonic() - start, 2), r, n, won))
        with torch.no_grad():  # GAE; with next-step auto-reset the step after an end is not part of an episode
            next_value = agent.value(vector, grid).flatten()
            adv = torch.zeros(T, N)
            last = torch.zeros(N)
            for t in reversed(range(T)):
                nonterminal = 1.0 - (next_done.float() if t == T - 1 else done_b[t + 1])
                nv = next_value if t == T - 1 else val_b[t + 1]
                delta = rew_b[t] + gamma * nv * nonterminal - val_b[t]
                last = delta + gamma * lam * nonterminal * last
                adv[t] = last
            ret = adv + val_b
        valid = (1.0 - done_b).reshape(-1).bool()  # drop the reset transitions out of a final observation
        b_vec, b_grid = vec_b.reshape(-1, inputs.vector_size)[valid], grid_b.reshape(-1, *inputs.grid_shape)[valid]
        b_act, b_logp = act_b.reshape(-1, n_act)[valid], logp_b.reshape(-1)[valid]
        b_adv, b_ret = adv.reshape(-1)[valid], ret.reshape(-1)[valid]
        idx = np.arange(len(b_vec))
        for _ in range(a.update_epochs):
            np.random.default_rng(step).shuffle(idx)
            for mb in np.array_split(idx, a.num_minibatches):
                _, logp, ent, value, _ = agent.act(b_vec[mb], b_grid[mb], max_std, b_act[mb])
                ratio = (logp - b_logp[mb]).exp()
                adv_mb = (b_adv[mb] - b_adv[mb].mean()) / (b_adv[mb].std() + 1e-8)
                pg = torch.max(-adv_mb * ratio, -adv_mb * ratio.clamp(1 - clip, 1 + clip)).mean()
                v_loss = 0.5 * ((value.flatten() - b_ret[mb]) ** 2).mean()
                loss = pg - ent_coef * ent.mean() + vf_coef * v_loss
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), max_grad_norm)
                opt.step()
        longest = max(longest, time.monotonic() - start - elapsed)

    with (a.out / "episodes.csv").open("w") as f:
        f.write("step,seconds,return,length,intercepted\n")
        f.writelines(f"{s},{sec},{r},{n},{w}\n" for s, sec, r, n, w in episodes)
    returns = [e[2] for e in episodes]
    summary = {
        "library": "cleanrl-style",
        "steps": step,
        "seconds": round(time.monotonic() - start, 1),
        "episodes": len(episodes),
        "mean_return_last_20": float(np.mean(returns[-20:])) if returns else None,
        "intercepted_share": float(np.mean([e[4] for e in episodes])) if episodes else None,
        "intercepted_share_last_500": float(np.mean([e[4] for e in episodes[-500:]])) if episodes else None,
        "final_std_cap": max_std,
        "action_std": agent.actor_logstd.clamp(max=math.log(max_std)).exp().flatten().tolist(),
        "load_average_1min": {"min": min(loads), "mean": float(np.mean(loads)), "max": max(loads)},
    }
    if a.eval_episodes:
        rng = np.random.default_rng(a.seed)
        evals = make_envs(a.eval_episodes, 0)
        summary["eval_win_rate"] = win_rate(evals, agent, a.eval_episodes, seed=0, rng=rng)
        summary["eval_random_win_rate"] = win_rate(evals, None, a.eval_episodes, seed=0, rng=rng)
        summary["eval_episodes"] = a.eval_episodes
    (a.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    torch.save(agent.state_dict(), a.out / "agent.pt")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
