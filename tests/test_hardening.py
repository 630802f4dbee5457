"""Issue 15: every bad setting refused up front, no traceback for a user mistake, training runs that
survive their own settings and kills, and the probe's positive findings (malicious pickles never run,
killed writes never leave a torn file)."""

from __future__ import annotations

import csv
import dataclasses
import errno
import json
import math
import os
import pickle
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from fireevac import cli
from fireevac.config import ConfigError, SimConfig, build_config
from fireevac.settings import parse_assignments
from fireevac.world.maps import MapError
from fireevac.world.scenario import parse_scenario, read_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = json.loads((ROOT / "src/fireevac/data/maps/default.scenario.json").read_text())


def _user_error(rc: int, err: str, *needles: str) -> None:
    assert rc == 2, err
    assert err.startswith("fireevac: error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, (n, err)


# ----------------------------------------------------------------------------
# point 3: scenario files
# ----------------------------------------------------------------------------
def _scenario(**changes) -> str:
    return json.dumps({**SCENARIO, **changes})


@pytest.mark.parametrize(
    ("text", "words"),
    [
        (_scenario(fire_origins=[[1000000000000000000000, 6]]), "fire_origins[0]"),
        (_scenario(fire_origins=[[6, -(10**30)]]), "fire_origins[0]"),
        (_scenario(pairs=[{"start": [2**63, 0], "safe": [24, 20]}]), "pairs[0].start"),
        (_scenario(rescuer_starts={"llr": [12, 10**25]}), "rescuer_starts.llr"),
        (_scenario(rescuer_starts=[[12, 12]]), "rescuer_starts"),
        (_scenario(rescuer_starts="hlr"), "rescuer_starts"),
        (_scenario(rescuer_starts=5), "rescuer_starts"),
        ("[" * 100_000 + "]" * 100_000, "nested"),
        ('{"fire_origins": ' + "[" * 50_000 + "]" * 50_000 + "}", "nested"),
    ],
)
def test_malformed_scenario_json_is_a_map_error(tmp_path, text: str, words: str) -> None:
    """Huge integers (OverflowError), a non-object rescuer_starts (AttributeError) and deep nesting
    (RecursionError) are MapErrors naming the file and the entry, from the API and the CLI."""
    with pytest.raises(MapError, match="bad.json") as exc:
        parse_scenario(text, "bad.json")
    assert words in str(exc.value)
    path = tmp_path / "bad.scenario.json"
    path.write_text(text)
    with pytest.raises(MapError, match="bad.scenario.json"):
        read_scenario(path)


def test_scenario_file_not_utf8_is_a_map_error(tmp_path, capsys) -> None:
    path = tmp_path / "latin.scenario.json"
    path.write_bytes(b'{"fire_origins": [[6, 6]], "pairs": "\xff\xfe"}')
    with pytest.raises(MapError, match=r"latin\.scenario\.json: not UTF-8 text"):
        read_scenario(path)
    rc = cli.main(["simulate", "--policy", "random", "--scenario", str(path), "--out", str(tmp_path / "x.gif")])
    _user_error(rc, capsys.readouterr().err, "latin.scenario.json", "not UTF-8")


def test_malformed_scenario_on_the_command_line_exits_2(tmp_path, capsys) -> None:
    for name, text in (
        ("huge", _scenario(fire_origins=[[10**21, 6]])),
        ("list", _scenario(rescuer_starts=[[12, 12]])),
        ("deep", "[" * 100_000 + "]" * 100_000),
    ):
        path = tmp_path / f"{name}.scenario.json"
        path.write_text(text)
        rc = cli.main(["simulate", "--policy", "random", "--scenario", str(path), "--out", str(tmp_path / "x.gif")])
        _user_error(rc, capsys.readouterr().err, f"{name}.scenario.json")
    assert not (tmp_path / "x.gif").exists()


# ----------------------------------------------------------------------------
# point 3: --set values the core cannot hold
# ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("setting", "words"),
    [
        ("pair_radius=.inf", ("pair_radius", "[0, 1024]")),
        ("fire_radius=.inf", ("fire_radius", "[0, 1024]")),
        ("llr.fov_radius=.inf", ("llr.fov_radius", "(0, 1024]")),
        ("evacuee.view_radius=.inf", ("evacuee.view_radius", "(0, 1024]")),
        ("evacuee.view_radius=.nan", ("evacuee.view_radius", "(0, 1024]")),
        ("max_steps=9223372036854775808", ("max_steps", "<= 1000000000")),
        ("hlr.speed=100000000000000000000", ("hlr.speed", "<= 1024")),
        ("hlr.speed=1e20", ("hlr.speed", "<= 1024")),
        ("hlr.speed=1.0e+20", ("hlr.speed", "<= 1024")),
        ("llr.action_radius=1e300", ("llr.action_radius", "(0, 1024]")),
        ("reward.alpha=.nan", ("reward.alpha", "(0, 1e+06]")),
        ("reward.c_capture=.inf", ("reward.c_capture", "[-1e+06, 1e+06]")),
    ],
)
def test_set_values_the_core_cannot_hold_are_refused_up_front(tmp_path, capsys, setting, words) -> None:
    out = tmp_path / "x.gif"
    rc = cli.main(["simulate", "--policy", "random", "--set", setting, "--out", str(out)])
    err = capsys.readouterr().err
    _user_error(rc, err, *words)
    assert not out.exists()


def test_set_numbers_in_exponent_notation_are_numbers(tmp_path) -> None:
    """YAML 1.1 reads 1e3 as a string; a number setting takes it as the number it spells."""
    assert build_config(parse_assignments(["llr.fov_radius=1e3", "max_steps=2e2"])).llr.fov_radius == 1000.0
    assert build_config(parse_assignments(["max_steps=2e2"])).max_steps == 200
    with pytest.raises(ConfigError, match=r"max_steps.*an integer >= 1 and <= 1000000000"):
        build_config(parse_assignments(["max_steps=2.5"]))


# ----------------------------------------------------------------------------
# point 3: checkpoints that are not what they claim; point 5: the unsafe-checkpoint message
# ----------------------------------------------------------------------------
SHIPPED = ROOT / "src/fireevac/data/policies/trained.pt"


def _shipped() -> dict:
    return torch.load(SHIPPED, map_location="cpu", weights_only=True)


def _evaluate(policy: Path, tmp_path: Path) -> list[str]:
    return ["evaluate", "--policy", str(policy), "--episodes", "2", "--no-progress",
            "--records", str(tmp_path / "records.csv")]  # fmt: skip


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"shapes": "vector"}, "shapes"),
        ({"shapes": {"vector": "14", "grid": [7, 25, 25], "action": [5]}}, "shapes"),
        ({"frames": "many"}, "frames"),
        ({"config": [1, 2]}, "config"),
        ({"model": {"x": 1}}, "model"),
    ],
)
def test_malformed_checkpoint_entries_are_refused_naming_the_file(tmp_path, capsys, change, words) -> None:
    from fireevac.train.checkpoint import CheckpointError, load_checkpoint

    path = tmp_path / "odd.pt"
    torch.save({**_shipped(), **change}, path)
    with pytest.raises(CheckpointError, match="odd.pt") as exc:
        load_checkpoint(path)
    assert words in str(exc.value)
    rc = cli.main(_evaluate(path, tmp_path))
    _user_error(rc, capsys.readouterr().err, "odd.pt", words)


def test_checkpoint_with_non_finite_weights_is_refused(tmp_path, capsys) -> None:
    from fireevac.train.checkpoint import CheckpointError, load_checkpoint

    ckpt = _shipped()
    for k in ckpt["model"]:
        if k.endswith("vec_fc.0.bias"):
            ckpt["model"][k][3] = float("nan")
    path = tmp_path / "diverged.pt"
    torch.save(ckpt, path)
    with pytest.raises(CheckpointError, match=r"diverged\.pt holds NaN or infinite weights .*vec_fc\.0\.bias"):
        load_checkpoint(path)
    rc = cli.main(["simulate", "--policy", str(path), "--out", str(tmp_path / "x.gif")])
    _user_error(rc, capsys.readouterr().err, "diverged.pt", "NaN or infinite weights")


def _nan_policy(path: Path) -> Path:
    """The shipped policy with finite weights that overflow to inf - inf = NaN in the actor."""
    ckpt = _shipped()
    for k, v in ckpt["model"].items():
        if k.endswith("vec_fc.0.bias"):
            v.fill_(1e30)
        if k.endswith(("actor_head.0.weight", "actor.module.1.module.0.0.weight")):
            v[:, 0::2] = 3e38
            v[:, 1::2] = -3e38
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values() if v.is_floating_point())
    torch.save(ckpt, path)
    return path


def test_policy_producing_invalid_actions_is_named(tmp_path, capsys) -> None:
    """A checkpoint whose (finite) weights produce NaN actions: the error says the policy produced
    invalid actions and names the file (it was the core's 'actions contain NaN')."""
    from fireevac.core.sim import Sim
    from fireevac.policies.registry import PolicyError, make_policy
    from fireevac.train import loaders
    from fireevac.train.policy import load_policy

    path = _nan_policy(tmp_path / "overflow.pt")
    sim = Sim(2)
    sim.reset(0)
    obs, first = {"vector": sim.obs_vector, "grid": sim.obs_grid}, np.ones(2, bool)
    assert np.isnan(load_policy(path, sim).act(obs, first)).any()  # the premise
    loaders.register()
    team = make_policy(str(path), sim)
    with pytest.raises(PolicyError, match=r"overflow\.pt produced invalid actions \(NaN"):
        team.act(obs, first)
    rc = cli.main(_evaluate(path, tmp_path))
    _user_error(rc, capsys.readouterr().err, "overflow.pt", "produced invalid actions")
    rc = cli.main(["simulate", "--policy", str(path), "--out", str(tmp_path / "x.gif")])
    _user_error(rc, capsys.readouterr().err, "overflow.pt", "produced invalid actions")


class _Payload:
    """Unpickling this runs ``open(path, 'w')``: a file appears if a loader executed the pickle."""

    def __init__(self, path: Path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _malicious_files(tmp_path: Path) -> tuple[Path, list[Path]]:
    marker = tmp_path / "PAYLOAD_RAN"
    plain = tmp_path / "plain_pickle.pt"
    plain.write_bytes(pickle.dumps({"format": "fireevac-ppo-checkpoint", "x": _Payload(marker)}, protocol=2))
    zipped = tmp_path / "torch_zip.pt"
    torch.save({**_shipped(), "extra": _Payload(marker)}, zipped)
    assert not marker.exists()
    return marker, [plain, zipped]


def test_unsafe_checkpoint_message_is_whole_and_gives_no_unsafe_advice(tmp_path) -> None:
    """Point 5: the refusal was cut at 300 characters and repeated torch's advice to set
    weights_only=False.  It now says plainly what the file is not."""
    from fireevac.train.checkpoint import CheckpointError, load_checkpoint

    marker, files = _malicious_files(tmp_path)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(SHIPPED.read_bytes()[:5000])
    text = tmp_path / "text.pt"
    text.write_text("hello")
    for path in [*files, truncated, text]:
        with pytest.raises(CheckpointError) as exc:
            load_checkpoint(path)
        msg = str(exc.value)
        assert msg.startswith(f"{path} is not a fireevac checkpoint"), msg
        assert "False" not in msg and "trusted source" not in msg and "file an issue" not in msg.lower(), msg
        assert msg.endswith(")") and "\n" not in msg, msg
    for path in files:
        with pytest.raises(CheckpointError, match="Python objects other than tensors"):
            load_checkpoint(path)
    for path in (truncated, text):
        with pytest.raises(CheckpointError, match="not a readable torch file"):
            load_checkpoint(path)
    assert not marker.exists()


def test_malicious_pickle_never_executes(tmp_path, capsys) -> None:
    """The probe's positive finding, kept: a pickle whose loading would create a file, given to
    evaluate --policy, train --init and train --resume, is refused and never runs."""
    marker, files = _malicious_files(tmp_path)
    for path in files:
        rc = cli.main(_evaluate(path, tmp_path))
        _user_error(rc, capsys.readouterr().err, path.name, "not a fireevac checkpoint")
        rc = cli.main(["train", "--init", str(path), "--set", "progress=false", "--run-dir", str(tmp_path / "r")])
        _user_error(rc, capsys.readouterr().err, path.name, "not a fireevac checkpoint")
        run = tmp_path / f"run_{path.stem}"
        (run / "checkpoints").mkdir(parents=True)
        (run / "checkpoints" / "ckpt_0000001024.pt").write_bytes(path.read_bytes())
        rc = cli.main(["train", "--resume", str(run)])
        _user_error(rc, capsys.readouterr().err, "ckpt_0000001024.pt", "not a fireevac checkpoint")
    assert not marker.exists()
    assert not (tmp_path / "r").exists()


# ----------------------------------------------------------------------------
# point 3: run folders that cannot be written; points 6 and 7: resume
# ----------------------------------------------------------------------------
TINY = [
    "frames_per_batch=256", "sub_batch_size=128", "num_envs=8", "num_epochs=1", "eval_episodes=2",
    "eval_interval=0", "checkpoint_interval=256", "progress=false", "warm_start=none",
]  # fmt: skip
"""A PPO run of a few seconds per 256 frames, no warm start."""


def _train_argv(*sets: str) -> list[str]:
    return ["train", *(a for s in (*TINY, *sets) for a in ("--set", s))]


def test_run_dir_that_cannot_be_created_is_refused_up_front(tmp_path, capsys, monkeypatch) -> None:
    """A read-only place (OSError 30) or a path through a file: exit 2 before any training."""
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    rc = cli.main(_train_argv("total_frames=256") + ["--run-dir", str(blocker / "run")])
    _user_error(rc, capsys.readouterr().err, "cannot write the run folder", str(blocker / "run"))
    real_mkdir = os.mkdir
    readonly = tmp_path / "readonly"

    def mkdir(path, *args, **kwargs):
        if str(path).startswith(str(readonly)):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_mkdir(path, *args, **kwargs)

    monkeypatch.setattr(os, "mkdir", mkdir)
    rc = cli.main(_train_argv("total_frames=256") + ["--run-dir", str(readonly / "run")])
    _user_error(rc, capsys.readouterr().err, "cannot write the run folder", "Read-only file system")


def test_disk_full_during_training_is_an_error_not_a_traceback(tmp_path, capsys, monkeypatch) -> None:
    """A write that fails mid-run (OSError 28, which names no file): exit 2 naming the file, and the
    temporary file of the failed write removed."""

    def full(obj, f):
        f.write(b"partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(torch, "save", full)
    run = tmp_path / "run"
    rc = cli.main(_train_argv("total_frames=256") + ["--run-dir", str(run)])
    _user_error(rc, capsys.readouterr().err, "No space left on device", str(run / "checkpoints/ckpt_0000000256.pt"))
    assert not list(run.rglob("*.pt*"))


def test_a_failed_write_names_the_file_and_leaves_no_temporary(tmp_path) -> None:
    from fireevac.atomic import atomic_write

    target = tmp_path / "table.csv"

    def full(f):
        f.write(b"half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # a real full disk names no file

    with pytest.raises(OSError) as exc:
        atomic_write(target, full)
    assert exc.value.errno == errno.ENOSPC and exc.value.filename == str(target)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(PermissionError) as exc:  # the subclass survives
        atomic_write(target, lambda f: (_ for _ in ()).throw(OSError(errno.EACCES, "Permission denied")))
    assert exc.value.filename == str(target)


def test_evaluate_records_on_a_full_disk_is_an_error_not_a_traceback(tmp_path, capsys, monkeypatch) -> None:
    import fireevac.atomic

    records = tmp_path / "records.csv"
    real = os.replace

    def replace(src, dst):
        if str(dst) == str(records):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(src, dst)

    monkeypatch.setattr(fireevac.atomic.os, "replace", replace)
    argv = ["evaluate", "--policy", "random", "--episodes", "2", "--no-progress", "--records", str(records)]
    _user_error(cli.main(argv), capsys.readouterr().err, str(records), "No space left on device")
    assert list(tmp_path.iterdir()) == []


def _rows(run: Path) -> list[tuple[int, str]]:
    with open(run / "scalars.csv", newline="") as f:
        return [(int(r["frames"]), r["tag"]) for r in csv.DictReader(f)]


def test_resume_cleans_litter_drops_logged_rows_past_the_checkpoint_and_skips_a_corrupt_one(
    tmp_path, capsys, monkeypatch
) -> None:
    """Points 6 and 7.  A run killed at 768 frames, its last checkpoint (512) written and a newer
    one (768) torn, temporary files of interrupted writes beside them, scalars logged up to 768: resume
    removes the temporaries, moves the torn checkpoint aside and says so, continues from 512, and
    no (frames, tag) pair is logged twice, in scalars.csv or in TensorBoard's event files."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from fireevac.train.checkpoint import latest_checkpoint, load_checkpoint
    from fireevac.train.ppo import Trainer

    real = Trainer.iterate
    calls = {"n": 0}

    def iterate(self):
        calls["n"] += 1
        if calls["n"] == 4:  # after the rows of 768 frames were logged
            raise KeyboardInterrupt
        return real(self)

    run = tmp_path / "run"
    monkeypatch.setattr(Trainer, "iterate", iterate)
    argv = _train_argv("total_frames=1024", "checkpoint_interval=512") + ["--run-dir", str(run)]
    assert cli.main(argv) == 130
    monkeypatch.setattr(Trainer, "iterate", real)
    ckpts = run / "checkpoints"
    assert [p.name for p in ckpts.iterdir()] == ["ckpt_0000000512.pt"]
    (ckpts / "ckpt_0000000768.pt").write_bytes((ckpts / "ckpt_0000000512.pt").read_bytes()[:1000])
    litter = [ckpts / ".ckpt_0000001024.pt.k2j3h4.tmp", run / ".policy.pt.abc123.tmp"]
    for p in litter:
        p.write_bytes(b"partial")
    assert max(f for f, _ in _rows(run)) == 768
    capsys.readouterr()

    assert cli.main(["train", "--resume", str(run)]) == 0
    err = capsys.readouterr().err
    assert "ckpt_0000000768.pt" in err and "not a fireevac checkpoint" in err and "ckpt_0000000512.pt" in err
    assert not any(p.exists() for p in litter)
    assert not list(run.rglob("*.tmp"))
    assert (ckpts / "ckpt_0000000768.pt.corrupt").is_file()
    assert load_checkpoint(latest_checkpoint(run))["frames"] == 1024
    rows = _rows(run)
    assert len(rows) == len(set(rows)), [r for r in rows if rows.count(r) > 1][:5]
    assert [f for f, t in rows if t == "charts/SPS"] == [256, 512, 768, 1024]
    events = EventAccumulator(str(run))
    events.Reload()
    assert [e.step for e in events.Scalars("charts/SPS")] == [256, 512, 768, 1024]


def test_resume_without_an_intact_checkpoint_says_why(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "ckpt_0000000512.pt").write_bytes(SHIPPED.read_bytes()[:2000])
    (run / "checkpoints" / "ckpt_0000000256.pt").write_text("junk")
    rc = cli.main(["train", "--resume", str(run)])
    _user_error(rc, capsys.readouterr().err, "no intact checkpoint", "ckpt_0000000512.pt", "ckpt_0000000256.pt")


# ----------------------------------------------------------------------------
# point 4: every number of every configuration dataclass has a range, and it is enforced
# ----------------------------------------------------------------------------
def _configs() -> list[tuple[str, object, str]]:
    """(name, default instance, key separator) of every configuration dataclass."""
    from fireevac.eval.plots import PlotConfig
    from fireevac.eval.runner import EvalConfig
    from fireevac.policies.scripted import ScriptedConfig
    from fireevac.render import RenderConfig
    from fireevac.render.replay import ReplayConfig
    from fireevac.render.viewer import ViewerConfig
    from fireevac.train.config import ImitationConfig, TrainConfig
    from fireevac.world.generate import CityGenConfig

    return [
        ("SimConfig", SimConfig(), "."),
        ("TrainConfig", TrainConfig(), "."),  # with its model and imitation sections
        ("ImitationConfig", ImitationConfig(), "."),
        ("ScriptedConfig", ScriptedConfig(), "."),
        ("EvalConfig", EvalConfig(), "."),
        ("CityGenConfig", CityGenConfig(), "."),
        ("RenderConfig", RenderConfig(), "."),
        ("PlotConfig", PlotConfig(), "."),
        ("ReplayConfig", ReplayConfig(), "."),
        ("ViewerConfig", ViewerConfig(), "."),
    ]


def _numeric_keys(obj, sep: str, prefix: str = "") -> list[tuple[str, tuple[str, ...], object]]:
    """(key as the user spells it, field path, value) of every number or optional number field."""
    import typing

    out = []
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = prefix + f.name
        if dataclasses.is_dataclass(value):
            out += [(k, (f.name, *p), v) for k, p, v in _numeric_keys(value, sep, key + sep)]
            continue
        hint = str(hints[f.name])
        items = value if isinstance(value, tuple) else (value,)
        numeric = any(isinstance(v, int | float) and not isinstance(v, bool) for v in items)
        if numeric or (value is None and ("float" in hint or "int" in hint)):
            out.append((key, (f.name,), value))
    return out


def _yaml(value) -> str:
    """``value`` as a ``--set`` writes it."""
    if isinstance(value, tuple):
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    if value is None:
        return "null"
    if isinstance(value, float) and not math.isfinite(value):
        return ".nan" if math.isnan(value) else (".inf" if value > 0 else "-.inf")
    return repr(value)


def _set(obj, key: str, path: tuple[str, ...], value):
    """``obj`` with the number at ``path`` (the first element of a tuple) replaced, the way a user
    sets it: keyword arguments for SimConfig, ``--set`` overrides for TrainConfig, the constructor
    for the others."""
    from fireevac.train.config import TrainConfig

    current = obj
    for part in path:
        current = getattr(current, part)
    if isinstance(current, tuple):
        value = (value, *current[1:])
    if isinstance(obj, SimConfig):
        return SimConfig.from_kwargs(**{key: value})
    if isinstance(obj, TrainConfig):
        return TrainConfig().with_overrides([f"{key}={_yaml(value)}"])
    assert len(path) == 1
    return dataclasses.replace(obj, **{path[0]: value})


def test_every_number_of_every_config_has_a_declared_range() -> None:
    from fireevac.config import allowed_range

    missing = []
    for name, obj, sep in _configs():
        for key, path, _ in _numeric_keys(obj, sep):
            if allowed_range(obj, path) is None:
                missing.append(f"{name}: {key}")
    assert not missing, f"numbers without a declared range: {missing}"


def test_every_number_refuses_nan_inf_and_out_of_range_values() -> None:
    """Each number of each configuration dataclass, set to NaN, +-inf, just past either end of its
    range, a huge integer and (for integers) a fraction, is refused with a message naming the key and
    the allowed range."""
    from fireevac.config import allowed_range

    tried = 0
    for name, obj, sep in _configs():
        for key, path, value in _numeric_keys(obj, sep):
            allowed = allowed_range(obj, path)
            shown = key + ("[0]" if isinstance(value, tuple) else "")
            bad = [math.nan, math.inf, -math.inf, 10**30, allowed.hi * 2 + 1, allowed.lo - 1]
            if allowed.integer:
                bad += [allowed.lo + 0.5]
            elif allowed.lo_open:
                bad += [allowed.lo]
            if name == "EvalConfig" and key in ("radius", "sweep_radii"):
                bad.remove(math.inf)  # r = all (spec section 6, v2)
            for v in bad:
                with pytest.raises(ValueError) as exc:
                    _set(obj, key, path, v)
                msg = str(exc.value)
                assert msg.startswith(f"{shown} must be {allowed.describe()}, got "), (name, key, v, msg)
                tried += 1
            if not allowed.optional and value is not None:
                with pytest.raises(ValueError, match=f"^{re.escape(shown)} must be"):
                    _set(obj, key, path, None)
    assert tried > 500


@pytest.mark.parametrize(
    "kwargs",
    [
        {"reward__alpha": math.nan},
        {"reward__c_capture": math.inf},
        {"reward__c3": math.nan},
        {"fire__hazard_radius": math.nan},
        {"fire__wind_direction": math.nan},
        {"fire__flammability": (1.0, math.nan, 1.0, 1.0, 1.0)},
        {"evacuee__herd_turn_std": math.nan},
        {"evacuee__d2_mean": math.nan},
        {"evacuee__max_turn": math.nan},
        {"evacuee__herd_radius": math.nan},
        {"evacuee__discomfort_threshold": math.nan},
        {"llr__fov_half_angle": math.nan},
        {"llr__action_radius": 1e300},
        {"max_steps": 2**63},
        {"hlr__speed": 10**20},
    ],
)
def test_the_probes_settings_are_refused_by_every_interface(kwargs) -> None:
    from fireevac.envs import JointEnv, VectorEnv, parallel_env

    key = next(iter(kwargs))
    for make in (lambda: SimConfig.from_kwargs(**kwargs), lambda: VectorEnv(8, **kwargs),
                 lambda: parallel_env(**kwargs), lambda: JointEnv(**kwargs)):  # fmt: skip
        with pytest.raises(ConfigError, match=f"^{key.replace('__', '.')}"):
            make()


def test_training_settings_from_the_probe_are_refused(tmp_path, capsys) -> None:
    from fireevac.train.config import TrainConfig

    with pytest.raises(ConfigError, match=r"^checkpoint_interval must be an integer >= 0"):
        TrainConfig().with_overrides(["checkpoint_interval=-1"])
    with pytest.raises(ConfigError, match=r"^lr must be a finite number in \(0, 1\], got nan"):
        TrainConfig().with_overrides(["lr=.nan"])
    with pytest.raises(ConfigError, match=r"^imitation\.lr must be a finite number"):
        TrainConfig().with_overrides(["imitation.lr=.inf"])
    with pytest.raises(ConfigError, match=r"^model\.lstm_hidden must be an integer"):
        TrainConfig().with_overrides(["model.lstm_hidden=1e30"])
    with pytest.raises(ConfigError, match=r"^sim\.llr\.fov_radius must be a finite number in \(0, 1024\]"):
        TrainConfig().with_overrides(["sim.llr.fov_radius=.inf"])
    with pytest.raises(ConfigError, match=r"^sim\.max_steps must be an integer"):
        TrainConfig(sim={"max_steps": 2**63})
    cfg = tmp_path / "c.yaml"
    cfg.write_text("total_frames: .nan\n")
    rc = cli.main(["train", "--config", str(cfg)])
    _user_error(rc, capsys.readouterr().err, "total_frames must be an integer")
    rc = cli.main(["train", "--set", "num_envs=abc"])
    _user_error(rc, capsys.readouterr().err, "num_envs")


# ----------------------------------------------------------------------------
# the probe's positive finding: kill -9 never leaves a torn file
# ----------------------------------------------------------------------------
def _complete(path: Path) -> None:
    """Raise unless ``path`` is a whole file of its kind."""
    data = path.read_bytes()
    if path.suffix == ".png":
        from PIL import Image

        with Image.open(path) as im:
            im.load()
        assert data.endswith(b"IEND\xaeB`\x82")
    elif path.suffix == ".json":
        json.loads(data)
    elif path.suffix == ".csv":
        rows = list(csv.reader(data.decode().splitlines()))
        assert rows and all(len(r) == len(rows[0]) for r in rows) and data.endswith(b"\n")
    else:
        assert data.endswith(b"\n") and data.strip()


@pytest.mark.slow  # four runs of reproduce: about 45 s on 2 cores
def test_kill_9_during_reproduce_never_leaves_a_torn_file(tmp_path) -> None:
    """Runs of ``fireevac reproduce`` into the folder of an earlier run, each killed with SIGKILL at
    a random point of its second half (where the files are written): every file that carries its
    final name is whole (temporary files of a killed write may remain, under their hidden names)."""
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "fireevac", "reproduce", "--policy", "scripted", "--episodes", "2",
            "--batch-size", "2", "--no-progress", "--out", str(out)]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    t0 = time.monotonic()
    subprocess.run(argv, env=env, check=True, capture_output=True, timeout=300)
    full = time.monotonic() - t0
    rng = np.random.default_rng(15)
    for _ in range(3):
        proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(float(rng.uniform(0.5, 1.0)) * full)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        files = [p for p in tmp_path.rglob("*") if p.is_file() and not p.name.endswith(".tmp")]
        assert files
        for p in files:
            try:
                _complete(p)
            except Exception as exc:  # noqa: BLE001 - any failure to read it whole
                pytest.fail(f"{p} is torn after kill -9: {exc!r}")
