"""Loading checkpoints and trained policies: malformed entries, non-finite weights and invalid actions
are refused naming the file; a pickle that would run code is never executed, and the refusal says
plainly what the file is not."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from user_error import assert_user_error

from fireevac import cli

ROOT = Path(__file__).resolve().parents[1]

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
    assert_user_error(rc, capsys.readouterr().err, "odd.pt", words)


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
    assert_user_error(rc, capsys.readouterr().err, "diverged.pt", "NaN or infinite weights")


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
    from fireevac.train.policy import load_policy

    path = _nan_policy(tmp_path / "overflow.pt")
    sim = Sim(2)
    sim.reset(0)
    obs, first = {"vector": sim.obs_vector, "grid": sim.obs_grid}, np.ones(2, bool)
    assert np.isnan(load_policy(path, sim).act(obs, first)).any()  # the premise
    team = make_policy(str(path), sim)
    with pytest.raises(PolicyError, match=r"overflow\.pt produced invalid actions \(NaN"):
        team.act(obs, first)
    rc = cli.main(_evaluate(path, tmp_path))
    assert_user_error(rc, capsys.readouterr().err, "overflow.pt", "produced invalid actions")
    rc = cli.main(["simulate", "--policy", str(path), "--out", str(tmp_path / "x.gif")])
    assert_user_error(rc, capsys.readouterr().err, "overflow.pt", "produced invalid actions")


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
    """The refusal is one whole line that says plainly what the file is not; it is not cut short
    and does not repeat torch's advice to set weights_only=False."""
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
    """A pickle whose loading would create a file, given to evaluate --policy, train --init and
    train --resume, is refused and never runs."""
    marker, files = _malicious_files(tmp_path)
    for path in files:
        rc = cli.main(_evaluate(path, tmp_path))
        assert_user_error(rc, capsys.readouterr().err, path.name, "not a fireevac checkpoint")
        rc = cli.main(["train", "--init", str(path), "--set", "progress=false", "--run-dir", str(tmp_path / "r")])
        assert_user_error(rc, capsys.readouterr().err, path.name, "not a fireevac checkpoint")
        run = tmp_path / f"run_{path.stem}"
        (run / "checkpoints").mkdir(parents=True)
        (run / "checkpoints" / "ckpt_0000001024.pt").write_bytes(path.read_bytes())
        rc = cli.main(["train", "--resume", str(run)])
        assert_user_error(rc, capsys.readouterr().err, "ckpt_0000001024.pt", "not a fireevac checkpoint")
    assert not marker.exists()
    assert not (tmp_path / "r").exists()
