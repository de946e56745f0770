"""Wall-clock pacing (SIM_SPEEDUP): the accepted range is what works, and no wait is long."""

from __future__ import annotations

import pytest

from hytaq_fw.params import ParamError, ParamTable
from hytaq_fw.vehicle import all_param_defs
from sitl import simulation
from sitl.sim_params import SIM_PARAMS, SPEEDUP_MIN
from sitl.simulation import PACING_SLICE_S, SimOptions, Simulation
from sitl.vehicle_handle import ParameterError, SitlProcess, Vehicle


@pytest.mark.parametrize("value", [1e-30, 1e-4, SPEEDUP_MIN / 2])
def test_speedup_between_0_and_the_minimum_is_refused(value):
    table = ParamTable(all_param_defs(SIM_PARAMS))
    table.set("SIM_SPEEDUP", 2.0)
    with pytest.raises(ParamError, match=r"SIM_SPEEDUP: .* out of range \(0 or 0\.01 \.\. 1000\)"):
        table.set("SIM_SPEEDUP", value, source="GCS")
    assert table.get("SIM_SPEEDUP") == 2.0


@pytest.mark.parametrize("value", [0.0, SPEEDUP_MIN, 1.0, 1000.0])
def test_speedup_range_ends_are_accepted(value):
    table = ParamTable(all_param_defs(SIM_PARAMS))
    table.set("SIM_SPEEDUP", value)
    assert table.get("SIM_SPEEDUP") == pytest.approx(value)


class FakeWallClock:
    """time.monotonic and time.sleep on a clock that only sleeping advances."""

    def __init__(self) -> None:
        self.now_s = 0.0
        self.sleeps: list[float] = []

    def monotonic(self) -> float:
        return self.now_s

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now_s += seconds


def test_slowest_pacing_sleeps_in_slices_and_stops_within_one(tmp_path, monkeypatch):
    clock = FakeWallClock()
    monkeypatch.setattr(simulation, "time", clock)
    sim = Simulation(SimOptions(state_dir=tmp_path, log=False, speedup=SPEEDUP_MIN))
    try:
        start_us = sim.hal.clock.sim_us
        sim.run(duration_s=1.0, should_stop=lambda: clock.now_s >= 0.3)
        # One 10 ms loop is 1 s of wall time at 0.01: the stop request is
        # seen during the first loop's wait, one slice after it was made.
        assert sim.hal.clock.sim_us - start_us == sim.loop_us
        assert clock.sleeps and max(clock.sleeps) <= PACING_SLICE_S
        assert 0.3 <= clock.now_s <= 0.3 + PACING_SLICE_S
    finally:
        sim.close()


def test_pacing_keeps_the_speedup_in_slices(tmp_path, monkeypatch):
    clock = FakeWallClock()
    monkeypatch.setattr(simulation, "time", clock)
    sim = Simulation(SimOptions(state_dir=tmp_path, log=False, speedup=0.1))
    try:
        sim.run(duration_s=0.5)
        assert clock.now_s == pytest.approx(5.0, abs=1e-6)   # 0.5 simulated s at 0.1
        assert max(clock.sleeps) <= PACING_SLICE_S
    finally:
        sim.close()


def test_a_tiny_speedup_over_mavlink_is_refused_and_the_vehicle_goes_on(tmp_path):
    proc = SitlProcess(["--speedup", "5", "--no-out", "--xbee", "none", "--tcp", "127.0.0.1:0"], tmp_path)
    v = Vehicle(proc.tcp_url, process=proc, speedup=5)
    try:
        for value in (1e-30, 1e-4):
            with pytest.raises(ParameterError, match="refused; vehicle keeps 5"):
                v.set_parameter("SIM_SPEEDUP", value)
        before_s = v.sim_time_s()
        v.delay_sim_time(1.0)
        assert v.sim_time_s() >= before_s + 1.0
        v.set_parameter("SIM_SPEEDUP", SPEEDUP_MIN)   # the slowest pacing still stops at once
    finally:
        v.close()
    assert proc.stop(timeout_s=20.0) == 0, proc.stderr_tail()
    assert "SIM_SPEEDUP 1e-30" not in (tmp_path / "eeprom.parm").read_text()
