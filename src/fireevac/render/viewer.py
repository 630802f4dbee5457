"""``fireevac replay``: a replay (:mod:`fireevac.render.replay`) as one self-contained HTML player.

The page is the template ``fireevac/data/viewer/replay.html`` (plain JavaScript and a canvas, no
build step, nothing fetched from the network) with the replay and the viewer's settings embedded
as JSON.  It draws in the GIFs' palette (:class:`~fireevac.render.frame.RenderConfig`) and adds
the layers a GIF cannot toggle: the fire the team has seen, the belief, the planned paths and the
hidden truth.  The page checks the replay itself, so a malformed or newer-version replay opened
in it (embedded, or through its "open another replay" button) shows a message instead of a
player.  Tour and schema: ``docs/replay.md``.
"""

from __future__ import annotations

import argparse
import html
import json
import re
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

from fireevac.atomic import atomic_write
from fireevac.render.frame import RenderConfig, check_rgb
from fireevac.render.replay import (
    REPLAY_FORMAT,
    REPLAY_SCHEMA,
    REPLAY_VERSION,
    ReplayError,
    load_replay,
    replay_json,
)
from fireevac.settings import Range, check_numbers, declare_ranges

RGB = tuple[int, int, int]
TEMPLATE = "data/viewer/replay.html"
"""The page's template, inside the ``fireevac`` package."""


@dataclass(frozen=True)
class ViewerConfig:
    """Sizes and colours of the HTML player's own; the colours and symbol sizes it shares with the
    GIFs (terrain, fire, agents, fields of view) come from a :class:`RenderConfig`."""

    max_map_px: int = 720
    """The map's longer side takes at most this many pixels (cells shrink on big maps)."""
    max_cell_px: int = 24
    """Cells are at most this many pixels wide (the GIFs' cell size)."""
    min_cell_px: int = 1
    """Cells are at least this many pixels wide (a 512 x 512 map then takes 512 pixels)."""
    min_symbol_px: int = 8
    """Agent symbols are at least this many pixels across, however small the cells."""
    fps: float = 4.0
    """Playback speed the page starts at, steps per second (one of :attr:`speeds`)."""
    speeds: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0)
    """Playback speeds offered, steps per second (up/down arrows move through them)."""
    zooms: tuple[int, ...] = (1, 2, 4, 8)
    """Zoom factors offered for the map (the page starts at 1: the whole map in view)."""
    path_line_px: int = 3
    """Width of the planned paths' lines (thinner on small cells)."""
    plot_width_px: int = 360
    """Width of each time plot (panic, reward, value)."""
    plot_height_px: int = 90
    """Height of each time plot."""
    seen_fire_colour: RGB = (185, 20, 105)
    """A burning cell the team has seen (the shared fire map), darker than the true fire's pink."""
    belief_colour: RGB = (110, 0, 160)
    """Dots of the policy's belief over the evacuee (area proportional to the mass)."""
    reward_colour: RGB = (30, 120, 60)
    """The reward plot's line."""
    value_colour: RGB = (15, 30, 160)
    """The value-estimate plot's line."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")
        if self.fps not in self.speeds:
            raise ValueError(f"fps ({self.fps}) must be one of the speeds {self.speeds}")
        if self.min_cell_px > self.max_cell_px:
            raise ValueError(f"min_cell_px ({self.min_cell_px}) must not exceed max_cell_px ({self.max_cell_px})")
        for f in fields(self):
            if f.name.endswith("_colour"):
                check_rgb(f.name, getattr(self, f.name))


_COLOUR = Range(0, 255, integer=True)
declare_ranges(
    ViewerConfig,
    {
        "max_map_px": Range(16, 8192, integer=True),
        "max_cell_px": Range(1, 128, integer=True),
        "min_cell_px": Range(1, 128, integer=True),
        "min_symbol_px": Range(1, 128, integer=True),
        "fps": Range(0, 1000, lo_open=True),
        "speeds": Range(0, 1000, lo_open=True),
        "zooms": Range(1, 64, integer=True),
        "path_line_px": Range(1, 64, integer=True),
        "plot_width_px": Range(60, 4096, integer=True),
        "plot_height_px": Range(30, 4096, integer=True),
        **{f.name: _COLOUR for f in fields(ViewerConfig) if f.name.endswith("_colour")},
    },
)


def _page_config(cfg: ViewerConfig, r: RenderConfig) -> dict[str, Any]:
    """What the page's script reads: the GIFs' palette, the viewer's settings and the schema it reads."""
    palette = {
        f.name: list(v) if isinstance(v := getattr(r, f.name), tuple) else v
        for f in fields(r)
        if f.name.endswith(("_colour", "_colours", "_tint", "background", "_alpha", "_size", "_radius", "_px"))
    }
    palette["terrain_colours"] = [list(c) for c in r.terrain_colours]
    own = {f.name: list(v) if isinstance(v := getattr(cfg, f.name), tuple) else v for f in fields(cfg)}
    return {"format": REPLAY_FORMAT, "version": REPLAY_VERSION, "schema": REPLAY_SCHEMA, "palette": palette, **own}


def _script_safe(text: str) -> str:
    """Text that can sit inside a ``<script type="application/json">`` element: every ``<`` as
    ``\\u003c`` (JSON reads it back as ``<``; outside a JSON string it cannot occur in valid JSON)."""
    return text.replace("<", "\\u003c")


def render_html(
    replay: dict[str, Any] | str,
    config: ViewerConfig | None = None,
    render: RenderConfig | None = None,
    title: str | None = None,
) -> str:
    """The player page for ``replay``: a replay dict, or JSON text embedded as it is (the page
    checks it and shows a message if it is not a replay it reads).  ``render``: the palette
    shared with the GIFs (default: theirs)."""
    cfg = config or ViewerConfig()
    text = replay if isinstance(replay, str) else replay_json(replay)
    if title is None:
        title = "fireevac replay"
        if isinstance(replay, dict):
            ep, m = replay.get("episode", {}), replay.get("map", {})
            who, where = ep.get("policy", "team"), m.get("name", "a map")
            title = f"fireevac replay: {who} on {where}, seed {ep.get('seed', '?')}"
    template = (resources.files("fireevac") / TEMPLATE).read_text(encoding="utf-8")
    page = _page_config(cfg, render or RenderConfig())
    values = {
        "__TITLE__": html.escape(title),
        "__VIEWER_CONFIG__": _script_safe(json.dumps(page, separators=(",", ":"))),
        "__REPLAY_DATA__": _script_safe(text),
    }
    return re.sub("|".join(values), lambda m: values[m.group(0)], template)


def write_html(
    replay: dict[str, Any] | str,
    path: str | Path,
    config: ViewerConfig | None = None,
    render: RenderConfig | None = None,
) -> Path:
    """Write the player page of ``replay`` (see :func:`render_html`) to ``path``, atomically."""
    data = render_html(replay, config, render).encode("utf-8")
    return atomic_write(path, lambda fh: fh.write(data))


# ----------------------------------------------------------------------------
# the command
# ----------------------------------------------------------------------------
def add_replay_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fireevac replay``."""
    p.add_argument("replay", metavar="REPLAY", help="replay file (JSON) written by `fireevac simulate --record` or "
                   "`fireevac evaluate --record-dir`")  # fmt: skip
    p.add_argument(
        "--out", default=None, metavar="PATH", help="HTML file to write (default: the replay's name with .html)"
    )


def run_replay(args: argparse.Namespace) -> int:
    """``fireevac replay``: check the replay and write its HTML player."""
    from fireevac.cliutil import UsageError, check_output_path

    src = Path(args.replay)
    if src.is_dir():
        raise UsageError(f"{str(src)!r} is a folder, not a replay file: give one of its replays (a .json file)")
    if not src.is_file():
        raise UsageError(f"no such replay file: {str(src)!r}")
    out = check_output_path(args.out if args.out is not None else src.with_suffix(".html"), ".html")
    try:
        replay = load_replay(src)
    except ReplayError as exc:
        raise UsageError(str(exc)) from None
    try:
        write_html(replay, out)
    except OSError as exc:
        raise UsageError(f"cannot write {str(out)!r}: {exc.strerror or exc}") from None
    size = out.stat().st_size
    print(f"wrote {out} ({size / 1e6:.2f} MB, {len(replay['frames']) - 1} steps); open it in any browser")
    return 0
