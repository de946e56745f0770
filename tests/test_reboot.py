"""A reboot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) builds everything a boot builds, from the store."""

from __future__ import annotations

import pytest
from closed_loop import fly, mean
from pymavlink.DFReader import DFReader_binary

# Rudder arming at 6 s (5 s after the reboot, prearm checks done), mid throttle, switch on ROLLING.
ROLL_AFTER_REBOOT = "0,1500,1500,1000,1500,1550\n6.0,,,1000,2000,\n9.0,,,1500,1500,\n"


def pm_messages(path) -> list:
    log = DFReader_binary(str(path))
    found = []
    while (m := log.recv_match(type="PM")) is not None:
        found.append(m)
    return found


def test_a_new_loop_rate_takes_effect_at_the_reboot(tmp_path):
    run = fly(tmp_path, ROLL_AFTER_REBOOT)
    run.advance(0.5)
    first = run.fw
    first.params.set("SCHED_LOOP_RATE", 400, source="GCS")
    run.advance(1.0)  # the store has it
    assert "SCHED_LOOP_RATE takes effect after a reboot" in run.texts()
    assert run.sim.loop_rate_hz == 100
    first.request_reboot()
    run.advance(1.01)  # the loop that sees the request ends in the reboot
    fw = run.fw
    assert fw is not first and fw.loop_rate_hz == run.sim.loop_rate_hz == 400
    assert run.sim.loop_us == 2500 and run.sim.substeps == 1  # SIM_RATE_HZ 400: one physics step a loop
    assert fw.time_us() == 0
    run.advance(31.0)
    assert fw.time_us() == 29_990_000
    rolling = run.between(10.0, 31.0)
    assert all(s.mode == "ROLLING" and s.armed and s.on_ground for s in rolling)
    assert mean(s.speed_mps for s in run.between(26.0, 31.0)) == pytest.approx(3.0, abs=0.15)
    run.sim.close()
    # The second boot's log: 400 loops in every second, none slipped.
    pms = pm_messages(tmp_path / "logs" / "00000002.BIN")
    assert len(pms) >= 29
    assert all(m.LR == 400 for m in pms) and all(m.NL == 400 for m in pms[1:]), [(m.LR, m.NL) for m in pms]
    assert sum(m.Slip for m in pms) == 0


def test_sensors_restart_with_the_firmware_clock(tmp_path):
    # Samples are stamped in the firmware's time since boot: after a reboot at 20 s the compass
    # and the GPS must go on at their rates, not wait until the new clock reaches 20 s.
    run = fly(tmp_path, "0,1500,1500,1000,1500,1000\n")
    run.advance(20.0)
    run.fw.request_reboot()
    run.advance(20.02)
    hal = run.sim.hal
    run.advance(22.0)
    now_us = run.fw.time_us()
    assert 0 <= now_us - hal.compass.time_us <= 100_000
    assert 0 <= now_us - hal.gps.fix_time_us <= 200_000
