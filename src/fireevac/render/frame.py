"""One RGB frame of one environment, in the paper's colours.

The frame is a pure view over the simulation core: terrain from
``sim.city.terrain``, the true fire from ``sim.burning_grid``, fields of view
from ``sim.fov_grid`` (the core's own, never recomputed here) and agent
positions, headings, panic and mode from ``sim.state``.  It shows hidden truth
(the evacuee is drawn wherever it is), since it is meant for people watching an
episode, not for the rescuers.

Layout: a status line on top (t, panic, mode, outcome), the map below it, the
legend to the right of the map.  :func:`frame_layout` gives the pixel geometry
so that callers and tests can find a cell in a frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from functools import lru_cache

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from fireevac.core.outcome import MODE_NAMES, OUTCOME_NAMES
from fireevac.core.sim import Sim
from fireevac.settings import Range, check_numbers, declare_ranges

RGB = tuple[int, int, int]


@dataclass(frozen=True)
class RenderConfig:
    """Colours and sizes of a rendered frame.  Sizes are pixels unless a
    docstring says they are a fraction of a cell."""

    cell_px: int = 24
    """Side of one map cell; :meth:`for_map` makes it smaller for a large map."""
    max_map_px: int = 800
    """Largest side of the map, pixels, in the configuration :meth:`for_map` gives a large map (the
    cell shrinks to fit, to 1 pixel for a 512-cell side): maps up to 33 cells a side keep 24-pixel cells."""
    min_symbol_px: int = 10
    """Smallest size of an agent symbol (its half-diagonal or tip-to-centre length) and of the safe
    zone's radius, pixels: on small cells the symbols are drawn larger than a cell, to stay visible."""
    margin_px: int = 8
    """Blank border around the map, the legend and the status line."""
    legend_width_px: int = 150
    """Width of the legend column to the right of the map."""
    legend_row_px: int = 20
    """Height of one legend entry."""
    font_size: int = 12
    """Text size of the status line and legend (Pillow's built-in font)."""
    grid_line_px: int = 1
    """Width of the grid lines between cells; 0 draws none."""
    show_fov: bool = True
    """Shade the rescuers' fields of view."""

    background: RGB = (255, 255, 255)
    """Canvas colour around the map."""
    text_colour: RGB = (25, 25, 25)
    """Status line and legend text."""
    status_background: RGB = (235, 235, 235)
    """Background of the status line."""
    grid_colour: RGB = (205, 205, 205)
    """Grid lines between cells."""
    terrain_colours: tuple[RGB, RGB, RGB, RGB, RGB] = (
        (252, 252, 252),
        (128, 128, 128),
        (255, 160, 40),
        (250, 220, 30),
        (70, 170, 80),
    )
    """Fill of each terrain code: open, Type I (grey), Type II (orange), Type III (yellow), Type IV (green)."""
    fire_colour: RGB = (255, 120, 190)
    """A burning cell (the true fire, seen or not), pink as in the paper."""
    evacuee_colour: RGB = (215, 25, 30)
    """The evacuee's triangle, red."""
    casualty_colour: RGB = (90, 10, 10)
    """The evacuee's triangle once it is a casualty."""
    safe_zone_colour: RGB = (215, 25, 30)
    """The evacuee's safe-zone circle, red."""
    hlr_colour: RGB = (60, 110, 235)
    """The HLR's diamond, blue."""
    llr_colour: RGB = (15, 30, 160)
    """The LLR's triangle, darker blue so it stands out on the HLR's diamond."""
    outline_colour: RGB = (255, 255, 255)
    """Outline of agent symbols, so they read on any terrain."""
    hlr_fov_tint: RGB = (0, 150, 255)
    """Tint of cells in an HLR's field of view (light blue)."""
    llr_fov_tint: RGB = (60, 0, 200)
    """Tint of cells in an LLR's field of view (violet blue)."""
    fov_alpha: float = 0.30
    """Opacity of a field-of-view tint, in [0, 1]; overlapping views stack."""

    hlr_size: float = 0.46
    """Half-diagonal of the HLR's diamond, fraction of a cell."""
    llr_size: float = 0.40
    """Tip-to-centre length of the LLR's triangle, fraction of a cell."""
    evacuee_size: float = 0.46
    """Tip-to-centre length of the evacuee's triangle, fraction of a cell."""
    safe_zone_radius: float = 0.42
    """Radius of the safe-zone circle, fraction of a cell."""
    safe_zone_line_px: int = 3
    """Line width of the safe-zone circle."""

    def __post_init__(self) -> None:
        check_numbers(self, sep=".")  # the ranges declared below the class, colour components included
        if self.grid_line_px * 2 >= self.cell_px:
            raise ValueError(f"grid_line_px ({self.grid_line_px}) must be less than half of cell_px ({self.cell_px})")
        for f in fields(self):
            if f.name.endswith(_COLOUR_FIELDS):
                check_rgb(f.name, getattr(self, f.name))
        if len(self.terrain_colours) != 5:
            raise ValueError("terrain_colours needs 5 colours (open, Type I, II, III, IV)")
        for i, c in enumerate(self.terrain_colours):
            check_rgb(f"terrain_colours[{i}]", c)

    def for_map(self, H: int, W: int) -> RenderConfig:
        """This configuration with the cell size for an ``H x W`` map: ``cell_px``, or less so that the
        map is at most ``max_map_px`` pixels a side; below 12-pixel cells no grid lines are drawn."""
        px = max(1, min(self.cell_px, self.max_map_px // max(H, W, 1)))
        if px == self.cell_px:
            return self
        return replace(self, cell_px=px, grid_line_px=self.grid_line_px if px >= 12 else 0)


_COLOUR_FIELDS = ("_colour", "_tint", "background")
"""Endings of the names of the (r, g, b) fields of :class:`RenderConfig`."""


def check_rgb(name: str, c: object) -> None:
    """Refuse a colour that is not an (r, g, b) triple (the components' range is declared separately)."""
    if not (isinstance(c, tuple | list) and len(c) == 3):  # the components' range: RENDER_RANGES
        raise ValueError(f"{name} must be an (r, g, b) triple of integers in 0..255, got {c!r}")


_COLOUR = Range(0, 255, integer=True)
declare_ranges(
    RenderConfig,
    {
        "cell_px": Range(1, 128, integer=True),
        "max_map_px": Range(1, 100_000, integer=True),
        "min_symbol_px": Range(0, 1000, integer=True),
        "margin_px": Range(0, 1000, integer=True),
        "legend_width_px": Range(0, 4096, integer=True),
        "legend_row_px": Range(0, 1000, integer=True),
        "font_size": Range(1, 200, integer=True),
        "grid_line_px": Range(0, 64, integer=True),
        "fov_alpha": Range(0, 1),
        "hlr_size": Range(0, 1),
        "llr_size": Range(0, 1),
        "evacuee_size": Range(0, 1),
        "safe_zone_radius": Range(0, 1),
        "safe_zone_line_px": Range(0, 64, integer=True),
        **{f.name: _COLOUR for f in fields(RenderConfig) if f.name.endswith(_COLOUR_FIELDS + ("_colours",))},
    },
)


@dataclass(frozen=True)
class FrameLayout:
    """Pixel geometry of a frame: where the map, its cells and the legend lie."""

    width: int
    """Frame width."""
    height: int
    """Frame height."""
    cell_px: int
    """Side of one cell."""
    map_x: int
    """Left edge of the map."""
    map_y: int
    """Top edge of the map."""
    map_w: int
    """Map width (columns x cell_px)."""
    map_h: int
    """Map height (rows x cell_px)."""
    legend_x: int
    """Left edge of the legend column."""
    legend_y: int
    """Top edge of the legend column."""
    legend_w: int
    """Width of the legend column."""
    legend_h: int
    """Height of the legend column."""
    status_h: int
    """Height of the status line at the top."""

    def cell_box(self, row: int, col: int) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1) pixel box of a cell, x1 and y1 exclusive."""
        x0, y0 = self.map_x + col * self.cell_px, self.map_y + row * self.cell_px
        return x0, y0, x0 + self.cell_px, y0 + self.cell_px

    def cell_centre(self, row: int, col: int) -> tuple[int, int]:
        """(x, y) pixel at the centre of a cell."""
        x0, y0, _, _ = self.cell_box(row, col)
        return x0 + self.cell_px // 2, y0 + self.cell_px // 2


@lru_cache(maxsize=8)
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """Pillow's built-in font (shipped inside Pillow: nothing is downloaded)."""
    return ImageFont.load_default(size=size)


def _legend_entries(sim: Sim) -> list[tuple[str, str]]:
    kinds = set(sim.config.rescuers)
    entries = [
        ("terrain0", "Open ground"),
        ("terrain1", "Type I (building)"),
        ("terrain2", "Type II (trees)"),
        ("terrain3", "Type III (alley)"),
        ("terrain4", "Type IV (indoor)"),
        ("fire", "Fire"),
        ("evacuee", "Evacuee"),
        ("safe", "Safe zone"),
    ]
    if "hlr" in kinds:
        entries.append(("hlr", "HLR"))
    if "llr" in kinds:
        entries.append(("llr", "LLR"))
    if "hlr" in kinds:
        entries.append(("hlr_fov", "HLR field of view"))
    if "llr" in kinds:
        entries.append(("llr_fov", "LLR field of view"))
    return entries


def frame_layout(sim: Sim, config: RenderConfig | None = None) -> FrameLayout:
    """Pixel geometry of the frames :func:`render_frame` draws for ``sim``."""
    cfg = config or RenderConfig()
    m, px = cfg.margin_px, cfg.cell_px
    font = _font(cfg.font_size)
    _, top, _, bottom = font.getbbox("Ag")
    status_h = (bottom - top) + 2 * m
    map_w, map_h = sim.W * px, sim.H * px
    legend_h = len(_legend_entries(sim)) * cfg.legend_row_px
    legend_w = cfg.legend_width_px
    width = m + map_w + m + legend_w + m
    height = status_h + max(map_h, legend_h) + m
    return FrameLayout(
        width=width, height=height, cell_px=px, map_x=m, map_y=status_h, map_w=map_w, map_h=map_h,
        legend_x=m + map_w + m, legend_y=status_h, legend_w=legend_w, legend_h=legend_h, status_h=status_h,
    )  # fmt: skip


def _blend(base: np.ndarray, mask: np.ndarray, tint: RGB, alpha: float) -> None:
    base[mask] = base[mask] * (1.0 - alpha) + np.asarray(tint, dtype=np.float64) * alpha


def _map_pixels(sim: Sim, b: int, cfg: RenderConfig) -> np.ndarray:
    """Terrain, fire, field-of-view tints and grid lines as an (H*px, W*px, 3) array."""
    cells = np.asarray(cfg.terrain_colours, dtype=np.float64)[sim.city.terrain]
    cells[sim.burning_grid(b)] = cfg.fire_colour
    if cfg.show_fov and sim.M:
        fov = sim.fov_grid(b)
        kinds = np.array(sim.config.rescuers)
        for kind, tint in (("hlr", cfg.hlr_fov_tint), ("llr", cfg.llr_fov_tint)):
            for m in np.flatnonzero(kinds == kind):
                _blend(cells, fov[m], tint, cfg.fov_alpha)
    px = cfg.cell_px
    img = np.repeat(np.repeat(np.rint(cells).astype(np.uint8), px, axis=0), px, axis=1)
    g = cfg.grid_line_px
    if g:
        for k in range(g):
            img[k::px, :] = cfg.grid_colour
            img[:, k::px] = cfg.grid_colour
        img[-g:, :] = cfg.grid_colour
        img[:, -g:] = cfg.grid_colour
    return img


def _direction(heading: float) -> tuple[float, float]:
    """Unit vector of a heading in pixel coordinates (spec: x = col east, y = -row north)."""
    return math.cos(heading), -math.sin(heading)


def _triangle(cx: float, cy: float, heading: float, size: float) -> list[tuple[float, float]]:
    """Narrow isosceles triangle with a shallow notch in its base, tip along ``heading``, so the
    direction reads at a glance even a few pixels wide."""
    dx, dy = _direction(heading)
    nx, ny = -dy, dx
    back, half, notch = 0.75 * size, 0.5 * size, 0.35 * size
    return [
        (cx + dx * size, cy + dy * size),
        (cx - dx * back + nx * half, cy - dy * back + ny * half),
        (cx - dx * notch, cy - dy * notch),
        (cx - dx * back - nx * half, cy - dy * back - ny * half),
    ]


def _diamond(cx: float, cy: float, size: float) -> list[tuple[float, float]]:
    return [(cx, cy - size), (cx + size, cy), (cx, cy + size), (cx - size, cy)]


def _status_text(sim: Sim, b: int) -> str:
    s = sim.state
    t, T = int(s.t[b]), sim.config.max_steps
    panic = " ".join(f"{p:.2f}" for p in s.panic[b])
    mode = " ".join(MODE_NAMES[int(m)] for m in s.mode[b])
    seen = " ".join("yes" if v else "no" for v in s.in_view[b])
    outcome = OUTCOME_NAMES[int(s.outcome[b])]
    return f"t {t}/{T}   panic {panic}   mode {mode}   in view {seen}   {outcome}"


def _draw_legend(draw: ImageDraw.ImageDraw, sim: Sim, lay: FrameLayout, cfg: RenderConfig) -> None:
    font = _font(cfg.font_size)
    sw = max(8, min(cfg.legend_row_px - 6, 16))  # swatch side
    x = lay.legend_x
    white = np.asarray(cfg.terrain_colours[0], dtype=np.float64)
    for i, (key, label) in enumerate(_legend_entries(sim)):
        y = lay.legend_y + i * cfg.legend_row_px
        box = (x, y + (cfg.legend_row_px - sw) // 2, x + sw, y + (cfg.legend_row_px - sw) // 2 + sw)
        cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        if key.startswith("terrain") or key == "fire" or key.endswith("_fov"):
            if key.startswith("terrain"):
                fill = cfg.terrain_colours[int(key[-1])]
            elif key == "fire":
                fill = cfg.fire_colour
            else:
                tint = np.asarray(cfg.hlr_fov_tint if key == "hlr_fov" else cfg.llr_fov_tint, dtype=np.float64)
                fill = tuple(int(v) for v in np.rint(white * (1 - cfg.fov_alpha) + tint * cfg.fov_alpha))
            draw.rectangle((box[0], box[1], box[2] - 1, box[3] - 1), fill=fill, outline=cfg.grid_colour)
        elif key == "evacuee":
            draw.polygon(_triangle(cx, cy, math.pi / 2, sw * 0.5), fill=cfg.evacuee_colour)
        elif key == "safe":
            r = sw * 0.45
            draw.ellipse((cx - r, cy - r, cx + r, cy + r), outline=cfg.safe_zone_colour, width=cfg.safe_zone_line_px)
        elif key == "hlr":
            draw.polygon(_diamond(cx, cy, sw * 0.5), fill=cfg.hlr_colour)
        elif key == "llr":
            draw.polygon(_triangle(cx, cy, math.pi / 2, sw * 0.5), fill=cfg.llr_colour)
        _, top, _, bottom = font.getbbox(label)
        ty = y + (cfg.legend_row_px - (bottom - top)) / 2 - top
        draw.text((x + sw + 6, ty), label, fill=cfg.text_colour, font=font)


def render_frame(sim: Sim, b: int = 0, cell_px: int | None = None, config: RenderConfig | None = None) -> np.ndarray:
    """Draw env ``b`` of ``sim`` as an (height, width, 3) uint8 RGB frame.

    ``cell_px`` overrides ``config.cell_px``.  Paper colours:
    Type I grey, II orange, III yellow, IV green, fire pink, evacuee red
    triangle along its heading, safe zone red circle, HLR blue diamond, LLR
    blue triangle along its heading, fields of view as translucent blue tints.
    """
    cfg = config or RenderConfig()
    if cell_px is not None and cell_px != cfg.cell_px:
        cfg = replace(cfg, cell_px=int(cell_px))
    if not 0 <= b < sim.num_envs:
        raise IndexError(f"env index {b} out of range for a batch of {sim.num_envs}")
    lay = frame_layout(sim, cfg)
    canvas = np.empty((lay.height, lay.width, 3), dtype=np.uint8)
    canvas[:] = cfg.background
    canvas[: lay.status_h] = cfg.status_background
    canvas[lay.map_y : lay.map_y + lay.map_h, lay.map_x : lay.map_x + lay.map_w] = _map_pixels(sim, b, cfg)
    img = Image.fromarray(canvas)
    draw = ImageDraw.Draw(img)
    font = _font(cfg.font_size)
    _, top, _, _ = font.getbbox("Ag")
    draw.text((cfg.margin_px, cfg.margin_px - top), _status_text(sim, b), fill=cfg.text_colour, font=font)

    s, px = sim.state, cfg.cell_px

    def centre(r: int, c: int) -> tuple[float, float]:
        return lay.map_x + (c + 0.5) * px, lay.map_y + (r + 0.5) * px

    def size(fraction: float) -> float:
        """A symbol's size in pixels: ``fraction`` of a cell, at least ``min_symbol_px``."""
        return max(fraction * px, float(cfg.min_symbol_px)) if fraction > 0 else 0.0

    for n in range(sim.N):  # safe zones under everything else
        cx, cy = centre(*s.goal[b, n])
        rad = size(cfg.safe_zone_radius)
        draw.ellipse(
            (cx - rad, cy - rad, cx + rad, cy + rad), outline=cfg.safe_zone_colour, width=cfg.safe_zone_line_px
        )
    kinds = sim.config.rescuers
    for m, kind in enumerate(kinds):  # the HLR flies above: its big diamond goes below the others' symbols
        if kind == "hlr":
            cx, cy = centre(*s.resc_pos[b, m])
            draw.polygon(_diamond(cx, cy, size(cfg.hlr_size)), fill=cfg.hlr_colour, outline=cfg.outline_colour)
    for n in range(sim.N):
        cx, cy = centre(*s.evac_pos[b, n])
        colour = cfg.casualty_colour if MODE_NAMES[int(s.mode[b, n])] == "casualty" else cfg.evacuee_colour
        tri = _triangle(cx, cy, float(s.evac_heading[b, n]), size(cfg.evacuee_size))
        draw.polygon(tri, fill=colour, outline=cfg.outline_colour)
    for m, kind in enumerate(kinds):
        if kind == "llr":
            cx, cy = centre(*s.resc_pos[b, m])
            tri = _triangle(cx, cy, float(s.resc_heading[b, m]), size(cfg.llr_size))
            draw.polygon(tri, fill=cfg.llr_colour, outline=cfg.outline_colour)
    _draw_legend(draw, sim, lay, cfg)
    return np.array(img, dtype=np.uint8)
