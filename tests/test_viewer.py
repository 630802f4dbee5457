"""The replay's HTML player driven in a real browser (``docs/replay.md``): headless Chromium through
Playwright, the browser being Debian's ``chromium`` package (``executable_path``; Playwright's own
browser download is not used).

Without Playwright or Chromium these tests are skipped, unless ``FIREEVAC_REQUIRE_BROWSER`` is set:
``.ci/run`` installs both and sets it, so in CI they run or fail, never skip.  ``FIREEVAC_CHROMIUM``
names another Chromium executable.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from fireevac.cli import make_policy
from fireevac.config import SimConfig
from fireevac.core.sim import Sim
from fireevac.policies.base import RandomTeam
from fireevac.render import RenderConfig, run_episode
from fireevac.render.replay import REPLAY_VERSION, ReplayError, check_replay, runs_to_cells
from fireevac.render.viewer import write_html

REQUIRE_ENV = "FIREEVAC_REQUIRE_BROWSER"
"""Set (to anything but empty) where the browser tests must run: a missing browser fails them."""
CHROMIUM_ENV = "FIREEVAC_CHROMIUM"
"""Path of the Chromium executable, if not ``chromium`` on the PATH."""
PALETTE = RenderConfig()


def _absent(why: str):
    if os.environ.get(REQUIRE_ENV):
        pytest.fail(f"the browser tests must run here ({REQUIRE_ENV} is set), but {why}")
    pytest.skip(why)


@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _absent("the Python package playwright is missing (pip install -e '.[browser]')")
    exe = os.environ.get(CHROMIUM_ENV) or shutil.which("chromium") or shutil.which("chromium-browser")
    if not exe:
        _absent("no Chromium executable is installed (apt-get install -y chromium)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe)
        yield b
        b.close()


class Viewer:
    """One open page of the player, with every console error, warning and page error it logged."""

    def __init__(self, browser, path: Path):
        self.page = browser.new_page(viewport={"width": 1300, "height": 1000})
        self.problems: list[str] = []
        self.page.on("console", lambda m: self.problems.append(f"{m.type}: {m.text}") if m.type in
                     ("error", "warning") else None)  # fmt: skip
        self.page.on("pageerror", lambda e: self.problems.append(f"page error: {e}"))
        self.page.goto(path.as_uri())
        self.page.wait_for_function("window.fireevacViewer && window.fireevacViewer.ready")

    def step_text(self) -> str:
        return self.page.inner_text("#step")

    def step(self) -> int:
        return int(self.step_text().split()[1])

    def go_to(self, k: int) -> None:
        """Step ``k`` by the keyboard: Home, then the right arrow k times."""
        self.page.keyboard.press("Home")
        for _ in range(k):
            self.page.keyboard.press("ArrowRight")
        assert self.step() == k

    def pixel(self, x: int, y: int) -> tuple[int, int, int]:
        """The canvas pixel at (x, y), read from its PNG (reading the page's canvas with
        getImageData would make Chromium warn about repeated readbacks)."""
        import base64
        import io

        from PIL import Image

        png = base64.b64decode(self.canvas().split(",", 1)[1])
        with Image.open(io.BytesIO(png)) as im:
            return tuple(im.convert("RGB").getpixel((x, y)))

    def cell_pixel(self, r: int, c: int) -> tuple[int, int, int]:
        return self.pixel(*self.page.evaluate("([r, c]) => window.fireevacViewer.cellCentre(r, c)", [r, c]))

    def canvas(self) -> str:
        return self.page.evaluate("document.getElementById('map').toDataURL()")

    def toggle(self, layer: str) -> None:
        self.page.click(f"#layer-{layer}")

    def close(self) -> None:
        self.page.close()


@pytest.fixture(scope="module")
def episode(tmp_path_factory) -> tuple[dict, Path]:
    """Seed 3 of the scripted team, until safe: sightings, an interception, the guided walk."""
    sim = Sim(1, config=SimConfig.from_kwargs(stop_on_capture=False, max_steps=200, obs_time_horizon=100))
    rep = run_episode(sim, make_policy("scripted", sim, 0), 3, record=False, replay=True,
                      replay_meta={"policy": "scripted", "until_safe": True}).replay  # fmt: skip
    path = write_html(rep, tmp_path_factory.mktemp("viewer") / "episode.html")
    return rep, path


@pytest.fixture()
def viewer(browser, episode):
    v = Viewer(browser, episode[1])
    yield v
    v.close()


def _occupied(frame: dict) -> set[tuple[int, int]]:
    return {tuple(r["pos"]) for r in frame["rescuers"]}


def test_the_page_loads_without_console_errors(viewer, episode):
    rep, _ = episode
    assert viewer.problems == []
    assert viewer.page.evaluate("window.fireevacViewer.error") is None
    assert viewer.page.is_visible("#player") and not viewer.page.is_visible("#message")
    assert viewer.step_text() == f"step 0 / {len(rep['frames']) - 1}"
    assert viewer.page.evaluate("window.fireevacViewer.frames()") == len(rep["frames"])


def test_the_keys_step_play_and_pause(viewer, episode):
    last = len(episode[0]["frames"]) - 1
    viewer.page.keyboard.press("ArrowRight")
    assert viewer.step_text() == f"step 1 / {last}"
    for _ in range(3):
        viewer.page.keyboard.press("ArrowRight")
    viewer.page.keyboard.press("ArrowLeft")
    assert viewer.step() == 3
    viewer.page.keyboard.press("End")
    assert viewer.step() == last
    viewer.page.keyboard.press("ArrowRight")  # no step past the end
    assert viewer.step() == last
    viewer.page.keyboard.press("Home")
    for _ in range(6):
        viewer.page.keyboard.press("ArrowUp")  # the fastest speed
    assert viewer.page.input_value("#speed") == "32"
    viewer.page.keyboard.press(" ")
    viewer.page.wait_for_function("parseInt(document.getElementById('step').textContent.split(' ')[1]) >= 3")
    viewer.page.keyboard.press(" ")
    paused = viewer.step()
    viewer.page.wait_for_timeout(300)
    assert viewer.step() == paused and viewer.page.inner_text("#play") == "play"
    viewer.page.fill("#scrubber", "7")  # the scrubber
    assert viewer.step() == 7
    assert viewer.problems == []


def test_the_evacuee_cell_has_the_evacuee_colour(viewer, episode):
    rep, _ = episode
    frames = rep["frames"]
    seen = [k for k, f in enumerate(frames) if f["evacuees"][0]["in_view"]
            and tuple(f["evacuees"][0]["pos"]) not in _occupied(f)]  # fmt: skip
    hidden = [k for k, f in enumerate(frames) if not f["evacuees"][0]["in_view"]
              and tuple(f["evacuees"][0]["pos"]) not in _occupied(f)]  # fmt: skip
    assert seen and hidden
    for k in (seen[0], seen[-1], hidden[0]):
        viewer.go_to(k)  # hidden truth on: the evacuee is drawn wherever it is
        assert viewer.cell_pixel(*frames[k]["evacuees"][0]["pos"]) == PALETTE.evacuee_colour, k
    viewer.toggle("truth")  # off: only where the team sees it
    viewer.go_to(seen[0])
    assert viewer.cell_pixel(*frames[seen[0]]["evacuees"][0]["pos"]) == PALETTE.evacuee_colour
    viewer.go_to(hidden[0])
    assert viewer.cell_pixel(*frames[hidden[0]]["evacuees"][0]["pos"]) != PALETTE.evacuee_colour
    assert viewer.problems == []


def _plain_cells(rep: dict, k: int, H: int, W: int) -> tuple[np.ndarray, np.ndarray, set[int]]:
    """(burning, seen) masks at frame k and the cells with nothing drawn over them."""
    burning, seen = np.zeros(H * W, bool), np.zeros(H * W, bool)
    for f in rep["frames"][: k + 1]:
        burning[f["fire_off"]], burning[f["fire_on"]] = False, True
        seen[f["seen_off"]], seen[f["seen_on"]] = False, True
    f = rep["frames"][k]
    busy = set()
    for r in f["rescuers"]:
        busy |= set(runs_to_cells(r["fov"]).tolist()) | set(r["path"] or []) | {r["pos"][0] * W + r["pos"][1]}
    for e, ev in enumerate(f["evacuees"]):
        busy |= {ev["pos"][0] * W + ev["pos"][1]}
        busy |= {rep["evacuees"][e]["safe_zone"][0] * W + rep["evacuees"][e]["safe_zone"][1]}
    if f["policy"] and "belief" in f["policy"]:
        busy |= set(f["policy"]["belief"]["cells"])
    return burning, seen, busy


def test_toggling_the_fire_layer_changes_the_canvas(viewer, episode):
    rep, _ = episode
    H, W = rep["map"]["height"], rep["map"]["width"]
    k = len(rep["frames"]) - 2
    burning, seen, busy = _plain_cells(rep, k, H, W)
    unseen = [i for i in np.flatnonzero(burning & ~seen) if i not in busy]
    assert unseen
    r, c = divmod(int(unseen[0]), W)
    viewer.go_to(k)
    before = viewer.canvas()
    assert viewer.cell_pixel(r, c) == PALETTE.fire_colour
    viewer.toggle("fire")
    assert viewer.canvas() != before
    terrain = PALETTE.terrain_colours[rep["map"]["chars"][rep["map"]["rows"][r][c]]]
    assert viewer.cell_pixel(r, c) == terrain
    viewer.toggle("fire")
    assert viewer.canvas() == before
    assert viewer.problems == []


def test_every_layer_toggle_redraws(viewer, episode):
    rep, _ = episode
    H, W = rep["map"]["height"], rep["map"]["width"]
    frames = rep["frames"]
    ks = [k for k in range(len(frames) - 1) if _plain_cells(rep, k, H, W)[1].any()
          and any(r["path"] for r in frames[k]["rescuers"]) and frames[k]["policy"]["belief"]["cells"]]  # fmt: skip
    assert ks
    viewer.go_to(ks[0])
    for layer in ("terrain", "fire", "seen", "fov", "belief", "paths", "truth"):
        before = viewer.canvas()
        viewer.toggle(layer)
        assert viewer.canvas() != before, layer
        viewer.toggle(layer)
        assert viewer.canvas() == before, layer
    assert viewer.problems == []


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("{not json", "the JSON cannot be read"),
        (json.dumps({"format": "fireevac-replay", "version": REPLAY_VERSION + 1}), "newer than this viewer reads"),
        (
            json.dumps({"format": "fireevac-replay", "version": 1, "map": {"height": 2, "width": 2, "rows": [".."]}}),
            "2 rows of 2",
        ),
        ('{"format": "something else"}', "not a fireevac replay"),
        ("[]", "not a fireevac replay"),
    ],
)
def test_a_malformed_replay_shows_the_message(browser, tmp_path, text, needle):
    v = Viewer(browser, write_html(text, tmp_path / "bad.html"))
    try:
        assert v.page.is_visible("#message") and not v.page.is_visible("#player")
        message = v.page.inner_text("#message")
        assert "Cannot show this replay." in message and needle in message, message
        assert needle in v.page.evaluate("window.fireevacViewer.error")
        assert v.problems == []
    finally:
        v.close()


def test_a_replay_opened_in_the_page_is_checked(viewer, episode, tmp_path):
    rep, _ = episode
    newer = tmp_path / "newer.json"
    newer.write_text(json.dumps({**rep, "version": REPLAY_VERSION + 1}))
    viewer.page.set_input_files("#file", str(newer))
    viewer.page.wait_for_selector("#message", state="visible")
    assert "newer.json: This replay is format version" in viewer.page.inner_text("#message")
    assert not viewer.page.is_visible("#player")
    good = tmp_path / "good.json"
    good.write_text(json.dumps(rep))
    viewer.page.set_input_files("#file", str(good))
    viewer.page.wait_for_selector("#player", state="visible")
    assert not viewer.page.is_visible("#message") and viewer.step() == 0
    assert viewer.problems == []


def test_a_512_by_512_map_plays(browser, tmp_path):
    from fireevac.world.generate import random_city

    sim = Sim(1, map=random_city(512, 512, seed=1), config=SimConfig.from_kwargs(max_steps=12))
    rep = run_episode(sim, RandomTeam(sim, 0), 2, record=False, replay=True).replay
    v = Viewer(browser, write_html(rep, tmp_path / "big.html"))
    try:
        assert v.problems == [] and v.page.evaluate("window.fireevacViewer.error") is None
        assert v.page.evaluate("[document.getElementById('map').width, document.getElementById('map').height]") == [
            512,
            512,
        ]
        last = len(rep["frames"]) - 1
        far = [k for k, f in enumerate(rep["frames"]) if all(
            np.hypot(*np.subtract(r["pos"], f["evacuees"][0]["pos"])) > 16 for r in f["rescuers"])]  # fmt: skip
        assert far
        v.go_to(far[-1])
        assert v.cell_pixel(*rep["frames"][far[-1]]["evacuees"][0]["pos"]) == PALETTE.evacuee_colour
        v.page.keyboard.press("Home")
        for _ in range(6):
            v.page.keyboard.press("ArrowUp")
        v.page.keyboard.press(" ")
        v.page.wait_for_function(f"document.getElementById('step').textContent === 'step {last} / {last}'")
        v.page.select_option("#zoom", "4")
        assert v.page.evaluate("document.getElementById('map').width") == 2048
        assert v.problems == []
    finally:
        v.close()


# ----------------------------------------------------------------------------
# hostile replays: nothing a replay holds runs as script
# ----------------------------------------------------------------------------
INJECTION = "<IMG SRC=X ONERROR=&#X61;&#X6C;&#X65;&#X72;&#X74;(1)><img src=x onerror='window.__injected=1'>"


@pytest.mark.parametrize(
    ("where", "needle"),
    [("kind", "rescuers[0].kind must be one of hlr, llr"), ("t", "frames[0].t must be an integer")],
)
def test_markup_in_a_replay_field_is_refused_and_never_runs(browser, episode, tmp_path, where, needle):
    rep = json.loads(json.dumps(episode[0]))
    if where == "kind":
        rep["rescuers"][0]["kind"] = INJECTION
    else:
        rep["frames"][0]["t"] = INJECTION
    with pytest.raises(ReplayError, match=re.escape(needle)):
        check_replay(rep)
    v = Viewer(browser, write_html(json.dumps(rep), tmp_path / "hostile.html"))  # the page's own check
    try:
        assert needle in v.page.evaluate("window.fireevacViewer.error")
        assert v.page.evaluate("window.__injected === undefined")
        assert v.page.query_selector("#panel img") is None and v.page.query_selector("#message img") is None
    finally:
        v.close()


def test_markup_in_a_free_text_field_is_shown_as_text(browser, episode, tmp_path):
    rep = json.loads(json.dumps(episode[0]))
    rep["episode"]["policy"] = INJECTION  # a policy's name is free text: shown, never parsed as HTML
    v = Viewer(browser, write_html(rep, tmp_path / "named.html"))
    try:
        v.go_to(1)
        assert INJECTION in v.page.inner_text("#panel")
        assert v.page.query_selector("#panel img") is None and v.page.evaluate("window.__injected === undefined")
        assert v.problems == []
    finally:
        v.close()


def test_a_frame_without_a_position_is_refused_by_the_page(browser, episode, tmp_path):
    rep = json.loads(json.dumps(episode[0]))
    del rep["frames"][2]["evacuees"][0]["pos"]
    v = Viewer(browser, write_html(json.dumps(rep), tmp_path / "nopos.html"))
    try:
        assert "frames[2].evacuees[0].pos is missing" in v.page.evaluate("window.fireevacViewer.error")
        assert v.problems == []
    finally:
        v.close()
