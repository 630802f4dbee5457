"""The shape of a user mistake on the command line, shared by the tests of every command."""

from __future__ import annotations


def assert_user_error(rc: int, err: str, *needles: str) -> None:
    """Exit code 2, one ``fireevac: error: ...`` message containing every needle, no traceback."""
    assert rc == 2, err
    assert err.startswith("fireevac: error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, (n, err)
