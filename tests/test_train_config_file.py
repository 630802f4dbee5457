"""``fireevac train --config FILE`` reads the file through the guarded reader: bytes that are not
UTF-8, a folder, a missing file or YAML that is not a mapping are ``fireevac: error: ...`` naming
the file, exit 2, before anything is trained or written."""

from __future__ import annotations

import pytest
from user_error import assert_user_error

from fireevac import cli


@pytest.mark.parametrize(
    ("content", "needles"),
    [
        (b"lr: 0.001\n\xff\xfe\n", ["not a training config file", "not UTF-8 text"]),
        (b"- 1\n- 2\n", ["must hold a mapping of settings"]),
        (b"lr: [1\n", ["not valid YAML"]),
        (None, ["is a folder, not a training config file"]),
    ],
)
def test_an_unreadable_config_file_is_an_error_naming_it(tmp_path, capsys, monkeypatch, content, needles):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "my.yaml"
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    rc = cli.main(["train", "--config", str(path), "--print-config"])
    assert_user_error(rc, capsys.readouterr().err, "my.yaml", *needles)
    assert [p.name for p in tmp_path.iterdir()] == ["my.yaml"]
