"""The docs say what the code does: the settings table of docs/model.md is the one the
configuration's docstrings and defaults make (docs/gen_config_table.py writes it)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_settings_table_in_the_model_docs_is_current():
    run = subprocess.run([sys.executable, str(ROOT / "docs" / "gen_config_table.py"), "--check"],
                         capture_output=True, text=True)  # fmt: skip
    assert run.returncode == 0, run.stderr
