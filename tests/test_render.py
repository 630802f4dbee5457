"""Frames in the paper's colours, GIF writing and recorded episodes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from fireevac.config import SimConfig
from fireevac.core.sim import Sim
from fireevac.policies.base import RandomTeam
from fireevac.render import RenderConfig, frame_layout, render_frame, run_episode, write_gif
from fireevac.world.terrain import OPEN, TYPE_I, TYPE_II, TYPE_III, TYPE_IV

CFG = RenderConfig()


@pytest.fixture()
def sim() -> Sim:
    s = Sim(1)
    s.reset(seeds=7)
    return s


def _occupied(sim: Sim) -> set[tuple[int, int]]:
    s = sim.state
    cells = {tuple(p) for p in s.resc_pos[0]} | {tuple(p) for p in s.evac_pos[0]} | {tuple(p) for p in s.goal[0]}
    return {(int(r), int(c)) for r, c in cells}


def _free_cell(sim: Sim, terrain: int, avoid: set[tuple[int, int]] = frozenset()) -> tuple[int, int]:
    """A cell of ``terrain`` with no agent, safe zone, fire or field of view in or next to it."""
    busy = _occupied(sim) | set(avoid)
    fov = sim.fov_grid(0).any(axis=0)
    burning = sim.burning_grid(0)
    for r, c in np.argwhere(sim.city.terrain == terrain):
        near = {(r + dr, c + dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)}
        if not (near & busy) and not fov[r, c] and not burning[r, c]:
            return int(r), int(c)
    raise AssertionError(f"no free cell of terrain {terrain}")


def _pixel(frame: np.ndarray, xy: tuple[float, float]) -> tuple[int, int, int]:
    x, y = xy
    return tuple(int(v) for v in frame[int(round(y)), int(round(x))])


def _box_has(frame: np.ndarray, box: tuple[int, int, int, int], colour: tuple[int, int, int]) -> bool:
    x0, y0, x1, y1 = box
    return bool((frame[y0:y1, x0:x1] == np.array(colour, dtype=np.uint8)).all(axis=-1).any())


def test_frame_is_uint8_rgb_of_the_layout_size(sim):
    frame = render_frame(sim)
    lay = frame_layout(sim)
    assert frame.dtype == np.uint8 and frame.shape == (lay.height, lay.width, 3)
    assert lay.map_w == sim.W * CFG.cell_px and lay.map_h == sim.H * CFG.cell_px
    assert lay.legend_x >= lay.map_x + lay.map_w  # legend beside the map, not over it
    big, big_lay = render_frame(sim, cell_px=30), frame_layout(sim, RenderConfig(cell_px=30))
    assert big.shape == (big_lay.height, big_lay.width, 3)
    assert big.shape[1] > frame.shape[1]


@pytest.mark.parametrize("terrain", [OPEN, TYPE_I, TYPE_II, TYPE_III, TYPE_IV])
def test_terrain_cells_have_their_paper_colour(sim, terrain):
    r, c = _free_cell(sim, terrain)
    frame = render_frame(sim)
    assert _pixel(frame, frame_layout(sim).cell_centre(r, c)) == CFG.terrain_colours[terrain]


def test_paper_palette_reads_as_named():
    grey, orange, yellow, green = CFG.terrain_colours[1:]
    assert grey[0] == grey[1] == grey[2]
    assert orange[0] > orange[1] > orange[2]
    assert yellow[0] > 200 and yellow[1] > 200 and yellow[2] < 100
    assert green[1] > green[0] and green[1] > green[2]
    pink = CFG.fire_colour
    assert pink[0] == 255 and pink[2] > pink[1]
    for name in ("evacuee_colour", "safe_zone_colour"):
        red = getattr(CFG, name)
        assert red[0] > 180 and red[1] < 60 and red[2] < 60
    for name in ("hlr_colour", "llr_colour", "hlr_fov_tint", "llr_fov_tint"):
        blue = getattr(CFG, name)
        assert blue[2] > blue[0] and blue[2] > blue[1]
    assert CFG.hlr_fov_tint != CFG.llr_fov_tint


def test_fire_cell_is_pink(sim):
    r, c = _free_cell(sim, TYPE_I)
    sim.state.burning[0].reshape(sim.H, sim.W)[r, c] = True
    frame = render_frame(sim)
    assert _pixel(frame, frame_layout(sim).cell_centre(r, c)) == CFG.fire_colour


def test_fields_of_view_are_the_cores_tinted_exactly(sim):
    """Every cell's centre shows terrain (or fire) blended with the tint of each field of view
    that covers it, as the core computed them: nothing more, nothing less."""
    policy = RandomTeam(sim, seed=1)
    for _ in range(4):
        sim.step(policy.act({"vector": sim.obs_vector, "grid": sim.obs_grid}, np.zeros(1, bool)), auto_reset=False)
    frame, lay = render_frame(sim), frame_layout(sim)
    fov, burning = sim.fov_grid(0), sim.burning_grid(0)
    assert fov[0].any() and fov[1].any()
    busy = _occupied(sim)
    checked = 0
    for r in range(sim.H):
        for c in range(sim.W):
            if (r, c) in busy:
                continue
            want = np.array(CFG.fire_colour if burning[r, c] else CFG.terrain_colours[sim.city.terrain[r, c]], float)
            for m, kind in enumerate(sim.config.rescuers):
                if fov[m, r, c]:
                    tint = CFG.hlr_fov_tint if kind == "hlr" else CFG.llr_fov_tint
                    want = want * (1 - CFG.fov_alpha) + np.array(tint) * CFG.fov_alpha
            assert _pixel(frame, lay.cell_centre(r, c)) == tuple(int(v) for v in np.rint(want)), (r, c)
            checked += 1
    assert checked > sim.H * sim.W - 5


def test_show_fov_false_draws_no_tint(sim):
    frame = render_frame(sim, config=RenderConfig(show_fov=False))
    lay = frame_layout(sim)
    r, c = np.argwhere(sim.fov_grid(0)[0] & (sim.city.terrain == OPEN))[1]
    assert (int(r), int(c)) not in _occupied(sim)
    assert _pixel(frame, lay.cell_centre(r, c)) == CFG.terrain_colours[OPEN]


@pytest.mark.parametrize(
    ("heading", "ahead"),
    [(0.0, (1, 0)), (math.pi, (-1, 0)), (math.pi / 2, (0, -1)), (-math.pi / 2, (0, 1))],
)
def test_evacuee_is_a_red_triangle_pointing_along_its_heading(sim, heading, ahead):
    """Spec conventions: angle 0 points east (+x), pi/2 north (up, -y in pixels)."""
    r, c = _free_cell(sim, OPEN)
    sim.state.evac_pos[0, 0] = (r, c)
    sim.state.evac_heading[0, 0] = heading
    sim.state.fov[0] = False
    frame, lay = render_frame(sim), frame_layout(sim)
    assert _box_has(frame, lay.cell_box(r, c), CFG.evacuee_colour)
    x, y = lay.cell_centre(r, c)
    d = CFG.cell_px * 0.25
    assert _pixel(frame, (x + ahead[0] * d, y + ahead[1] * d)) == CFG.evacuee_colour
    assert _pixel(frame, (x - ahead[0] * d, y - ahead[1] * d)) != CFG.evacuee_colour


def test_llr_triangle_points_along_its_heading_and_hlr_is_a_diamond(sim):
    s = sim.state
    s.fov[0] = False
    hlr_cell = _free_cell(sim, TYPE_I)
    llr_cell = _free_cell(sim, OPEN, avoid={hlr_cell})
    s.resc_pos[0, 0], s.resc_pos[0, 1] = hlr_cell, llr_cell
    s.resc_heading[0, 1] = math.pi  # west
    frame, lay = render_frame(sim), frame_layout(sim)
    x, y = lay.cell_centre(*hlr_cell)
    d = CFG.hlr_size * CFG.cell_px * 0.8
    for dx, dy in ((d, 0), (-d, 0), (0, d), (0, -d)):  # diamond: corners on the axes
        assert _pixel(frame, (x + dx, y + dy)) == CFG.hlr_colour
    assert _pixel(frame, (x + d * 0.8, y + d * 0.8)) == CFG.terrain_colours[TYPE_I]  # ... not a square
    x, y = lay.cell_centre(*llr_cell)
    d = CFG.cell_px * 0.2
    assert _pixel(frame, (x - d, y)) == CFG.llr_colour
    assert _pixel(frame, (x + d, y)) != CFG.llr_colour


def test_safe_zone_is_a_red_circle(sim):
    s = sim.state
    s.fov[0] = False
    cell = _free_cell(sim, OPEN)
    s.goal[0, 0] = cell
    frame, lay = render_frame(sim), frame_layout(sim)
    x, y = lay.cell_centre(*cell)
    rad = CFG.safe_zone_radius * CFG.cell_px - 1
    for dx, dy in ((rad, 0), (-rad, 0), (0, rad), (0, -rad)):
        assert _pixel(frame, (x + dx, y + dy)) == CFG.safe_zone_colour
    assert _pixel(frame, (x, y)) == CFG.terrain_colours[OPEN]  # a ring: the cell stays visible


def test_legend_beside_the_map_shows_every_symbol(sim):
    frame, lay = render_frame(sim), frame_layout(sim)
    legend = (lay.legend_x, lay.legend_y, lay.legend_x + lay.legend_w, lay.legend_y + lay.legend_h)
    assert lay.legend_h > 0 and lay.legend_x + lay.legend_w <= frame.shape[1]
    for colour in (*CFG.terrain_colours[1:], CFG.fire_colour, CFG.evacuee_colour, CFG.safe_zone_colour,
                   CFG.hlr_colour, CFG.llr_colour):  # fmt: skip
        assert _box_has(frame, legend, colour), colour
    dark = (frame[legend[1] : legend[3], legend[0] : legend[2]] < 80).all(axis=-1).sum()
    assert dark > 200  # the labels' text


def test_status_line_changes_with_time(sim):
    lay = frame_layout(sim)
    before = render_frame(sim)[: lay.status_h]
    assert (before < 80).all(axis=-1).sum() > 50  # text is there
    sim.state.t[0] = 42
    after = render_frame(sim)[: lay.status_h]
    assert not np.array_equal(before, after)


def test_legend_lists_only_the_rescuers_present():
    solo, duo = Sim(1, config=SimConfig(rescuers=("hlr",))), Sim(1)
    assert frame_layout(solo).legend_h < frame_layout(duo).legend_h
    solo.reset(seeds=0)
    frame = render_frame(solo)
    lay = frame_layout(solo)
    legend = (lay.legend_x, lay.legend_y, lay.width, lay.legend_y + lay.legend_h)
    assert _box_has(frame, legend, CFG.hlr_colour) and not _box_has(frame, legend, CFG.llr_colour)


def test_several_evacuees_are_all_drawn():
    sim = Sim(1, config=SimConfig(n_evacuees=3))
    sim.reset(seeds=2)
    sim.state.fov[0] = False
    frame, lay = render_frame(sim), frame_layout(sim)
    for r, c in sim.state.evac_pos[0]:
        assert _box_has(frame, lay.cell_box(int(r), int(c)), CFG.evacuee_colour)


def test_render_config_refuses_bad_values(sim):
    with pytest.raises(ValueError, match="fov_alpha"):
        RenderConfig(fov_alpha=1.5)
    with pytest.raises(ValueError, match="cell_px"):
        RenderConfig(cell_px=2)
    with pytest.raises(ValueError, match="fire_colour"):
        RenderConfig(fire_colour=(300, 0, 0))
    with pytest.raises(IndexError):
        render_frame(sim, b=1)


# ----------------------------------------------------------------------------
# GIF
# ----------------------------------------------------------------------------
def _frames(n: int) -> list[np.ndarray]:
    out = []
    for i in range(n):
        f = np.full((20, 30, 3), 255, dtype=np.uint8)
        f[:, i * 3 : i * 3 + 3] = (200, 30, 30)
        out.append(f)
    return out


def test_write_gif_writes_every_frame_at_the_frame_rate(tmp_path):
    path = write_gif(_frames(5), tmp_path / "a.gif", fps=5)
    with Image.open(path) as im:
        assert im.n_frames == 5 and im.size == (30, 20)
        assert im.info["duration"] == 200 and im.info["loop"] == 0
        im.seek(3)
        rgb = np.array(im.convert("RGB"))
    assert (rgb[:, 9:12] == (200, 30, 30)).all() and (rgb[:, :9] == 255).all()
    assert [p.name for p in tmp_path.iterdir()] == ["a.gif"]  # no temporary file left behind


def test_write_gif_refuses_bad_input(tmp_path):
    with pytest.raises(ValueError, match="at least one frame"):
        write_gif([], tmp_path / "a.gif")
    with pytest.raises(ValueError, match="frame 1"):
        write_gif([np.zeros((4, 4, 3), np.uint8), np.zeros((5, 4, 3), np.uint8)], tmp_path / "a.gif")
    with pytest.raises(ValueError, match="uint8"):
        write_gif([np.zeros((4, 4, 3), np.float32)], tmp_path / "a.gif")
    with pytest.raises(ValueError, match="fps"):
        write_gif(_frames(2), tmp_path / "a.gif", fps=0)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "a.gif"
    path.write_bytes(b"old")

    def boom(self, fp, *args, **kwargs):
        fp.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(Image.Image, "save", boom)
    with pytest.raises(OSError, match="disk full"):
        write_gif(_frames(3), path)
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.gif"]


# ----------------------------------------------------------------------------
# run_episode
# ----------------------------------------------------------------------------
class _Recorder:
    """Wraps a policy, recording the ``first`` flags and observations it is given."""

    name = "recorder"

    def __init__(self, inner):
        self.inner, self.firsts, self.obs = inner, [], []

    def act(self, obs, first):
        self.firsts.append(first.copy())
        self.obs.append(obs)
        return self.inner.act(obs, first)


def test_run_episode_records_one_frame_per_step_and_the_final_truth():
    sim = Sim(1, config=SimConfig(max_steps=12))
    rec = _Recorder(RandomTeam(sim, seed=5))
    ep = run_episode(sim, rec, seed=11)
    assert 1 <= ep.steps <= 12 and len(ep.frames) == ep.steps + 1 and len(ep.rewards) == ep.steps
    assert ep.outcome in ("intercepted", "safe", "casualty", "truncated")
    assert int(ep.info["t"]) == ep.steps and ep.info["intercepted"].shape == (1,)
    assert [bool(f[0]) for f in rec.firsts] == [True] + [False] * (ep.steps - 1)
    assert rec.obs[0]["vector"] is not sim.obs_vector and rec.obs[0]["grid"] is not sim.obs_grid
    assert not np.array_equal(ep.frames[0], ep.frames[-1])
    assert ep.total_reward == pytest.approx(float(np.sum(ep.rewards)))


def test_run_episode_is_reproducible_and_can_skip_frames():
    sim = Sim(1, config=SimConfig(max_steps=15))
    a = run_episode(sim, RandomTeam(sim, seed=2), seed=4)
    b = run_episode(sim, RandomTeam(sim, seed=2), seed=4, record=False)
    assert b.frames == [] and a.steps == b.steps
    np.testing.assert_array_equal(a.rewards, b.rewards)
    np.testing.assert_array_equal(a.info["evacuee_pos"], b.info["evacuee_pos"])


def test_run_episode_needs_one_env():
    sim = Sim(2)
    with pytest.raises(ValueError, match="num_envs=1"):
        run_episode(sim, RandomTeam(sim), seed=0)
