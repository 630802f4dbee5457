"""What a training batch says about the team's behaviour, for the logs.

- :func:`rescuer_motion`: the share of steps in which each rescuer's cell changed (from the
  observation vectors of consecutive steps of one episode).  A policy whose sampled targets
  are unreachable, or whose ``r`` is near 0, does not move at all, and nothing it does is
  rewarded;
- the action distribution's mean pre-tanh scale per action number comes from the loss
  (``ppo_loss``'s ``action_scale``);
- :func:`residual_moves`: how a residual policy (``model.scripted_hint``) moves the scripted team's
  proposal, per action number.  A mean offset as large as the mean absolute one is the same move in
  every state: a drift, not a correction that depends on what the team sees.

They read only what the team observes.
"""

from __future__ import annotations

import torch

from fireevac.core.layout import RESCUER_FIELDS, ObservationLayout, record_slice


def rescuer_motion(
    vector: torch.Tensor, is_init: torch.Tensor, layout: ObservationLayout, grid_size: tuple[int, int]
) -> torch.Tensor:
    """Share of transitions ``t -> t + 1`` inside an episode in which rescuer m's cell changed, per rescuer
    (``[M]``), from observation vectors ``[B, T + 1, V]`` of ``layout`` on a map of ``grid_size`` (H, W)
    cells and ``is_init [B, T + 1]``."""
    H, W = grid_size
    M, stride = layout.n_rescuers, layout.rescuer_stride
    pos = record_slice(RESCUER_FIELDS, "row", "col")
    span = torch.tensor([H - 1.0, W - 1.0])
    cells = (vector[..., : M * stride].reshape(*vector.shape[:-1], M, stride)[..., pos] * span).round()
    moved = (cells[:, 1:] != cells[:, :-1]).any(-1)  # [B, T, M]
    inside = ~is_init[:, 1:]
    return (moved & inside.unsqueeze(-1)).sum((0, 1)) / inside.sum().clamp_min(1)


def first_steps(policy: str, episodes: int = 200, steps: int = 20, seed: int = 1_000_000) -> list[dict[str, float]]:
    """What a team does in the first ``steps`` steps of ``episodes`` Env-I episodes (validation seeds
    from ``seed``), per step averaged over the episodes still running: the share in which each rescuer
    moved, the share with the evacuee in view, the LLR's distance to the evacuee (hidden truth, for the
    analysis only) and the share already intercepted.  ``policy`` is a ``make_policy`` spec (a
    checkpoint path, ``trained``, ``scripted``, ...), run deterministically as in evaluation."""
    import numpy as np

    from fireevac.core.sim import Sim
    from fireevac.policies.registry import make_policy

    sim = Sim(episodes)
    sim.reset(np.arange(seed, seed + episodes, dtype=np.uint64))
    team = make_policy(policy, sim)
    if hasattr(team, "reset"):
        team.reset()
    names = sim.layout.rescuer_names
    llr = names.index("llr") if "llr" in names else None
    first = np.ones(episodes, dtype=bool)
    rows = []
    for t in range(steps):
        s = sim.state
        running = ~s.done
        before = s.resc_pos.copy()
        a = team.act({"vector": sim.obs_vector, "grid": sim.obs_grid}, first)
        sim.step(a, auto_reset=False)
        first[:] = False
        s = sim.state
        row: dict[str, float] = {"step": t + 1, "running": float(running.mean())}
        moved = (s.resc_pos != before).any(-1)  # [B, M]
        for m, name in enumerate(names):
            row[f"moved_{name}"] = float(moved[running, m].mean()) if running.any() else float("nan")
        visible = sim.obs_vector[:, sim.layout.obs.evacuee_index(0, "visible")] > 0
        row["evacuee_seen"] = float(visible[running].mean()) if running.any() else float("nan")
        if llr is not None:
            d = np.abs(s.resc_pos[:, llr] - s.evac_pos[:, 0]).max(-1)
            row["llr_distance"] = float(d[running].mean()) if running.any() else float("nan")
        row["intercepted"] = float(s.intercepted.any(-1).mean())
        rows.append(row)
    return rows


def residual_moves(
    policy: str, row: str = "env-I", episodes: int = 40, seed: int = 1_000_000
) -> list[dict[str, float | str]]:
    """How the residual policy ``policy`` (a checkpoint with ``model.scripted_hint``, or ``generalist``)
    moves the scripted team's proposal in the world of generalist-study row ``row`` (an Env-I row: the
    default map, a held-out city, Helsinki or a crowd; validation seeds from ``seed``): per action number
    (the layout's ``action_names``) the mean and the mean absolute value of its deterministic action minus
    the proposal (angles wrapped to [-pi, pi)), over the steps of ``episodes`` missions while they run."""
    import numpy as np

    from fireevac.core.sim import Sim
    from fireevac.eval.generalist_study import STUDY_ROWS, sim_config_of
    from fireevac.policies.registry import make_policy
    from fireevac.train.distribution import angle_difference, angle_dims

    chosen = next((r for r in STUDY_ROWS if r.name == row), None)
    if chosen is None or chosen.env != "I":
        names = ", ".join(r.name for r in STUDY_ROWS if r.env == "I")
        raise ValueError(f"residual_moves runs an Env-I study row ({names}), got {row!r}")
    sim = Sim(episodes, map=chosen.world(), config=sim_config_of(chosen))
    sim.reset(np.arange(seed, seed + episodes, dtype=np.uint64))
    team = make_policy(policy, sim)
    if getattr(team, "_hint", None) is None:  # a TrainedTeam of a network without model.scripted_hint, or no network
        raise ValueError(f"{policy!r} is not a residual policy over the scripted team (model.scripted_hint)")
    team.reset()
    names = sim.layout.action_names
    angle = angle_dims(torch.as_tensor(sim.action_low), torch.as_tensor(sim.action_high))
    first = np.ones(episodes, dtype=bool)
    moves = []
    for _ in range(sim.config.max_steps):
        running = ~sim.state.done
        if not running.any():
            break
        action = team.act({"vector": sim.obs_vector, "grid": sim.obs_grid}, first)
        a, hint = torch.as_tensor(action), team.last_hint
        moves.append(torch.where(angle, angle_difference(a, hint), a - hint).numpy()[running])
        sim.step(action, auto_reset=False)
        first[:] = False
    d = np.concatenate(moves)
    return [{"action": n, "mean": float(d[:, j].mean()), "mean_abs": float(np.abs(d[:, j]).mean())}
            for j, n in enumerate(names)]  # fmt: skip
