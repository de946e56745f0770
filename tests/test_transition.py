"""The flight <-> rolling transition: its state machine alone, and in the vehicle's log."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from closed_loop import fly
from pymavlink import DFReader

from hytaq_fw.transition import ALLOWED_MOVES, Domain, HybridState, Transition

S = HybridState
ROOT = Path(__file__).resolve().parents[1]
ARM = "3.0,,,1000,2000,\n6.0,,,,1500,\n"


class Bench:
    """A transition alone, with a settable speed and pitch, recording every change."""

    def __init__(self) -> None:
        self.speed_mps = 0.0
        self.theta_rad = 0.0
        self.changes: list[tuple[HybridState, HybridState]] = []
        self.t = Transition(lambda: self.speed_mps, lambda: self.theta_rad, self._changed)

    def _changed(self, new: HybridState, prev: HybridState) -> None:
        assert new in ALLOWED_MOVES[prev]
        assert prev is not new
        self.changes.append((prev, new))

    def states(self) -> list[HybridState]:
        return [S.ON_GROUND] + [new for _, new in self.changes]


def test_air_to_ground_to_air_through_every_state():
    b = Bench()
    t = b.t
    t.armed()
    assert t.on_ground and not t.rolling and t.ready_for(Domain.FLIGHT)
    t.pushing()
    t.lifted_off()
    assert not t.on_ground and t.state is S.FLYING
    t.request(Domain.GROUND)
    assert t.state is S.TOUCHDOWN and not t.complete() and not t.ready_for(Domain.GROUND)
    t.landed()
    assert t.state is S.ROLLING and t.rolling and t.on_ground and t.complete()
    assert t.rolling_started
    b.speed_mps = 3.0
    t.request(Domain.FLIGHT)
    assert t.state is S.LEVELLING and not t.ready_for(Domain.FLIGHT)
    for _ in range(100):
        t.update(0.01)
    assert t.state is S.LEVELLING, "levelled while still rolling at 3 m/s"
    b.speed_mps = 0.1
    for _ in range(49):
        t.update(0.01)
    assert t.state is S.LEVELLING
    t.update(0.01)
    assert t.state is S.ON_GROUND and t.complete()
    t.pushing()
    t.lifted_off()
    assert b.states() == [S.ON_GROUND, S.TAKEOFF, S.FLYING, S.TOUCHDOWN, S.ROLLING, S.LEVELLING,
                          S.ON_GROUND, S.TAKEOFF, S.FLYING]


def test_one_change_per_event_and_none_for_repeated_requests():
    b = Bench()
    t = b.t
    t.armed()
    for _ in range(3):
        t.request(Domain.GROUND)
    assert b.changes == [(S.ON_GROUND, S.ROLLING)]
    for _ in range(3):
        t.request(Domain.FLIGHT)
        t.update(0.01)
    assert b.changes[1:] == [(S.ROLLING, S.LEVELLING)]
    t.request(Domain.BOTH)  # a "both" mode calls the levelling off: rolling on
    assert b.changes[2:] == [(S.LEVELLING, S.ROLLING)]
    assert t.requested is Domain.GROUND


def test_refusals_disarmed_and_in_flight():
    b = Bench()
    t = b.t
    t.request(Domain.GROUND)  # disarmed: no rolling
    assert t.state is S.ON_GROUND and not t.complete() and b.changes == []
    t.lifted_off()  # the land detector never says so disarmed, but ON_GROUND cannot skip TAKEOFF
    assert b.changes == [(S.ON_GROUND, S.TAKEOFF), (S.TAKEOFF, S.FLYING)]
    t.request(Domain.FLIGHT)
    t.update(1.0)
    assert t.state is S.FLYING  # nothing to do


def test_disarm_ends_rolling_at_once_and_flight_when_the_detector_says_so():
    b = Bench()
    t = b.t
    t.armed()
    t.request(Domain.GROUND)
    t.disarmed()
    assert t.state is S.ON_GROUND
    t.armed()
    t.pushing()
    t.lifted_off()
    t.disarmed()
    assert t.state is S.FLYING  # falling: still in the air until the detector decides
    t.landed()
    assert t.state is S.ON_GROUND


def test_touchdown_called_off_by_a_flight_mode_and_by_brake():
    b = Bench()
    t = b.t
    t.armed()
    t.pushing()
    t.lifted_off()
    t.request(Domain.GROUND)
    t.request(Domain.FLIGHT)
    assert t.state is S.FLYING
    t.request(Domain.GROUND)
    t.request(Domain.BOTH)
    assert t.state is S.FLYING and t.requested is Domain.FLIGHT


def test_no_move_outside_the_table():
    b = Bench()
    with pytest.raises(RuntimeError, match="ON_GROUND -> LEVELLING"):
        b.t._move(S.LEVELLING)
    every = {(prev, new) for prev, news in ALLOWED_MOVES.items() for new in news}
    assert (S.ON_GROUND, S.FLYING) not in every and (S.ROLLING, S.FLYING) not in every
    assert all(prev is not new for prev, new in every)


def hyb_states(log_path: Path) -> list[tuple[int, int]]:
    log = DFReader.DFReader_binary(str(log_path))
    out = []
    while (m := log.recv_match(type="HYB")) is not None:
        out.append((m.Prev, m.State))
    return out


def test_demo_mission_logs_the_states_in_order(tmp_path):
    """examples/demo_mission.csv: take off, fly, roll from the air, brake, disarm on the ground."""
    cmd = [sys.executable, "-m", "sitl", "--rc-file", str(ROOT / "examples" / "demo_mission.csv"),
           "--speedup", "0", "--duration", "65", "--no-out", "--xbee", "none", "--tcp", "127.0.0.1:0",
           "--state-dir", str(tmp_path)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    moves = hyb_states(tmp_path / "logs" / "00000001.BIN")
    assert moves == [(S.ON_GROUND, S.TAKEOFF), (S.TAKEOFF, S.FLYING), (S.FLYING, S.TOUCHDOWN),
                     (S.TOUCHDOWN, S.ROLLING), (S.ROLLING, S.ON_GROUND)]


def test_air_ground_air_in_the_log_and_one_text_per_change(tmp_path):
    """Fly, roll from the air, fly again (ALT_HOLD takes off after stopping), land."""
    rows = ("0,1500,1500,1000,1500,1300\n" + ARM + "7.0,,,1750,1500,\n10.0,,,1500,1500,\n"
            "15.0,,,,,1550\n30.0,,,1000,,\n40.0,,,1500,,1300\n45.0,,,1750,,\n50.0,,,1500,,1400\n")
    run = fly(tmp_path, rows)
    run.advance(75.0)
    run.sim.close()
    moves = hyb_states(tmp_path / "logs" / "00000001.BIN")
    assert moves == [(S.ON_GROUND, S.TAKEOFF), (S.TAKEOFF, S.FLYING), (S.FLYING, S.TOUCHDOWN),
                     (S.TOUCHDOWN, S.ROLLING), (S.ROLLING, S.LEVELLING), (S.LEVELLING, S.ON_GROUND),
                     (S.ON_GROUND, S.TAKEOFF), (S.TAKEOFF, S.FLYING), (S.FLYING, S.ON_GROUND)]
    texts = run.texts()
    for expected in ("ALT_HOLD: taking off", "ALT_HOLD: airborne", "ROLLING: airborne, landing first",
                     "ROLLING: on the ground, rolling", "Mode ALT_HOLD: stopping and levelling first",
                     "ALT_HOLD: stopped and level, flight control active", "LAND: landed"):
        assert texts.count(expected) == (2 if expected.endswith(("taking off", "airborne")) else 1), expected
    assert not any(t.endswith(": stopping and levelling") for t in texts)  # said once, by the mode change
    assert run.fw.transition.state is S.ON_GROUND and not run.fw.armed


def test_readme_lists_the_states_as_the_hyb_log_numbers_them():
    readme = (ROOT / "README.md").read_text()
    rows = re.findall(r"^\| (\d) \| ([A-Z_]+) \|", readme[readme.index("| HYB state |"):], re.M)
    assert [(int(n), name) for n, name in rows] == [(int(s), s.name) for s in HybridState]
