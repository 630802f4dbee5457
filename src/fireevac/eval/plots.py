"""Figures of the paper's experiments (spec section 6), drawn with matplotlib's Agg canvas.

- :func:`plot_q1`: Q1, the evacuee's remaining shortest-path distance to the
  safe zone over time in the rational, panic and rescue conditions (means with
  one-standard-deviation bands, interception points in red);
- :func:`plot_scatter`: capture time against percent improvement (Env-IV, r = 5);
- :func:`plot_sweep`: intercepted share (left axis) and mean percent
  improvement (right axis) against the randomisation radius r (Env-IV); r = all
  is drawn as a separate point after the largest finite radius, its tick
  labelled "all".

Figures are built on ``matplotlib.figure.Figure`` with an Agg canvas, never
pyplot, so no global backend or figure state is touched.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fireevac.config import Range, SimConfig, check_numbers, declare_ranges
from fireevac.eval.metrics import mean_se
from fireevac.eval.results import CellResult
from fireevac.eval.runner import CONDITIONS
from fireevac.eval.scenarios import RADIUS_ALL, format_radius
from fireevac.eval.tables import write_bytes
from fireevac.world import grid
from fireevac.world.maps import CityMap
from fireevac.world.scenario import access_mask
from fireevac.world.terrain import EVACUEE


@dataclass(frozen=True)
class PlotConfig:
    """Look of the figures."""

    dpi: int = 120
    """Resolution of the PNG files."""
    width: float = 7.0
    """Figure width, inches."""
    height: float = 4.5
    """Figure height, inches."""
    colors: tuple[str, str, str] = ("tab:green", "black", "tab:blue")
    """Line colours of the rational, panic and rescue conditions (the paper's green, black, blue)."""
    improvement_line: float = 60.0
    """Reference level (percent) drawn in the scatter: the paper's "most exceed 60 %"."""
    improvement_floor: float = -100.0
    """Scatter points below this percent improvement (tiny T_panic - T_rational) are drawn at it."""
    all_gap: float = 2.0
    """Sweep figure: distance on the r axis from the largest finite radius to the point r = all."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")  # the ranges declared below the class


declare_ranges(
    PlotConfig,
    {
        "dpi": Range(10, 1200, integer=True),
        "width": Range(0, 100, lo_open=True),
        "height": Range(0, 100, lo_open=True),
        "improvement_line": Range(-1000, 1000),
        "improvement_floor": Range(-1000, 1000),
        "all_gap": Range(0, 100, lo_open=True),
    },
)


def _save(fig: Figure, path: str | Path, cfg: PlotConfig) -> Path:
    import io

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=cfg.dpi, bbox_inches="tight")
    return write_bytes(path, buf.getvalue())


def distance_to_safety(cell: CellResult, city: CityMap, config: SimConfig | None = None) -> dict[str, np.ndarray]:
    """Per condition, ``(E, horizon + 1)`` shortest-path distances (evacuee-accessible cells, no
    fire) from the evacuee's cell to its safe zone after each step, from the core's Dijkstra."""
    cfg = config or SimConfig()
    H, W = city.shape
    acc = np.ascontiguousarray(access_mask(city, cfg.terrain, EVACUEE).ravel())
    heap_keys = np.zeros(8 * H * W + 8, dtype=np.float64)
    heap_vals = np.zeros(8 * H * W + 8, dtype=np.int64)
    fields: dict[tuple[int, int], np.ndarray] = {}
    out = {}
    for cond in CONDITIONS:
        res = cell.results[cond]
        d = np.zeros(res.evac_pos.shape[:2])
        for e in range(len(res)):
            g = (int(res.safe_zone[e, 0]), int(res.safe_zone[e, 1]))
            if g not in fields:
                f = np.empty(H * W, dtype=np.float64)
                grid.distance_field(acc, H, W, g[0], g[1], f, heap_keys, heap_vals)
                fields[g] = f
            p = res.evac_pos[e].astype(np.int64)
            d[e] = fields[g][p[:, 0] * W + p[:, 1]]
        out[cond] = d
    return out


def plot_q1(cell: CellResult, city: CityMap, path: str | Path, cfg: PlotConfig | None = None) -> Path:
    """Q1 figure, two panels.  Left: mean shortest-path distance to the safe zone over time in
    the three conditions (one-standard-deviation bands), over the episodes intercepted within
    T_max in which the evacuee reaches safety in all three (the same episodes everywhere: common
    random numbers), with each interception point in red.  Right: share of all episodes whose
    evacuee is safe by step t, per condition (never-safe episodes keep it below 1)."""
    cfg = cfg or PlotConfig()
    dist = distance_to_safety(cell, city)
    rec = cell.records
    tcol = {"rational": "t_rational", "panic": "t_panic", "rescue": "t_rescue"}
    names = {"rational": "rational (A*, no panic)", "panic": "panic, no rescuers", "rescue": "panic, rescued"}
    sel = np.array([r["intercepted"] == 1 and all(r[c] is not None for c in tcol.values()) for r in rec], dtype=bool)
    n_sel = int(sel.sum())
    fig = Figure(figsize=(cfg.width * 1.75, cfg.height))
    ax, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    last = 1
    for r in rec:
        last = max([last] + [r[c] for c in tcol.values() if r[c] is not None])
    t_hi = min(cell.horizon, int(last * 1.05) + 1)
    if n_sel == 0:
        ax.text(0.5, 0.5, "no intercepted episode reached safety in all three conditions", ha="center",
                va="center", transform=ax.transAxes, fontsize=8)  # fmt: skip
    else:
        for cond, color in zip(CONDITIONS, cfg.colors, strict=True):
            st = mean_se(r[tcol[cond]] for r, s in zip(rec, sel, strict=True) if s)
            d = dist[cond][sel]
            mu, sd = d.mean(axis=0), d.std(axis=0)
            t = np.arange(d.shape[1])
            ax.plot(t, mu, color=color, lw=2, label=f"{names[cond]}: {st.mean:.1f} steps to safety")
            ax.fill_between(t, np.maximum(mu - sd, 0), mu + sd, color=color, alpha=0.15, lw=0)
            ax.axvline(st.mean, color=color, ls=":", lw=1)
        cap = np.array([r["capture_time"] for r, s in zip(rec, sel, strict=True) if s], dtype=int)
        dcap = dist["rescue"][sel][np.arange(n_sel), cap]
        ax.scatter(cap, dcap, s=10, color="red", alpha=0.35, lw=0, zorder=3)
        ax.scatter([cap.mean()], [dcap.mean()], s=60, color="red", edgecolor="white", zorder=4,
                   label=f"interception (mean step {cap.mean():.1f})")  # fmt: skip
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlim(0, t_hi)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("time step")
    ax.set_ylabel("shortest-path distance to the safe zone (cells)")
    ax.set_title(f"{n_sel} of {len(rec)} episodes: intercepted, safe in every condition", fontsize=9)
    ax.grid(alpha=0.3)
    t = np.arange(cell.horizon + 1)
    for cond, color in zip(CONDITIONS, cfg.colors, strict=True):
        times = np.array([np.inf if r[tcol[cond]] is None else r[tcol[cond]] for r in rec])
        share = (times[None, :] <= t[:, None]).mean(axis=1) * 100.0 if len(rec) else np.zeros_like(t, float)
        never = int(np.isinf(times).sum())
        ax2.step(t, share, where="post", color=color, lw=2, label=f"{names[cond]} ({never} never safe)")
    ax2.set_xlim(0, t_hi)
    ax2.set_ylim(0, 102)
    ax2.set_xlabel("time step")
    ax2.set_ylabel("evacuees safe (%)")
    ax2.set_title(f"all {len(rec)} episodes (horizon {cell.horizon} steps)", fontsize=9)
    ax2.legend(loc="lower right", fontsize=8)
    ax2.grid(alpha=0.3)
    fig.suptitle(f"Q1: time to safety, Env-{cell.env} ({cell.policy} team)", fontsize=11)
    return _save(fig, path, cfg)


def plot_scatter(cell: CellResult, path: str | Path, cfg: PlotConfig | None = None) -> Path:
    """Capture time against percent improvement, intercepted episodes only, intercepted share in the title."""
    cfg = cfg or PlotConfig()
    rec = cell.records
    pts = [(r["capture_time"], 100.0 * r["percent_improvement"]) for r in rec if r["percent_improvement"] is not None]
    n_int = sum(r["intercepted"] for r in rec)
    fig = Figure(figsize=(cfg.width, cfg.height))
    ax = fig.add_subplot(1, 1, 1)
    if pts:
        x, y = np.array(pts).T
        low = y < cfg.improvement_floor
        ax.scatter(x[~low], y[~low], s=18, color="tab:blue", alpha=0.7)
        if low.any():
            ax.scatter(x[low], np.full(int(low.sum()), cfg.improvement_floor), s=30, marker="v", color="tab:purple",
                       label=f"{int(low.sum())} below {cfg.improvement_floor:g} % (drawn at the floor)")  # fmt: skip
            ax.set_ylim(bottom=cfg.improvement_floor - 10)
        above = float(np.mean(y > cfg.improvement_line))
        ax.axhline(cfg.improvement_line, color="gray", ls="--", lw=1,
                   label=f"{cfg.improvement_line:g} %: {100 * above:.0f} % of points above")  # fmt: skip
        ax.legend(loc="lower right", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no intercepted episode with a defined improvement", ha="center", va="center",
                transform=ax.transAxes)  # fmt: skip
    ax.set_xlabel("capture time (steps)")
    ax.set_ylabel("percent improvement (%)")
    share = 100.0 * n_int / max(len(rec), 1)
    ax.set_title(
        f"Env-{cell.env}, r = {format_radius(cell.radius)} ({cell.policy} team): intercepted {n_int} of {len(rec)} "
        f"episodes ({share:.0f} %), {len(pts)} plotted",
        fontsize=10,
    )
    ax.grid(alpha=0.3)
    return _save(fig, path, cfg)


def sweep_positions(radii: Sequence[float], all_gap: float = 2.0) -> np.ndarray:
    """x positions of sorted sweep radii: finite ones at their value, r = all (:data:`RADIUS_ALL`)
    ``all_gap`` after the largest finite radius (at 0 if there is none)."""
    finite = [r for r in radii if r != RADIUS_ALL]
    where_all = (max(finite) if finite else -all_gap) + all_gap
    return np.array([where_all if r == RADIUS_ALL else r for r in radii], dtype=np.float64)


def plot_sweep(cells: Sequence[CellResult], path: str | Path, cfg: PlotConfig | None = None) -> Path:
    """Intercepted share (left axis) and mean percent improvement (right axis) against r."""
    cfg = cfg or PlotConfig()
    cells = sorted(cells, key=lambda c: c.radius)
    r = sweep_positions([c.radius for c in cells], cfg.all_gap)
    win = [c.summary["win_rate"] for c in cells]
    imp = [c.summary["percent_improvement"] for c in cells]

    def arr(stats, attr):
        return np.array([np.nan if getattr(s, attr) is None else 100.0 * getattr(s, attr) for s in stats])

    fin = np.array([c.radius != RADIUS_ALL for c in cells], dtype=bool)

    def draw(axis, stats, color, marker, label):
        """Finite radii joined by a line; r = all a separate point (it is not on the radius scale)."""
        mean, se = arr(stats, "mean"), arr(stats, "se")
        if fin.any():
            axis.errorbar(r[fin], mean[fin], yerr=se[fin], color=color, marker=marker, capsize=3, label=label)
        if (~fin).any():
            axis.errorbar(r[~fin], mean[~fin], yerr=se[~fin], color=color, marker=marker, capsize=3, ls="none",
                          label=None if fin.any() else label)  # fmt: skip

    fig = Figure(figsize=(cfg.width, cfg.height))
    ax = fig.add_subplot(1, 1, 1)
    draw(ax, win, "tab:red", "o", "intercepted (%)")
    ax.set_xlabel("position randomisation radius r")
    ax.set_ylabel("episodes intercepted (%)", color="tab:red")
    ax.set_ylim(0, 105)
    ax2 = ax.twinx()
    draw(ax2, imp, "tab:blue", "s", "mean percent improvement (%)")
    ax2.set_ylabel("mean percent improvement (%)", color="tab:blue")
    lo = np.nanmin(np.append(arr(imp, "mean") - np.nan_to_num(arr(imp, "se")), 0.0))
    ax2.set_ylim(min(0.0, lo - 5), 105)
    env = cells[0].env if cells else "IV"
    policy = cells[0].policy if cells else ""
    ax.set_title(f"Env-{env}: impact of r ({policy} team)", fontsize=10)
    ax.set_xticks(r, [format_radius(c.radius) for c in cells])
    if fin.any() and not fin.all():
        ax.axvline(r[-1] - cfg.all_gap / 2, color="gray", ls=":", lw=1)
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    handles2, labels2 = ax2.get_legend_handles_labels()
    ax.legend(handles + handles2, labels + labels2, loc="lower left", fontsize=8)
    return _save(fig, path, cfg)
