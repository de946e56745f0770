"""The soak tool, short: 120 simulated seconds of the real emulator with clients attached."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))

import soak  # noqa: E402


@pytest.mark.slow
@pytest.mark.e2e
def test_short_soak_passes_every_check(tmp_path):
    summary = soak.soak(120.0, 0.0, soak.data_path(soak.EXAMPLES, "demo_mission.csv"), tmp_path, 0.05)
    assert summary["ok"], summary
    log = summary["log"]
    assert log["pm_count"] == 120 and log["sim_count"] >= 2999
    assert log["loops_logged"] == 120 * summary["loop_rate_hz"] - 1
    assert summary["clients"]["param_replies"] >= 50


def test_looped_rc_file_repeats_the_mission_with_offsets(tmp_path):
    source = tmp_path / "m.csv"
    source.write_text("# c\ntime_s,ch3,ch5\n0,1000,1000\n# x\n10.5,1500,\n")
    text = soak.looped_rc(source, 30.0)
    period = 10.5 + soak.LOOP_PAUSE_S
    assert text.splitlines() == ["time_s,ch3,ch5", "0.000,1000,1000", "10.500,1500,",
                                 f"{period:.3f},1000,1000", f"{period + 10.5:.3f},1500,",
                                 f"{2 * period:.3f},1000,1000", f"{2 * period + 10.5:.3f},1500,"]


def test_rss_quarters_and_their_means():
    samples = [(t, 100 + (10 if t >= 75 else 0)) for t in range(100)]
    assert soak.quarter_means(samples, 100.0) == [100.0, 100.0, 100.0, 110.0]
    assert soak.quarter_means([], 100.0) == [None, None, None, None]
