"""The pytest plugin and its vehicle handle, against a real emulator process."""

from __future__ import annotations

import re

import pytest
from pymavlink import DFReader

from sitl.vehicle_handle import CommandFailed, ParameterError, SitlError, WaitTimeout

pytestmark = pytest.mark.e2e

pytest_plugins = ["pytester"]


def test_fixture_starts_on_free_ports_and_counts_simulated_time(hytaq_vehicle, pytestconfig):
    v = hytaq_vehicle
    host, _, port = v.ready["tcp"][0].rpartition(":")
    assert host == "127.0.0.1" and int(port) > 0
    assert v.ready["xbee"] == ["none"] and "out" not in v.ready
    speedup = pytestconfig.getoption("--hytaq-speedup") or 10  # the default speedup
    assert v.process.args[v.process.args.index("--speedup") + 1] == f"{speedup:g}"
    t0 = v.elapsed_s()
    v.delay_sim_time(4.0)
    sim_s = v.elapsed_s() - t0
    assert 4.0 <= sim_s < 4.6
    assert v.sim_time_s() >= 4.0  # the vehicle's own clock, since boot


def test_parameters_set_get_refuse_and_unknown(hytaq_sitl):
    v = hytaq_sitl(params={"GRND_SPD_MAX": 5.5})
    assert v.get_parameter("GRND_SPD_MAX") == 5.5  # a test default is in force from boot
    v.set_parameter("GRND_SPD_MAX", 4.25)
    assert v.get_parameter("GRND_SPD_MAX") == 4.25
    v.set_parameter("FLTMODE2", 17)
    assert v.get_parameter("FLTMODE2") == 17.0
    with pytest.raises(ParameterError) as refused:
        v.set_parameter("GRND_SPD_MAX", 1e9)
    # the vehicle's STATUSTEXT, longer than one 50-byte chunk, comes whole
    assert re.fullmatch(r"GRND_SPD_MAX=1000000000\.0 refused; vehicle keeps 4\.25 "
                        r"\(GRND_SPD_MAX: 1000000000 is out of range .*\(from GCS\)\)", str(refused.value))
    with pytest.raises(ParameterError, match="NO_SUCH_PARAM"):
        v.get_parameter("NO_SUCH_PARAM", timeout_s=1.0)


def test_rc_override_is_refreshed_by_simulated_time(hytaq_vehicle):
    v = hytaq_vehicle
    assert v.get_parameter("RC_OVERRIDE_TIME") == 3.0
    v.set_rc(5, 1300)  # mode switch position 2: ALT_HOLD
    v.wait_mode("ALT_HOLD", timeout_s=2)
    v.delay_sim_time(8.0)  # well past RC_OVERRIDE_TIME: it must not have expired
    assert v.mode == 2
    rc = v.wait_message("RC_CHANNELS", timeout_s=2)
    assert rc.chan5_raw == 1300 and rc.chan3_raw == 1000  # unset channels stay with the receiver
    v.release_rc()
    v.wait_mode("STABILIZE", timeout_s=2)  # the receiver's switch is low


def test_heartbeats_by_simulated_time_keep_the_gcs_failsafe_away(hytaq_sitl):
    # The handle sends a heartbeat every simulated second when it reads the
    # vehicle's clock: a busy host delays it by its reaction time times the
    # speedup, so the failsafe's 4 simulated s leave it 2 wall s here.
    v = hytaq_sitl(speedup=2, params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 4})
    v.delay_sim_time(10.0)
    status = v.wait_message("HEARTBEAT", timeout_s=2)
    assert status.system_status != 5  # MAV_STATE_CRITICAL
    assert not any("GCS failsafe" in text for _, _, text in v.statustexts)


def test_modes_arming_and_refusals(hytaq_vehicle):
    v = hytaq_vehicle
    with pytest.raises(CommandFailed, match="DO_SET_MODE: MAV_RESULT_FAILED"):
        v.change_mode("AUTO")
    assert v.mode == 0
    v.change_mode("LAND")
    with pytest.raises(CommandFailed, match="PreArm: Mode LAND not armable"):
        v.arm()
    v.change_mode(40)  # ROLLING by number
    v.wait_ready_to_arm(timeout_s=10)
    v.arm()
    assert v.armed
    assert v.wait_statustext("Arming motors", check_history=True) == "Arming motors"
    v.disarm()
    assert not v.armed


def test_flight_waits_and_timeouts_name_what_and_last_value(hytaq_vehicle):
    v = hytaq_vehicle
    t0 = v.elapsed_s()
    with pytest.raises(WaitTimeout) as info:
        v.wait_altitude(50, 60, timeout_s=1.5)
    assert isinstance(info.value, TimeoutError)
    assert re.search(r"altitude in 50\.\.60 m: not reached within 1\.5 simulated s; last seen: -?\d+\.\d+ m",
                     str(info.value))
    assert 1.5 <= v.elapsed_s() - t0 < 2.0
    v.wait_ready_to_arm()
    v.change_mode("ALT_HOLD")
    v.arm()
    v.set_rc(3, 1800)  # above mid-stick plus the deadzone: climb
    v.wait_altitude(2.0, 20.0, timeout_s=15)
    v.set_rc(3, 1500)
    alt = v.wait_altitude(1.5, 20.0, timeout_s=5, hold_s=2.0)
    assert 1.5 <= alt <= 20.0
    assert -10.0 < v.wait_pitch(-10, 10, timeout_s=2) < 10.0
    with pytest.raises(WaitTimeout, match=r"groundspeed in 5\.\.6 m/s: .*last seen: \d+\.\d+ m/s"):
        v.wait_groundspeed(5, 6, timeout_s=1)


def test_log_path_after_stop(hytaq_sitl):
    v = hytaq_sitl(speedup=0)
    v.delay_sim_time(2.0)
    assert v.stop() == 0
    log = DFReader.DFReader_binary(str(v.log_path))
    assert log.recv_match(type="MODE") is not None


def test_tlog_recording_uses_simulated_time(hytaq_sitl):
    from pymavlink import mavutil

    v = hytaq_sitl(tlog=True)
    v.delay_sim_time(3.0)
    v.close()
    log = mavutil.mavlogfile(str(v.state_dir / "session.tlog"))
    stamps = []
    while (m := log.recv_match(type="ATTITUDE")) is not None:
        stamps.append((m._timestamp, m.time_boot_ms))
    assert len(stamps) >= 25  # 10 Hz for 3 s
    (t0, b0), (t1, b1) = stamps[0], stamps[-1]
    assert t1 - t0 == pytest.approx((b1 - b0) / 1000, abs=1e-6)


def _inner_args(pytestconfig) -> list[str]:
    """Load the plugin in the inner session unless the entry point already does."""
    return [] if pytestconfig.pluginmanager.has_plugin("hytaq_sitl") else ["-p", "sitl.pytest_plugin"]


def test_failure_report_shows_stderr_and_bad_exit_fails_teardown(pytester, pytestconfig):
    pytester.makepyfile("""
        import signal

        def test_fails(hytaq_vehicle):
            hytaq_vehicle.delay_sim_time(0.5)
            assert hytaq_vehicle.mode == 9, "expected LAND"

        def test_killed(hytaq_vehicle):
            hytaq_vehicle.process.proc.send_signal(signal.SIGKILL)
            hytaq_vehicle.process.proc.wait()
    """)
    result = pytester.runpytest(*_inner_args(pytestconfig), "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=1, errors=1)
    out = result.stdout.str()
    assert "hytaq-sitl 1 stderr" in out and "hytaq-sitl: SYSID 1" in out
    assert "hytaq-sitl exited with code -9" in out


def test_emulator_death_ends_a_wait_at_once(hytaq_vehicle):
    v = hytaq_vehicle
    v.process.proc.terminate()
    # Not the wait's own end: 1000 simulated s, or its wall-clock guard (WaitTimeout).
    with pytest.raises(SitlError, match="hytaq-sitl"):
        v.wait_altitude(100, 200, timeout_s=1000)
    assert v.sim_time_s() < 100
    assert v.process.proc.wait() == 0  # SIGTERM is a clean stop
