"""The example RC command files do what they say: offline replay, checked in the log."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import DFReader

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def replay(tmp_path: Path, name: str, duration_s: float, *extra: str) -> DFReader.DFReader_binary:
    """Run an example offline at --speedup 0; the run's DataFlash log."""
    state = tmp_path / name
    cmd = [sys.executable, "-m", "sitl", "--rc-file", str(EXAMPLES / name), "--speedup", "0",
           "--duration", str(duration_s), "--no-out", "--xbee", "none", "--tcp", "127.0.0.1:0",
           "--state-dir", str(state), *extra]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return DFReader.DFReader_binary(str(state / "logs" / "00000001.BIN"))


def history(log: DFReader.DFReader_binary) -> dict[str, list]:
    """Mode changes, texts and samples of the plant and the rolling controller."""
    out: dict[str, list] = {"MODE": [], "MSG": [], "SIM": [], "GRND": []}
    while (m := log.recv_match(type=list(out))) is not None:
        t = m.TimeUS * 1e-6
        kind = m.get_type()
        if kind == "MODE":
            out[kind].append((t, m.ModeNum, m.Rsn))
        elif kind == "MSG":
            out[kind].append((t, m.Message))
        elif kind == "SIM":
            out[kind].append((t, -m.PD, m.Yaw, m.Gnd, m.Pitch))
        else:
            out[kind].append((t, m.Spd, m.Pit))
    return out


def first_text(h: dict, text: str) -> float:
    return next(t for t, msg in h["MSG"] if text in msg)


def test_demo_mission(tmp_path):
    h = history(replay(tmp_path, "demo_mission.csv", 65))
    assert [(n, r) for _, n, r in h["MODE"]] == [(0, 26), (2, 1), (40, 1), (17, 1)]  # all by RC
    armed, disarmed = first_text(h, "Arming motors"), first_text(h, "Disarming motors")
    assert 4.5 < armed < 5.5  # yaw right from 3 s, held 2 s
    assert 58 < disarmed < 61  # yaw left from 58 s
    climb = [alt for t, alt, *_ in h["SIM"] if 11 <= t <= 18]
    assert min(climb) > 2.0 and max(climb) < 10.0  # climbed, then held
    touchdown = first_text(h, "on the ground, rolling")
    assert 18 < touchdown < 40
    cruise = [spd for t, spd, _ in h["GRND"] if 44 <= t <= 50]
    assert all(2.6 < s < 3.4 for s in cruise)  # ch3 1500: 3 m/s
    assert all(85 < pit < 95 for t, _, pit in h["GRND"] if 44 <= t <= 50)  # GRND_PITCH 90
    yaw = {round(t): y for t, _, y, _, _ in h["SIM"]}
    assert 70 < (yaw[46] - yaw[37]) % 360 < 120  # a quarter turn right
    stopped = [(alt, gnd) for t, alt, _, gnd, _ in h["SIM"] if t > 60]
    assert all(gnd == 1 for _, gnd in stopped)


def test_failsafe_drill(tmp_path):
    h = history(replay(tmp_path, "failsafe_drill.csv", 40))
    assert [(n, r) for _, n, r in h["MODE"]] == [(0, 26), (2, 1), (9, 3)]  # LAND for the radio failsafe
    failsafe = first_text(h, "Radio failsafe")
    assert failsafe == pytest.approx(15.0, abs=0.2)
    assert max(alt for t, alt, *_ in h["SIM"] if t < failsafe) > 2.0
    disarmed = first_text(h, "Disarming motors")
    assert failsafe < disarmed < 35
    assert first_text(h, "Radio failsafe cleared") == pytest.approx(35.0, abs=0.2)
    assert all(gnd == 1 for t, _, _, gnd, _ in h["SIM"] if t > disarmed)


def test_every_example_loads_and_rolling_endurance_starts_rolling(tmp_path):
    from sitl.rcfile import load_rc_file

    for path in sorted(EXAMPLES.glob("*.csv")):
        assert len(load_rc_file(path)) > 0, path
    # The first 20 s of the endurance run (the whole run is ~50 simulated minutes).
    h = history(replay(tmp_path, "rolling_endurance.csv", 20, "--surface", "linoleum"))
    assert [(n, r) for _, n, r in h["MODE"]] == [(0, 26), (40, 1)]
    assert all(2.6 < s < 3.4 for t, s, _ in h["GRND"] if t > 15)
