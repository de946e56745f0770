"""The kill -9 acceptance tool, in small: one trial of each scenario."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))

import kill9  # noqa: E402


@pytest.mark.slow
def test_kill9_loses_no_acknowledged_value(capsys):
    assert kill9.main(["--trials", "3", "--seed", "1"]) == 0, capsys.readouterr().out
