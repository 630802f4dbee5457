"""Size and opening time of replay pages in headless Chromium, and the screenshots of docs/replay.md.

    python benchmarks/bench_replay.py                      # JSON with the figures
    python benchmarks/bench_replay.py --screenshots docs/img  # also the viewer's screenshots

Measures a 200-step replay of the scripted team on the default map (the
episode of ``tests/test_replay.py``'s size check: seed 63 starts indoors, where no rescuer reaches
or sees it, and the evacuee freezes there, so the episode runs its 200 steps with the team's
belief spread wide) and a 200-step replay of the random team on a generated 512 x 512 map: the
HTML size, and the time from asking Chromium for the page to the player having drawn its first
step (the median of ``--repeats`` fresh pages; ``page_ms`` is the page's own clock, from
navigation start to the end of its script).  Needs the ``browser`` extra and Debian's
``chromium`` (``FIREEVAC_CHROMIUM`` names another executable).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

LONG = {
    "max_steps": 200,
    "pair_radius": 1e3,
    "fire__p_fire": 0.05,
    "evacuee__freeze_max": 1.0,
    "evacuee__freeze_panic": 0.0,
    "evacuee__freeze_exponent": 0.01,
}
"""The 200-step scripted episode on the default map (seed 63)."""


def _record(policy: str, seed: int, config: dict, city=None) -> dict:
    from fireevac.cli import make_policy
    from fireevac.config import SimConfig
    from fireevac.core.sim import Sim
    from fireevac.render import run_episode

    sim = Sim(1, map=city if city is not None else "default", config=SimConfig.from_kwargs(**config))
    team = make_policy(policy, sim, 0)
    meta = {"policy": policy, "until_safe": not sim.config.stop_on_capture}
    return run_episode(sim, team, seed, record=False, replay=True, replay_meta=meta).replay


def _open(browser, path: Path, viewport=(1300, 1000)):
    page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
    problems: list[str] = []
    page.on("console", lambda m: problems.append(m.text) if m.type in ("error", "warning") else None)
    page.on("pageerror", lambda e: problems.append(str(e)))
    t0 = time.perf_counter()
    page.goto(path.as_uri())
    page.wait_for_function("window.fireevacViewer && window.fireevacViewer.ready")
    wall = time.perf_counter() - t0
    return page, wall, problems


def measure(browser, replay: dict, folder: Path, name: str, repeats: int) -> dict:
    from fireevac.render.viewer import write_html

    path = write_html(replay, folder / f"{name}.html")
    walls, page_ms = [], []
    for _ in range(repeats):
        page, wall, problems = _open(browser, path)
        if problems or page.evaluate("window.fireevacViewer.error"):
            raise RuntimeError(f"{name}: the page reported {problems or page.evaluate('window.fireevacViewer.error')}")
        walls.append(wall)
        page_ms.append(page.evaluate("window.fireevacViewer.loadMs"))
        page.close()
    return {
        "replay": name,
        "map": f"{replay['map']['height']}x{replay['map']['width']}",
        "steps": len(replay["frames"]) - 1,
        "html_bytes": path.stat().st_size,
        "open_s_median": round(statistics.median(walls), 3),
        "open_s_max": round(max(walls), 3),
        "page_ms_median": round(statistics.median(page_ms), 1),
    }


def screenshots(browser, folder: Path, out: Path) -> list[Path]:
    """The docs' screenshots: the scripted team's episode mid-search and at the interception, the
    same with the hidden truth off, the learned policy's value plot, and a newer-version replay."""
    from fireevac.render.replay import REPLAY_VERSION
    from fireevac.render.viewer import write_html

    out.mkdir(parents=True, exist_ok=True)
    until_safe = {"stop_on_capture": False, "max_steps": 200, "obs_time_horizon": 100}
    rep = _record("scripted", 2, until_safe)  # seen at step 6, then out of view and back before the capture
    scripted = write_html(rep, folder / "scripted.html")
    cap = rep["final"]["capture_step"][0]
    ever = [k for k, f in enumerate(rep["frames"]) if f["evacuees"][0]["in_view"]]
    lost = [k for k in range(ever[0], cap) if not rep["frames"][k]["evacuees"][0]["in_view"]] if ever else []
    trained = write_html(_record("trained", 3, until_safe), folder / "trained.html")
    newer = write_html(json.dumps({"format": "fireevac-replay", "version": REPLAY_VERSION + 1}), folder / "new.html")
    shots = []

    def shot(path: Path, name: str, step: int, untick: tuple[str, ...] = (), height: int = 860) -> None:
        page, _, problems = _open(browser, path, viewport=(1200, height))
        if problems:
            raise RuntimeError(f"{name}: {problems}")
        for layer in untick:
            page.click(f"#layer-{layer}")
        page.keyboard.press("Home")
        for _ in range(step):
            page.keyboard.press("ArrowRight")
        target = out / f"{name}.png"
        page.screenshot(path=str(target))
        page.close()
        shots.append(target)

    shot(scripted, "replay-scripted-search", ever[0] - 1 if ever else 5)
    shot(scripted, "replay-scripted-truth-off", lost[len(lost) // 2] if lost else cap, untick=("truth",))
    shot(trained, "replay-trained-value", 14)
    shot(newer, "replay-newer-version", 0, height=200)
    return shots


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5, help="fresh pages opened per replay (default: 5)")
    p.add_argument("--screenshots", metavar="DIR", default=None, help="also write the docs' screenshots there")
    args = p.parse_args(argv)
    from playwright.sync_api import sync_playwright

    from fireevac.world.generate import random_city

    exe = os.environ.get("FIREEVAC_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    if not exe:
        print("no chromium executable (apt-get install -y chromium)", file=sys.stderr)
        return 2
    long = _record("scripted", 63, LONG)
    big = _record("random", 2, {"max_steps": 200}, city=random_city(512, 512, seed=1))
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe)
        results = [measure(browser, long, Path(tmp), "default-200", args.repeats),
                   measure(browser, big, Path(tmp), "random-512x512", args.repeats)]  # fmt: skip
        if args.screenshots:
            for path in screenshots(browser, Path(tmp), Path(args.screenshots)):
                print(f"wrote {path}", file=sys.stderr)
        browser.close()
    print(json.dumps({"chromium": exe, "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
