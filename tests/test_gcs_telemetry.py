"""GCS telemetry over a real TCP/UDP loopback, read by pymavlink clients."""

from __future__ import annotations

import math
from collections import Counter

import pytest
from gcs_harness import Bench, drain
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink

EXPECTED_RATES_HZ = {
    "HEARTBEAT": 1,
    "RAW_IMU": 4, "SCALED_PRESSURE": 4,
    "SYS_STATUS": 4, "GPS_RAW_INT": 4, "EXTENDED_SYS_STATE": 4,
    "RC_CHANNELS": 4, "SERVO_OUTPUT_RAW": 4,
    "GLOBAL_POSITION_INT": 4, "LOCAL_POSITION_NED": 4,
    "ATTITUDE": 10, "PID_TUNING": 20,  # two axes per EXTRA1 tick
    "VFR_HUD": 4,
    "SYSTEM_TIME": 2, "BATTERY_STATUS": 2, "WHEEL_DISTANCE": 2,
}


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


def rates(bench: Bench, conn, seconds: float = 10.0) -> Counter:
    """Messages per type per simulated second over a window after start-up."""
    bench.collect(conn, 1.0)
    counts = Counter(m.get_type() for m in bench.collect(conn, seconds))
    return Counter({k: v / seconds for k, v in counts.items()})


def test_every_stream_group_at_its_default_rate(bench):
    conn = bench.tcp_client()
    got = rates(bench, conn)
    for name, hz in EXPECTED_RATES_HZ.items():
        assert got[name] == pytest.approx(hz, abs=0.15), name


def test_heartbeat_contents_and_identity(bench):
    conn = bench.tcp_client()
    v = bench.vehicle
    hb = bench.wait(conn, "HEARTBEAT")
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == 0 and hb.system_status == M.MAV_STATE_STANDBY
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.get_header().mlen > 0 and conn.mavlink20()
    v.armed, v.mode_number, v.system_status = True, 40, M.MAV_STATE_CRITICAL
    hb = bench.wait(conn, "HEARTBEAT")
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert (hb.custom_mode, hb.system_status) == (40, M.MAV_STATE_CRITICAL)
    # pymavlink names the mode from the number (ArduCopter map for MAV_TYPE 2).
    assert mavutil.mode_string_v10(bench.wait(conn, "HEARTBEAT", lambda m: m.custom_mode == 40)
                                   ) in ("ROLLING", "Mode(40)")
    v.params.set("SYSID_THISMAV", 7)
    assert bench.wait(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == 7) is not None


def test_each_message_carries_the_telemetry(bench):
    conn = bench.tcp_client()
    t = bench.vehicle.telemetry
    msgs = {m.get_type(): m for m in bench.collect(conn, 1.0)}
    att = msgs["ATTITUDE"]
    assert att.pitch == pytest.approx(-math.pi / 2) and att.yaw == pytest.approx(0.5)
    gpi = msgs["GLOBAL_POSITION_INT"]
    assert (gpi.lat, gpi.lon) == (418349000, -876270000)
    assert (gpi.alt, gpi.relative_alt, gpi.vx, gpi.vy, gpi.vz, gpi.hdg) == (
        181500, 1500, 50, -25, 10, 2860)
    lpn = msgs["LOCAL_POSITION_NED"]
    assert (lpn.x, lpn.y, lpn.z) == pytest.approx((1.0, 2.0, -1.5))
    hud = msgs["VFR_HUD"]
    assert hud.groundspeed == pytest.approx(2.5) and hud.heading == 29 and hud.throttle == 42
    imu = msgs["RAW_IMU"]
    assert (imu.xacc, imu.zacc, imu.zgyro, imu.xmag) == (10, -1000, 30, 200)
    sp = msgs["SCALED_PRESSURE"]
    assert sp.press_abs == pytest.approx(991.5) and sp.temperature == 2450
    ss = msgs["SYS_STATUS"]
    assert (ss.onboard_control_sensors_present, ss.onboard_control_sensors_health) == (0x2F, 0x2D)
    assert (ss.voltage_battery, ss.current_battery, ss.battery_remaining, ss.load) == (
        12340, 550, 88, 123)
    gps = msgs["GPS_RAW_INT"]
    assert (gps.fix_type, gps.satellites_visible, gps.vel, gps.cog, gps.alt) == (
        3, 10, 250, 35025, 181600)
    bat = msgs["BATTERY_STATUS"]
    assert bat.voltages[0] == 12340 and bat.voltages[1] == 65535
    assert (bat.current_consumed, bat.energy_consumed, bat.battery_remaining) == (123, 54, 88)
    wd = msgs["WHEEL_DISTANCE"]
    assert wd.count == 1 and wd.distance[0] == pytest.approx(12.75)
    rc = msgs["RC_CHANNELS"]
    assert (rc.chancount, rc.chan3_raw, rc.rssi) == (8, 1100, 200)
    srv = msgs["SERVO_OUTPUT_RAW"]
    assert (srv.servo1_raw, srv.servo4_raw) == (1100, 1400)
    pids = {m.axis: m for m in bench.collect(conn, 0.2) if m.get_type() == "PID_TUNING"}
    assert pids[M.PID_TUNING_ACCZ].desired == pytest.approx(2.0)
    assert pids[M.PID_TUNING_PITCH].achieved == pytest.approx(88.0)
    ess = msgs["EXTENDED_SYS_STATE"]
    assert ess.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    st = msgs["SYSTEM_TIME"]
    assert st.time_boot_ms == pytest.approx(bench.vehicle.now_us / 1000, abs=1100)
    assert t.home is None and "HOME_POSITION" not in msgs


def test_stream_rate_follows_its_parameter(bench):
    conn = bench.tcp_client()
    bench.vehicle.params.set("SR0_EXTRA1", 5)
    bench.vehicle.params.set("SR0_RAW_SENS", 0)
    got = rates(bench, conn, 4.0)
    assert got["ATTITUDE"] == pytest.approx(5, abs=0.3)
    assert got["RAW_IMU"] == 0 and got["VFR_HUD"] == pytest.approx(4, abs=0.3)


def test_request_data_stream_sets_channel_rates(bench):
    conn = bench.tcp_client()
    conn.mav.request_data_stream_send(1, 0, M.MAV_DATA_STREAM_ALL, 2, 1)
    got = rates(bench, conn, 5.0)
    for name in ("RAW_IMU", "SYS_STATUS", "RC_CHANNELS", "GLOBAL_POSITION_INT", "ATTITUDE",
                 "VFR_HUD", "BATTERY_STATUS"):
        assert got[name] == pytest.approx(2, abs=0.25), name
    conn.mav.request_data_stream_send(1, 0, M.MAV_DATA_STREAM_POSITION, 0, 0)
    conn.mav.request_data_stream_send(1, 0, M.MAV_DATA_STREAM_EXTRA1, 20, 1)
    got = rates(bench, conn, 5.0)
    assert got["GLOBAL_POSITION_INT"] == 0 and got["ATTITUDE"] == pytest.approx(20, abs=0.3)
    # Not saved: the parameters keep their values, and setting one rules again.
    assert bench.vehicle.params.get("SR0_EXTRA1") == 10
    conn.mav.param_set_send(1, 0, b"SR0_EXTRA1", 3, M.MAV_PARAM_TYPE_INT16)
    got = rates(bench, conn, 5.0)
    assert got["ATTITUDE"] == pytest.approx(3, abs=0.25)


def _command(conn, command, *params):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 0, command, 0, *p)


def _ack(bench, conn, command):
    return bench.wait(conn, "COMMAND_ACK", lambda m: m.command == command)


def test_set_message_interval_acked_and_applied(bench):
    conn = bench.tcp_client()
    _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 40_000)
    assert _ack(bench, conn, M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    assert rates(bench, conn, 4.0)["ATTITUDE"] == pytest.approx(25, abs=0.3)
    _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)
    assert _ack(bench, conn, M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    got = rates(bench, conn, 2.0)
    assert got["ATTITUDE"] == 0 and got["PID_TUNING"] == pytest.approx(20, abs=0.6)
    _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0)
    _ack(bench, conn, M.MAV_CMD_SET_MESSAGE_INTERVAL)
    assert rates(bench, conn, 4.0)["ATTITUDE"] == pytest.approx(10, abs=0.3)
    # A message outside the groups can be made periodic too; HEARTBEAT as well.
    bench.vehicle.telemetry.home = (41.0, -87.0, 180.0)
    _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HOME_POSITION, 500_000)
    _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, 250_000)
    got = rates(bench, conn, 4.0)
    assert got["HOME_POSITION"] == pytest.approx(2, abs=0.3)
    assert got["HEARTBEAT"] == pytest.approx(4, abs=0.3)
    _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 100_000)
    assert _ack(bench, conn, M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_FAILED


def test_rates_count_simulated_time_not_update_calls():
    # 25 Hz updates instead of 50 Hz: the same messages per simulated second.
    b = Bench(dt_us=40_000)
    try:
        conn = b.tcp_client()
        got = rates(b, conn, 10.0)
        assert got["ATTITUDE"] == pytest.approx(10, abs=0.15)
        assert got["VFR_HUD"] == pytest.approx(4, abs=0.15)
        assert got["HEARTBEAT"] == pytest.approx(1, abs=0.15)
    finally:
        b.close()


def test_request_message_and_autopilot_version(bench):
    conn = bench.tcp_client()
    _command(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert _ack(bench, conn, M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    av = bench.wait(conn, "AUTOPILOT_VERSION")
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    assert not av.capabilities & (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                                  | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                                  | M.MAV_PROTOCOL_CAPABILITY_FTP)
    assert av.flight_sw_version == (4 << 24) | (5 << 16) | (7 << 8) | 255
    assert (av.vendor_id, av.product_id) == (0x2341, 0x0010)
    _command(conn, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert _ack(bench, conn, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES).result == 0
    assert bench.wait(conn, "AUTOPILOT_VERSION") is not None
    _command(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
    assert bench.wait(conn, "EXTENDED_SYS_STATE", max_steps=3) is not None
    _command(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert _ack(bench, conn, M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_FAILED
    _command(conn, M.MAV_CMD_REQUEST_MESSAGE, 9999)
    assert _ack(bench, conn, M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_FAILED


def test_home_position_once_set_and_on_request(bench):
    conn = bench.tcp_client()
    bench.collect(conn, 1.0)
    bench.vehicle.telemetry.home = (41.8349, -87.6270, 180.0)
    home = bench.wait(conn, "HOME_POSITION", max_steps=2)
    assert (home.latitude, home.longitude, home.altitude) == (418349000, -876270000, 180000)
    assert list(home.q) == [1.0, 0.0, 0.0, 0.0]
    got = Counter(m.get_type() for m in bench.collect(conn, 3.0))
    assert got["HOME_POSITION"] == 0
    _command(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert _ack(bench, conn, M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    assert bench.wait(conn, "HOME_POSITION", max_steps=2) is not None


def test_timesync_answered(bench):
    conn = bench.tcp_client()
    conn.mav.timesync_send(0, 123456789)
    ts = bench.wait(conn, "TIMESYNC")
    assert ts.ts1 == 123456789
    assert ts.tc1 == pytest.approx(bench.vehicle.now_us * 1000, abs=40_000_000)


def test_long_statustext_is_chunked(bench):
    conn = bench.tcp_client()
    text = "x" * 49 + "END" + "y" * 30
    bench.gcs.send_text(M.MAV_SEVERITY_INFO, "short one")
    bench.gcs.send_text(M.MAV_SEVERITY_WARNING, text)
    msgs = [m for m in bench.collect(conn, 0.1) if m.get_type() == "STATUSTEXT"]
    assert msgs[0].text == "short one" and msgs[0].id == 0
    chunks = msgs[1:]
    assert len(chunks) == 2 and chunks[0].id == chunks[1].id != 0
    assert [c.chunk_seq for c in chunks] == [0, 1]
    assert "".join(c.text for c in chunks) == text
    assert all(c.severity == M.MAV_SEVERITY_WARNING for c in chunks)


def test_udp_channel_uses_its_own_rates_and_sequence():
    b = Bench(urls=("tcp:127.0.0.1:0", "udpin:127.0.0.1:0"))
    try:
        tcp = b.tcp_client()
        udp_port = b.endpoints[1].url.rsplit(":", 1)[1]
        # The `all` dialect decodes AVAILABLE_MODES_MONITOR too, so every
        # frame's sequence number is seen.
        udp = mavutil.mavlink_connection(f"udpout:127.0.0.1:{udp_port}", source_system=255,
                                         dialect="all")
        b.clients.append(udp)
        udp.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        b.vehicle.params.set("SR1_EXTRA1", 2)
        b.collect(udp, 1.0)
        b.collect(tcp, 0.0)
        seqs = []
        counts = Counter()
        for _ in range(250):
            b.step()
            for m in drain(udp):
                counts[m.get_type()] += 1
                seqs.append(m.get_seq())
            drain(tcp)
        assert counts["ATTITUDE"] == pytest.approx(10, abs=1)
        assert counts["HEARTBEAT"] == pytest.approx(5, abs=1)
        gaps = [(a, b_) for a, b_ in zip(seqs, seqs[1:]) if (b_ - a) % 256 != 1]
        assert not gaps
    finally:
        b.close()
