"""Replays: one episode recorded step by step as a versioned JSON document (``docs/replay.md``).

A replay holds what a person debugging a policy wants to look at, step by step, read from the
simulation itself (``sim.state``, the core's fields of view, its A* paths through
:meth:`~fireevac.core.sim.Sim.planned_paths`, the panic factors the core's panic update wrote)
and from the policy where it has something to say (``replay_extras``: the scripted team's belief
over the evacuee and its goals, a learned policy's value estimate).  Nothing here computes a rule
of the model.  The schema is documented in ``docs/replay.md``; :func:`check_replay` enforces its
shape, and ``fireevac replay`` turns a replay into a self-contained HTML player
(:mod:`fireevac.render.viewer`).

Recording: :class:`ReplayRecorder` follows env ``b`` of a ``Sim`` that the caller has just
reset; :class:`RecordingTeam` wraps the policy of a :func:`fireevac.rollout.rollout` so that each
recorder sees the actions before the step (the planned paths and the policy's extras belong to
the step's observation), and ``on_step`` hands each recorder the step's result.  Any team and
any number of evacuees work; a recorder stops at its env's episode end, so it can follow one
env of a batch (``fireevac evaluate --record-dir``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fireevac.atomic import atomic_write
from fireevac.core.outcome import MODE_NAMES, OUTCOME_NAMES
from fireevac.core.sim import Sim
from fireevac.policies.base import TeamPolicy
from fireevac.reading import ReadError, read_json
from fireevac.rollout import Step
from fireevac.settings import Range, check_numbers, declare_ranges
from fireevac.world.terrain import AGENT_KINDS, TERRAIN_CHARS

REPLAY_FORMAT = "fireevac-replay"
"""Value of a replay's ``format`` field."""
REPLAY_VERSION = 1
"""Version of the replay schema this code writes and the newest it reads."""
TERRAIN_NAMES = ("open", "type_i", "type_ii", "type_iii", "type_iv")
"""Names of the terrain codes 0..4, in the order of the terrain table's columns."""
FACTOR_NAMES = ("d1", "d2", "d3", "d4", "calm")
"""The panic update's inputs, in the order of a frame's ``factors`` (spec section 3)."""


class ReplayError(ValueError):
    """A file that is not a replay this version of fireevac reads (malformed, or a newer version)."""


@dataclass(frozen=True)
class ReplayConfig:
    """How precisely a replay stores its numbers (smaller files with fewer digits)."""

    decimals: int = 4
    """Digits after the point of panic, its factors, rewards, returns and values."""
    heading_decimals: int = 3
    """Digits after the point of headings (radians)."""
    belief_levels: int = 1000
    """A belief's mass is stored as integers out of this many (1000: per mille); a cell whose
    mass rounds to 0 is left out."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")


declare_ranges(
    ReplayConfig,
    {
        "decimals": Range(0, 15, integer=True),
        "heading_decimals": Range(0, 15, integer=True),
        "belief_levels": Range(1, 10**9, integer=True),
    },
)


# ----------------------------------------------------------------------------
# encodings
# ----------------------------------------------------------------------------
def mask_runs(mask: np.ndarray) -> list[int]:
    """A flat boolean mask as runs ``[start, length, start, length, ...]`` of its True cells."""
    m = np.asarray(mask, dtype=np.int8).ravel()
    edges = np.flatnonzero(np.diff(np.concatenate(([0], m, [0]))))
    starts, ends = edges[0::2], edges[1::2]
    return np.stack([starts, ends - starts], axis=1).ravel().tolist()


def runs_to_cells(runs: Sequence[int]) -> np.ndarray:
    """The flat cells of :func:`mask_runs` runs."""
    r = np.asarray(runs, dtype=np.int64).reshape(-1, 2)
    if len(r) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.concatenate([np.arange(s, s + n) for s, n in r])


def _rounded(x: float, decimals: int) -> float | None:
    """``x`` rounded, or None where it is not a finite number (JSON has no NaN)."""
    x = float(x)
    return round(x, decimals) if math.isfinite(x) else None


def _json_ready(value: Any) -> Any:
    """A configuration value as JSON: tuples as lists, infinite numbers as the strings "inf"/"-inf"."""
    if dataclasses.is_dataclass(value):
        return {f.name: _json_ready(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, np.generic):
        return value.item()
    return value


def _version() -> str:
    """The installed fireevac's version (read from its metadata: importing the package from here
    would be an import cycle through ``fireevac.envs``)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fireevac")
    except PackageNotFoundError:
        return "(version unknown)"


def _cell(rc: np.ndarray) -> list[int]:
    return [int(rc[0]), int(rc[1])]


# ----------------------------------------------------------------------------
# recording
# ----------------------------------------------------------------------------
class ReplayRecorder:
    """Records env ``b`` of ``sim`` from its reset to the end of its episode.

    Call :meth:`start` right after ``sim.reset``, :meth:`before_step` with the policy and its
    actions before each ``sim.step`` and :meth:`after_step` with the step's
    :class:`~fireevac.rollout.Step` after it (:class:`RecordingTeam` and :func:`record_rollout`
    do both); :meth:`to_dict` is the replay.  ``meta`` goes into the replay's ``episode``
    section (policy, seed, environment, ...)."""

    def __init__(self, sim: Sim, b: int = 0, meta: dict[str, Any] | None = None, config: ReplayConfig | None = None):
        if not 0 <= b < sim.num_envs:
            raise IndexError(f"env index {b} out of range for a batch of {sim.num_envs}")
        self.sim, self.b = sim, int(b)
        self.meta = dict(meta or {})
        self.cfg = config or ReplayConfig()
        self.frames: list[dict[str, Any]] = []
        self.header: dict[str, Any] = {}
        self.done = False
        self._return = 0.0
        self._burning = np.zeros(sim.H * sim.W, dtype=np.bool_)
        self._seen = np.zeros(sim.H * sim.W, dtype=np.bool_)
        self._extras: set[str] = set()

    # ---------------------------------------------------------------
    def start(self) -> None:
        """Record the header and frame 0 (the state right after the reset)."""
        sim, b, s = self.sim, self.b, self.sim.state
        cfg = sim.config
        chars = {v: k for k, v in TERRAIN_CHARS.items()}
        self.header = {
            "format": REPLAY_FORMAT,
            "version": REPLAY_VERSION,
            "created_by": f"fireevac {_version()}",
            "episode": {"seed": int(s.episode_seed[b]), **_json_ready(self.meta)},
            "map": {
                "name": sim.city.name,
                "height": sim.H,
                "width": sim.W,
                "rows": sim.city.to_text().splitlines(),
                "chars": {chars[code]: code for code in range(len(TERRAIN_NAMES))},
            },
            "terrain_table": {
                "kinds": list(AGENT_KINDS),
                "terrains": list(TERRAIN_NAMES),
                "access": [[bool(v) for v in row] for row in cfg.terrain.access],
                "view": [[bool(v) for v in row] for row in cfg.terrain.view],
            },
            "scenario": sim.scenario.name,
            "config": _json_ready(cfg),
            "rescuers": [{"kind": kind} for kind in cfg.rescuers],
            "evacuees": [{"start": _cell(s.evac_pos[b, e]), "safe_zone": _cell(s.goal[b, e])} for e in range(sim.N)],
            "fire_origin": _cell(s.origin_cell[b]),
            "max_steps": int(cfg.max_steps),
        }
        self.frames = []
        self._frame(None)

    def before_step(self, policy: TeamPolicy, actions: np.ndarray) -> None:
        """Add to the latest frame what the team does from it: each rescuer's planned A* path
        and target (the core's, :meth:`Sim.planned_paths`) and the policy's ``replay_extras``."""
        if self.done or not self.frames:
            return
        b, W = self.b, self.sim.W
        batch = np.asarray(actions)
        paths, aims = self.sim.planned_paths(batch, b)
        frame = self.frames[-1]
        for m, resc in enumerate(frame["rescuers"]):
            resc["path"] = (paths[m][:, 0] * W + paths[m][:, 1]).tolist()
            resc["target"] = int(aims[m, 0] * W + aims[m, 1]) if aims[m, 0] >= 0 else None
        extras_of = getattr(policy, "replay_extras", None)
        extras = extras_of(b) if callable(extras_of) else None
        if extras:
            frame["policy"] = self._encode_extras(extras)
            self._extras.update(frame["policy"])

    def after_step(self, step: Step) -> None:
        """Record the frame after ``step`` (nothing once the episode has ended)."""
        if self.done or not step.running[self.b]:
            self.done = True
            return
        self._frame(float(step.result.reward[self.b]))

    # ---------------------------------------------------------------
    def _frame(self, reward: float | None) -> None:
        sim, b, s, d = self.sim, self.b, self.sim.state, self.cfg.decimals
        hd = self.cfg.heading_decimals
        if reward is not None:
            self._return += reward
        burning, seen = s.burning[b], s.seen_fire[b]
        fov = s.fov[b]  # (M, cells)
        frame: dict[str, Any] = {
            "t": int(s.t[b]),
            "outcome": OUTCOME_NAMES[int(s.outcome[b])],
            "reward": None if reward is None else _rounded(reward, d),
            "return": _rounded(self._return, d),
            "fire_on": np.flatnonzero(burning & ~self._burning).tolist(),
            "fire_off": np.flatnonzero(~burning & self._burning).tolist(),
            "seen_on": np.flatnonzero(seen & ~self._seen).tolist(),
            "seen_off": np.flatnonzero(~seen & self._seen).tolist(),
            "rescuers": [
                {
                    "pos": _cell(s.resc_pos[b, m]),
                    "heading": _rounded(s.resc_heading[b, m], hd),
                    "fov": mask_runs(fov[m]),
                    "escort": int(s.resc_escort[b, m]),
                    "path": None,
                    "target": None,
                }
                for m in range(sim.M)
            ],
            "evacuees": [
                {
                    "pos": _cell(s.evac_pos[b, e]),
                    "heading": _rounded(s.evac_heading[b, e], hd),
                    "mode": MODE_NAMES[int(s.mode[b, e])],
                    "panic": _rounded(s.panic[b, e], d),
                    "factors": (
                        [_rounded(v, d) for v in s.panic_factors[b, e]]
                        if reward is not None and np.isfinite(s.panic_factors[b, e]).all()
                        else None
                    ),
                    "in_view": bool(s.in_view[b, e]),
                    "seen_by_hlr": bool(s.seen_hlr[b, e]),
                    "seen_by_llr": bool(s.seen_llr[b, e]),
                    "intercepted": bool(s.intercepted[b, e]),
                }
                for e in range(sim.N)
            ],
            "policy": None,
        }
        if sim.channel is not None:
            for m, view in enumerate(self._views()):
                frame["rescuers"][m]["view"] = view
        self._burning, self._seen = burning.copy(), seen.copy()
        self.frames.append(frame)
        if s.done[b]:
            self.done = True

    def _views(self) -> list[dict[str, Any]]:
        """Each rescuer's view with imperfect sensing or links (spec section 9): the evacuee cells
        it holds as reported (None where none), the age of each rescuer's data in it (steps), the
        teammates its message of this step was lost to, and whether its command was lost."""
        sim, b, ch = self.sim, self.b, self.sim.channel
        L, H, W = sim.layout.obs, sim.H, sim.W
        out = []
        for m in range(sim.M):
            vec = ch.view_vector[b, m]
            reported = []
            for e in range(sim.N):
                i = L.evacuee_offset(e)
                if vec[i] > 0:
                    r, c = round(float(vec[i + 1]) * (H - 1)), round(float(vec[i + 2]) * (W - 1))
                    reported.append(int(r * W + c))
                else:
                    reported.append(None)
            out.append({
                "reported": reported,
                "age": [int(a) for a in ch.view_age[b, m]],
                "lost_to": [int(u) for u in np.flatnonzero(~ch.last_ok[b, m])],
                "command_lost": not bool(ch.last_cmd_ok[b, m]),
            })  # fmt: skip
        return out

    def _encode_extras(self, extras: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in extras.items():
            if key == "belief":
                levels = self.cfg.belief_levels
                mass = np.rint(np.asarray(value, dtype=np.float64).ravel() * levels).astype(np.int64)
                cells = np.flatnonzero(mass > 0)
                out[key] = {"levels": levels, "cells": cells.tolist(), "mass": mass[cells].tolist()}
            elif isinstance(value, float | np.floating):
                out[key] = _rounded(value, self.cfg.decimals)
            else:
                out[key] = _json_ready(value.item() if isinstance(value, np.generic) else value)
        return out

    # ---------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The replay (header, ``final`` and ``frames``) as a JSON-ready dict."""
        if not self.frames:
            raise RuntimeError("nothing recorded: call start() after the reset")
        info = {k: v[self.b] for k, v in self.sim.info().items()}
        final = {
            "outcome": self.frames[-1]["outcome"],
            "steps": len(self.frames) - 1,
            "return": self.frames[-1]["return"],
            "capture_step": [int(v) for v in info["capture_step"]],
            "safe_step": [int(v) for v in info["safe_step"]],
            "first_seen": [int(v) for v in info["first_seen"]],
            "hazard_time": [int(v) for v in info["hazard_time"]],
        }
        return {**self.header, "policy_extras": sorted(self._extras), "final": final, "frames": self.frames}


class RecordingTeam:
    """``team`` with recorders: after each :meth:`act` every recorder sees the actions
    (:meth:`ReplayRecorder.before_step`).  Everything else is the team's own."""

    def __init__(self, team: TeamPolicy, recorders: Sequence[ReplayRecorder]):
        self.team, self.recorders = team, list(recorders)
        self.name = getattr(team, "name", "team")

    def act(self, obs: dict[str, np.ndarray], first: np.ndarray) -> np.ndarray:
        """The team's actions, shown to the recorders first."""
        actions = self.team.act(obs, first)
        for rec in self.recorders:
            rec.before_step(self.team, actions)
        return actions

    def after_step(self, step: Step) -> None:
        """Hand ``step`` to every recorder (use as, or call from, the rollout's ``on_step``)."""
        for rec in self.recorders:
            rec.after_step(step)

    def __getattr__(self, name: str):
        if name == "team":
            raise AttributeError(name)
        return getattr(self.team, name)


# ----------------------------------------------------------------------------
# reading, checking and writing
# ----------------------------------------------------------------------------
def _need(cond: bool, message: str) -> None:
    if not cond:
        raise ReplayError(message)


# ----------------------------------------------------------------------------
# the schema, as data: checked here and, embedded in the page, by the viewer's own walker
# ----------------------------------------------------------------------------
def _int(lo: int | str | None = None, hi: int | str | None = None, null: bool = False) -> dict[str, Any]:
    return {"t": "int", "min": lo, "max": hi, "null": null}


def _num(null: bool = True) -> dict[str, Any]:
    return {"t": "num", "null": null}


def _str(enum: Sequence[str] | None = None, max_len: int = 1000, null: bool = False) -> dict[str, Any]:
    return {"t": "str", "enum": list(enum) if enum is not None else None, "max_len": max_len, "null": null}


def _list(of: dict[str, Any], length: int | str | None = None, min_len: int = 0, null: bool = False) -> dict:
    return {"t": "list", "of": of, "len": length, "min_len": min_len, "null": null}


def _obj(fields: dict[str, dict[str, Any]], optional: Sequence[str] = (), null: bool = False) -> dict[str, Any]:
    return {"t": "obj", "fields": fields, "optional": list(optional), "null": null}


_BOOL = {"t": "bool", "null": False}
_ANY = {"t": "any", "null": True}
_CELL = {"t": "cell", "null": False}
_CELL_INDEX = _int(0, "last_cell")
_CELLS = _list(_CELL_INDEX)
_FINAL_STEPS = ("capture_step", "safe_step", "first_seen", "hazard_time")

REPLAY_SCHEMA: dict[str, Any] = _obj(
    {
        "format": _str([REPLAY_FORMAT]),
        "version": _int(1, REPLAY_VERSION),
        "created_by": _str(),
        "episode": _obj({"seed": _int(0), "command": _str(), "policy": _str()}, optional=["command", "policy"]),
        "map": _obj({"name": _str(), "height": _int(1), "width": _int(1), "rows": _list(_str(), "height")}),
        "scenario": _str(),
        "config": _ANY,
        "terrain_table": _ANY,
        "rescuers": _list(_obj({"kind": _str(AGENT_KINDS[:2])}), min_len=0),
        "evacuees": _list(_obj({"start": _CELL, "safe_zone": _CELL})),
        "fire_origin": _CELL,
        "max_steps": _int(0),
        "policy_extras": _list(_str()),
        "final": _obj(
            {
                "outcome": _str(OUTCOME_NAMES),
                "steps": _int(0),
                "return": _num(),
                **{
                    key: _list(_int(-1), "evacuees")
                    for key in ("capture_step", "safe_step", "first_seen", "hazard_time")
                },
            }
        ),
        "frames": _list(
            _obj(
                {
                    "t": _int(0),
                    "outcome": _str(OUTCOME_NAMES),
                    "reward": _num(),
                    "return": _num(),
                    **{key: _CELLS for key in ("fire_on", "fire_off", "seen_on", "seen_off")},
                    "rescuers": _list(
                        _obj(
                            {
                                "pos": _CELL,
                                "heading": _num(),
                                "fov": _list(_int(0, "cells")),
                                "escort": _int(-1, "last_evacuee"),
                                "path": _list(_CELL_INDEX, null=True),
                                "target": _int(0, "last_cell", null=True),
                                "view": _obj(
                                    {
                                        "reported": _list(_int(0, "last_cell", null=True), "evacuees"),
                                        "age": _list(_int(0), "rescuers"),
                                        "lost_to": _list(_int(0, "last_rescuer")),
                                        "command_lost": _BOOL,
                                    }
                                ),
                            },
                            optional=["view"],
                        ),
                        "rescuers",
                    ),
                    "evacuees": _list(
                        _obj(
                            {
                                "pos": _CELL,
                                "heading": _num(),
                                "mode": _str(MODE_NAMES),
                                "panic": _num(),
                                "factors": _list(_num(), len(FACTOR_NAMES), null=True),
                                **{key: _BOOL for key in ("in_view", "seen_by_hlr", "seen_by_llr", "intercepted")},
                            }
                        ),
                        "evacuees",
                    ),
                    "policy": _obj(
                        {
                            "belief": _obj({"levels": _int(1), "cells": _CELLS, "mass": _list(_num(null=False))}),
                            "hlr_goal": _int(0, "last_cell", null=True),
                            "llr_goal": _int(0, "last_cell", null=True),
                            "llr_mode": _str(),
                            "value": _num(),
                        },
                        optional=["belief", "hlr_goal", "llr_goal", "llr_mode", "value"],
                        null=True,
                    ),
                },
                optional=["policy"],
            ),
            min_len=1,
        ),
    },
    optional=[
        "created_by",
        "scenario",
        "config",
        "terrain_table",
        "fire_origin",
        "max_steps",
        "policy_extras",
        "final",
    ],
)
"""What a replay holds, field by field: types, ranges and lengths (``docs/replay.md`` says what each
means).  Bounds and lengths that are words depend on the replay: ``height`` (its map's rows),
``rescuers`` and ``evacuees`` (how many), ``last_cell`` (H * W - 1), ``cells`` (H * W),
``last_row``/``last_col`` and ``last_evacuee``.  Keys the schema does not name are allowed (a newer
writer's additions) and never read.  :func:`check_replay` walks it in Python; the viewer's page
walks the same object, embedded in it, in JavaScript."""


def _bounds(data: dict[str, Any]) -> dict[str, int]:
    """The replay-dependent bounds of :data:`REPLAY_SCHEMA`, from a replay whose map is checked."""
    H, W = data["map"]["height"], data["map"]["width"]
    M = len(data["rescuers"]) if isinstance(data.get("rescuers"), list) else 0
    N = len(data["evacuees"]) if isinstance(data.get("evacuees"), list) else 0
    return {"height": H, "last_row": H - 1, "last_col": W - 1, "cells": H * W, "last_cell": H * W - 1,
            "rescuers": M, "evacuees": N, "last_evacuee": N - 1, "last_rescuer": M - 1}  # fmt: skip


def _check_value(spec: dict[str, Any], value: Any, bounds: dict[str, int], where: str) -> None:
    """Raise :class:`ReplayError` naming ``where`` unless ``value`` fits ``spec``."""
    kind = spec["t"]
    if value is None:
        _need(spec["null"], f"malformed replay: {where} is missing (null)")
        return
    if kind == "any":
        _check_finite(value, where)
        return
    if kind in ("int", "num"):
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        _need(ok and (kind == "num" or isinstance(value, int)), f"malformed replay: {where} must be "
              f"{'an integer' if kind == 'int' else 'a number'}")  # fmt: skip
        lo, hi = (bounds.get(b, b) if isinstance(b, str) else b for b in (spec.get("min"), spec.get("max")))
        _need(lo is None or value >= lo, f"malformed replay: {where} = {value} is below {lo}")
        _need(hi is None or value <= hi, f"malformed replay: {where} = {value} is above {hi}")
    elif kind == "bool":
        _need(isinstance(value, bool), f"malformed replay: {where} must be true or false")
    elif kind == "str":
        _need(isinstance(value, str) and len(value) <= spec["max_len"],
              f"malformed replay: {where} must be a string of at most {spec['max_len']} characters")  # fmt: skip
        _need(spec["enum"] is None or value in spec["enum"],
              f"malformed replay: {where} must be one of {', '.join(spec['enum'] or ())}")  # fmt: skip
    elif kind == "cell":
        _need(isinstance(value, list) and len(value) == 2, f"malformed replay: {where} must be a cell [row, col]")
        _check_value(_int(0, "last_row"), value[0], bounds, f"{where}[0]")
        _check_value(_int(0, "last_col"), value[1], bounds, f"{where}[1]")
    elif kind == "list":
        _check_list(spec, value, bounds, where)
    else:
        _need(isinstance(value, dict), f"malformed replay: {where} must be an object")
        for key, sub in spec["fields"].items():
            name = f"{where}.{key}" if where else key
            _need(key in value or key in spec["optional"], f"malformed replay: {name} is missing")
            if key in value:
                _check_value(sub, value[key], bounds, name)
        for key in value.keys() - spec["fields"].keys():  # fields this version does not read
            _check_finite(value[key], f"{where}.{key}" if where else str(key))


def _check_finite(value: Any, where: str) -> None:
    """Raise :class:`ReplayError` if ``value`` (a field the schema does not describe) holds a number JSON
    cannot carry (NaN, an infinity): the page is given the replay as strict JSON."""
    stack = [(value, where)]
    while stack:
        v, at = stack.pop()
        if isinstance(v, float):
            _need(math.isfinite(v), f"malformed replay: {at} = {v} is not a finite number")
        elif isinstance(v, dict):
            stack.extend((item, f"{at}.{k}") for k, item in v.items())
        elif isinstance(v, list):
            stack.extend((item, f"{at}[{i}]") for i, item in enumerate(v))


def _check_list(spec: dict[str, Any], value: Any, bounds: dict[str, int], where: str) -> None:
    _need(isinstance(value, list), f"malformed replay: {where} must be a list")
    length = bounds.get(spec["len"], spec["len"]) if isinstance(spec["len"], str) else spec["len"]
    _need(length is None or len(value) == length, f"malformed replay: {where} must list {length} items")
    _need(len(value) >= spec["min_len"], f"malformed replay: {where} must list at least {spec['min_len']} items")
    for i, item in enumerate(value):
        _check_value(spec["of"], item, bounds, f"{where}[{i}]")


def check_replay(data: Any) -> dict[str, Any]:
    """``data`` if it is a replay this version reads; else :class:`ReplayError` saying what is
    wrong (not a replay, a newer version, a missing or malformed field: every field's type, range
    and length, :data:`REPLAY_SCHEMA`).  The viewer's page runs the same checks on a replay it is
    given, with the same schema."""
    _need(isinstance(data, dict), "not a fireevac replay: the file holds no JSON object")
    _need(data.get("format") == REPLAY_FORMAT, f"not a fireevac replay: its 'format' is not {REPLAY_FORMAT!r}")
    version = data.get("version")
    _need(isinstance(version, int) and not isinstance(version, bool) and version >= 1,
          "malformed replay: 'version' must be a positive integer")  # fmt: skip
    _need(version <= REPLAY_VERSION, f"replay format version {version} is newer than this fireevac reads "
          f"(version {REPLAY_VERSION}): upgrade fireevac to open it")  # fmt: skip
    m = data.get("map")
    _need(isinstance(m, dict), "malformed replay: 'map' is missing")
    H, W, rows = m.get("height"), m.get("width"), m.get("rows")
    _need(isinstance(H, int) and isinstance(W, int) and H > 0 and W > 0, "malformed replay: bad map size")
    _need(isinstance(rows, list) and len(rows) == H and all(isinstance(r, str) and len(r) == W for r in rows),
          f"malformed replay: the map needs {H} rows of {W} characters")  # fmt: skip
    chars = set(TERRAIN_CHARS)
    _need(all(set(r) <= chars for r in rows), "malformed replay: the map has characters other than . # T A I")
    _need(isinstance(data.get("rescuers"), list) and isinstance(data.get("evacuees"), list),
          "malformed replay: 'rescuers' or 'evacuees' is missing")  # fmt: skip
    frames = data.get("frames")
    _need(isinstance(frames, list) and len(frames) > 0, "malformed replay: it has no frames")
    M, N = len(data["rescuers"]), len(data["evacuees"])
    for i, f in enumerate(frames):
        _need(isinstance(f, dict), f"malformed replay: frame {i} is not an object")
        _need(isinstance(f.get("rescuers"), list) and len(f["rescuers"]) == M,
              f"malformed replay: frame {i} does not list its {M} rescuers")  # fmt: skip
        _need(isinstance(f.get("evacuees"), list) and len(f["evacuees"]) == N,
              f"malformed replay: frame {i} does not list its {N} evacuees")  # fmt: skip
        for key in ("fire_on", "fire_off", "seen_on", "seen_off"):
            _need(isinstance(f.get(key), list), f"malformed replay: frame {i} has no list {key!r}")
    _check_value(REPLAY_SCHEMA, data, _bounds(data), "")
    return data


def load_replay(path: str | Path) -> dict[str, Any]:
    """Read and check a replay file (:func:`check_replay`) through the guarded JSON reader
    (:func:`fireevac.reading.read_json`); anything unreadable is a :class:`ReplayError` naming the file."""
    p = Path(path)
    try:
        data = read_json(p, "fireevac replay")
    except ReadError as exc:
        raise ReplayError(str(exc)) from None
    try:
        return check_replay(data)
    except ReplayError as exc:
        raise ReplayError(f"{p}: {exc}") from None


def replay_json(replay: dict[str, Any]) -> str:
    """The replay as compact JSON text (no NaN: missing numbers are null)."""
    return json.dumps(replay, separators=(",", ":"), allow_nan=False)


def write_replay(replay: dict[str, Any], path: str | Path) -> Path:
    """Write ``replay`` as JSON, atomically."""
    text = replay_json(replay).encode("utf-8")
    return atomic_write(path, lambda fh: fh.write(text))
