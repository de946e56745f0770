"""MAVLink end to end: pymavlink against the real `hytaq-sitl` process (SPEC §3, §6-8, §10).

Most tests share one emulator running as fast as it can (``--speedup 0``)
with its TCP server and a UDP output to a listener of the test's own, and
leave it as they found it (disarmed, STABILIZE, parameters restored). Tests
that need a fresh vehicle (flight, failsafe, reboot, restart, instances,
real-time figures) start their own. Every wait counts simulated time read
from the vehicle's messages.
"""

from __future__ import annotations

import math
import random
import re
import socket
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from sitl_process import GCS_SYSID, MODES, Link, M, Sitl, free_port, median_p99, port_in_use

pytestmark = pytest.mark.e2e

LATENCY_REPORT = Path("/tmp/team/latency.txt")
TELEMETRY = ["HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME", "ATTITUDE", "GLOBAL_POSITION_INT",
             "LOCAL_POSITION_NED", "GPS_RAW_INT", "VFR_HUD", "RC_CHANNELS", "SERVO_OUTPUT_RAW",
             "RAW_IMU", "SCALED_PRESSURE", "BATTERY_STATUS", "EXTENDED_SYS_STATE",
             "WHEEL_DISTANCE", "PID_TUNING"]
HOME = (41.8349, -87.6270, 180.0)
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED
CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class Shared:
    """The shared emulator, its TCP link, and the listener of its UDP output."""

    def __init__(self, tmp: Path) -> None:
        self.udp_port = free_port()
        # Listening before the emulator starts, so its boot messages arrive.
        self.udp = Link(f"udpin:127.0.0.1:{self.udp_port}", first_heartbeat=False)
        self.sitl = Sitl(tmp / "shared", "--out", f"udpout:127.0.0.1:{self.udp_port}")
        self.link = Link(self.sitl.tcp_url)


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    s = Shared(tmp_path_factory.mktemp("e2e"))
    yield s
    s.link.close()
    s.udp.close()
    assert s.sitl.stop() == 0


@pytest.fixture
def link(shared):
    """The shared vehicle's TCP link, left disarmed in STABILIZE afterwards."""
    yield shared.link
    shared.link.pending.clear()
    shared.link.arm(False, force=True)
    assert shared.link.set_mode(MODES["STABILIZE"]).result == M.MAV_RESULT_ACCEPTED


def heartbeat(link: Link, cond=None) -> object:
    return link.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and (cond is None or cond(m)))


def wait_ready_to_arm(link: Link) -> None:
    """Until SYS_STATUS reports the pre-arm checks healthy (SPEC: within 3 s of boot)."""
    bit = M.MAV_SYS_STATUS_PREARM_CHECK
    link.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & bit, sim_timeout_s=10)


# ---- telemetry -----------------------------------------------------------------------

def test_boot_statustext_on_udp_output(shared):
    """The UDP output carries the boot messages: firmware version and frame, then telemetry."""
    first = shared.udp.collect(1.0)
    texts = shared.udp.texts(first)
    assert any(t.startswith("HyTAQ V") for t in texts), texts
    assert any(t.startswith("Frame: ") and "QUAD" in t for t in texts), texts
    hb = next(m for m in first if m.get_type() == "HEARTBEAT")
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert {m.get_type() for m in first} >= {"ATTITUDE", "SYS_STATUS", "GLOBAL_POSITION_INT"}


def test_heartbeat(link):
    hb = heartbeat(link)
    assert hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.base_mode & CUSTOM and not hb.base_mode & ARMED
    assert hb.custom_mode == MODES["STABILIZE"]
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert hb.mavlink_version == 3
    assert hb.get_srcSystem() == 1
    assert mavutil.mode_string_v10(hb) == "STABILIZE"
    beats = sum(m.get_type() == "HEARTBEAT" for m in link.collect(5.0))
    assert 4 <= beats <= 6, beats  # 1 Hz of simulated time


def test_every_telemetry_message_is_sent_with_sane_contents(link):
    msgs = link.collect(2.0)
    by_type: dict[str, list] = {}
    for m in msgs:
        by_type.setdefault(m.get_type(), []).append(m)
    missing = [t for t in TELEMETRY if t not in by_type]
    assert not missing, f"never sent: {missing}"
    last = {t: v[-1] for t, v in by_type.items()}

    st = last["SYS_STATUS"]
    assert st.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    assert st.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    assert 11_000 < st.voltage_battery < 13_000 and 0 < st.battery_remaining <= 100
    assert 0 <= st.load <= 1000
    assert last["SYSTEM_TIME"].time_boot_ms > 0
    att = last["ATTITUDE"]
    assert abs(att.roll) < 0.05 and abs(att.pitch) < 0.05  # sitting level, disarmed
    assert all(abs(x) < 0.1 for x in (att.rollspeed, att.pitchspeed, att.yawspeed))
    gp = last["GLOBAL_POSITION_INT"]
    assert gp.lat == pytest.approx(HOME[0] * 1e7, abs=100) and gp.lon == pytest.approx(HOME[1] * 1e7, abs=100)
    assert abs(gp.relative_alt) < 500 and gp.alt == pytest.approx(HOME[2] * 1000, abs=1500)
    assert 0 <= gp.hdg < 36000
    lp = last["LOCAL_POSITION_NED"]
    assert math.hypot(lp.x, lp.y) < 5 and abs(lp.z) < 0.5
    gps = last["GPS_RAW_INT"]
    assert gps.fix_type >= 3 and gps.satellites_visible >= 6
    assert gps.lat == pytest.approx(HOME[0] * 1e7, abs=100) and gps.eph < 300
    hud = last["VFR_HUD"]
    assert hud.groundspeed < 0.3 and hud.throttle == 0 and abs(hud.climb) < 0.3
    assert hud.alt == pytest.approx(HOME[2], abs=1.5) and 0 <= hud.heading < 360
    rc = last["RC_CHANNELS"]
    assert rc.chancount >= 5 and (rc.chan1_raw, rc.chan2_raw, rc.chan3_raw, rc.chan4_raw) == (1500, 1500, 1000, 1500)
    servo = last["SERVO_OUTPUT_RAW"]
    assert [servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw] == [1000] * 4
    imu = last["RAW_IMU"]
    assert -1050 < imu.zacc < -950 and abs(imu.xacc) < 50 and abs(imu.yacc) < 50  # 1 g up, in mg
    assert math.hypot(imu.xmag, imu.ymag, imu.zmag) > 100
    baro = last["SCALED_PRESSURE"]
    assert 950 < baro.press_abs < 1013 and -4000 < baro.temperature < 5000
    bat = last["BATTERY_STATUS"]
    assert 11_000 < bat.voltages[0] < 13_000 and bat.battery_remaining == st.battery_remaining
    assert last["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    wd = last["WHEEL_DISTANCE"]
    assert wd.count == 1 and abs(wd.distance[0]) < 0.5
    axes = {m.axis for m in by_type["PID_TUNING"]}
    assert axes == {M.PID_TUNING_ACCZ, M.PID_TUNING_PITCH}
    # Default stream rates (SR0_*), in simulated time.
    n_att = len(by_type["ATTITUDE"])
    assert 18 <= n_att <= 22, n_att
    assert 6 <= len(by_type["GPS_RAW_INT"]) <= 10


def test_each_endpoint_has_its_own_stream_rates(shared, link):
    """TCP is channel 0 (SR0_*), the UDP output channel 1 (SR1_*)."""
    udp = shared.udp
    assert link.param_set("SR1_EXTRA1", 2, "INT16").param_value == 2.0
    try:
        link.sync()
        udp.drain()
        udp.advance(0.5)
        n_udp = sum(m.get_type() == "ATTITUDE" for m in udp.collect(3.0))
        assert 5 <= n_udp <= 7, n_udp
        link.drain()
        n_tcp = sum(m.get_type() == "ATTITUDE" for m in link.collect(1.0))
        assert 9 <= n_tcp <= 11, n_tcp
    finally:
        link.param_set("SR1_EXTRA1", 10, "INT16")


def test_home_position_and_autopilot_version_on_request(link):
    ack = link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, keep=True)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    home = link.wait("HOME_POSITION")
    assert home.latitude == pytest.approx(HOME[0] * 1e7, abs=200)
    assert home.longitude == pytest.approx(HOME[1] * 1e7, abs=200)
    assert home.altitude == pytest.approx(HOME[2] * 1000, abs=2000)

    for request in ((M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
                    (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)):
        assert link.command(*request, keep=True).result == M.MAV_RESULT_ACCEPTED
        ver = link.wait("AUTOPILOT_VERSION")
        assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert ver.flight_sw_version >> 24 == 0 and (ver.flight_sw_version >> 16) & 0xFF == 1

    # A message this vehicle cannot send is refused.
    assert link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_VIBRATION).result == M.MAV_RESULT_FAILED


def test_timesync_answers_with_vehicle_time(link):
    link.sync()
    before_ns = link.sim_s * 1e9
    link.mav.timesync_send(0, 123456789)
    ts = link.wait("TIMESYNC", lambda m: m.ts1 == 123456789)
    # A SYSTEM_TIME asked for once the answer is in was sent later: its time bounds tc1 (to its 1 ms).
    link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYSTEM_TIME)
    later = link.wait("SYSTEM_TIME")
    assert before_ns <= ts.tc1 <= later.time_boot_ms * 1e6 + 1e6
    link.mav.timesync_send(5, 42)  # an answer (tc1 != 0) is not answered
    assert not [m for m in link.sync() if m.get_type() == "TIMESYNC"]


# ---- commands ------------------------------------------------------------------------

def test_arm_and_disarm(link):
    wait_ready_to_arm(link)
    assert link.arm().result == M.MAV_RESULT_ACCEPTED
    hb = heartbeat(link, lambda m: m.base_mode & ARMED)
    assert hb.system_status == M.MAV_STATE_ACTIVE
    assert link.arm(False).result == M.MAV_RESULT_ACCEPTED
    heartbeat(link, lambda m: not m.base_mode & ARMED)


def test_prearm_refusal_in_land(link):
    """Arming in LAND is refused: COMMAND_ACK FAILED and a PreArm STATUSTEXT."""
    assert link.set_mode(MODES["LAND"]).result == M.MAV_RESULT_ACCEPTED
    ack = link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, keep=True)
    assert ack.result == M.MAV_RESULT_FAILED
    assert "LAND" in link.wait_text("PreArm:")
    assert not heartbeat(link).base_mode & ARMED


@pytest.mark.parametrize("name", ["ALT_HOLD", "LAND", "BRAKE", "ROLLING", "STABILIZE"])
def test_do_set_mode_every_mode(link, name):
    number = MODES[name]
    ack = link.set_mode(number)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    hb = heartbeat(link, lambda m: m.custom_mode == number)
    assert hb.base_mode & CUSTOM
    assert mavutil.mode_mapping_bynumber(M.MAV_TYPE_QUADROTOR).get(number, "ROLLING") == name


def test_brake_as_mavsdk_hold_sends_it(link):
    """MAVSDK's hold(): DO_SET_MODE param1 129 (custom | safety-armed flag), custom mode 17."""
    ack = link.command(M.MAV_CMD_DO_SET_MODE, 129, 17)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    heartbeat(link, lambda m: m.custom_mode == 17)
    # Without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED the custom mode is not taken.
    assert link.command(M.MAV_CMD_DO_SET_MODE, 0, 0).result != M.MAV_RESULT_ACCEPTED
    assert heartbeat(link).custom_mode == 17


@pytest.mark.parametrize("name", ["AUTO", "LOITER", "RTL", "GUIDED"])
def test_modes_this_vehicle_lacks_are_refused(link, name):
    number = {v: k for k, v in mavutil.mode_mapping_acm.items()}[name]
    ack = link.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, number, keep=True)
    assert ack.result == M.MAV_RESULT_FAILED
    assert str(number) in link.wait_text("mode")
    assert heartbeat(link).custom_mode == MODES["STABILIZE"]


def test_set_mode_message_acked_as_command_11(link):
    link.mav.set_mode_send(link.sysid, CUSTOM, MODES["ALT_HOLD"])
    ack = link.wait("COMMAND_ACK", lambda m: m.command == M.MAVLINK_MSG_ID_SET_MODE)
    assert ack.command == 11 and ack.result == M.MAV_RESULT_ACCEPTED
    heartbeat(link, lambda m: m.custom_mode == MODES["ALT_HOLD"])
    link.mav.set_mode_send(link.sysid, CUSTOM, 3)  # AUTO
    assert link.wait("COMMAND_ACK", lambda m: m.command == 11).result == M.MAV_RESULT_FAILED


def test_nav_land(link):
    assert link.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
    heartbeat(link, lambda m: m.custom_mode == MODES["LAND"])


def test_command_int(link):
    ack = link.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, MODES["BRAKE"], as_int=True)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    heartbeat(link, lambda m: m.custom_mode == MODES["BRAKE"])
    assert link.command(M.MAV_CMD_NAV_TAKEOFF, as_int=True).result == M.MAV_RESULT_UNSUPPORTED


@pytest.mark.parametrize("command", [M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_DO_SET_HOME,
                                     M.MAV_CMD_PREFLIGHT_CALIBRATION, 31999])
def test_unknown_commands_are_unsupported(link, command):
    ack = link.command(command, 1, 2, 3)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (GCS_SYSID, M.MAV_COMP_ID_MISSIONPLANNER)


def test_set_message_interval_is_acked_and_applied(link):
    att = M.MAVLINK_MSG_ID_ATTITUDE
    try:
        assert link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, att, 40_000).result == M.MAV_RESULT_ACCEPTED
        link.advance(0.1)
        stamps = [m.time_boot_ms for m in link.collect(2.0) if m.get_type() == "ATTITUDE"]
        assert 48 <= len(stamps) <= 52, len(stamps)  # 25 Hz in simulated time
        assert {b - a for a, b in zip(stamps, stamps[1:])} == {40}
        assert link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1).result == M.MAV_RESULT_ACCEPTED
        link.advance(0.1)
        assert not [m for m in link.collect(1.0) if m.get_type() == "ATTITUDE"]
        # A rate for a message not in any stream group (HOME_POSITION is on request only)
        # and a message the vehicle cannot send.
        assert link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VIBRATION,
                            100_000).result == M.MAV_RESULT_FAILED
    finally:
        assert link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0).result == M.MAV_RESULT_ACCEPTED
    link.advance(0.2)
    stamps = [m.time_boot_ms for m in link.collect(1.0) if m.get_type() == "ATTITUDE"]
    assert 9 <= len(stamps) <= 11  # back to SR0_EXTRA1 (10 Hz)


def test_request_data_stream(link):
    try:
        link.mav.request_data_stream_send(*link.target, M.MAV_DATA_STREAM_RAW_SENSORS, 20, 1)
        link.sync()
        link.advance(0.2)
        n = sum(m.get_type() == "RAW_IMU" for m in link.collect(1.0))
        assert 19 <= n <= 21, n
    finally:
        assert link.param_set("SR0_RAW_SENS", 4, "INT16").param_value == 4.0
    link.advance(0.3)
    n = sum(m.get_type() == "RAW_IMU" for m in link.collect(2.0))
    assert 7 <= n <= 9, n


# ---- parameters ----------------------------------------------------------------------

def test_param_list_complete_and_paced(link):
    # SYSTEM_TIME on every GCS update (50 Hz) stamps each burst with the vehicle's time.
    systime = M.MAVLINK_MSG_ID_SYSTEM_TIME
    assert link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, systime, 20_000).result == M.MAV_RESULT_ACCEPTED
    try:
        link.mav.param_request_list_send(*link.target)
        got: dict[int, object] = {}
        bursts: dict[float, int] = {}
        first_s = None
        while True:
            m = link.wait("PARAM_VALUE", sim_timeout_s=2.0)
            first_s = link.sim_s if first_s is None else first_s
            assert m.param_index not in got, f"index {m.param_index} sent twice"
            got[m.param_index] = m
            bursts[link.sim_s] = bursts.get(link.sim_s, 0) + 1
            if len(got) == m.param_count:
                break
    finally:
        link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, systime, 0)
    count = next(iter(got.values())).param_count
    assert sorted(got) == list(range(count)) and count > 150
    names = [got[i].param_id for i in range(count)]
    assert len(set(names)) == count and all(0 < len(n) <= 16 for n in names)
    pinned = {"SYSID_THISMAV", "SCHED_LOOP_RATE", "SCHED_DEBUG", "FLTMODE_CH", "FLTMODE6", "RC8_TRIM",
              "RC_OVERRIDE_TIME", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "BATT_CRT_MAH", "LAND_SPEED",
              "WENC_CPR", "GRND_SPD_IMAX", "GRND_PITCH", "GRND_TURN_MAX", "SR0_EXTRA3", "SR1_PARAMS",
              "XBEE_RATE", "SIM_RATE_HZ", "SIM_RC_FAIL", "SIM_CRR", "SIM_WIND_DIR", "SIM_SPEEDUP"}
    assert pinned <= set(names), pinned - set(names)
    # Paced: bursts of at most 5 at SR0_PARAMS (50 Hz) of simulated time.
    assert max(bursts.values()) <= 5
    assert link.sim_s - first_s >= (count / 5 - 2) * 0.02


def test_a_tcp_client_gets_the_banner_with_its_parameter_download(link):
    # The boot texts went out before this client connected; a parameter
    # download repeats them, as ArduPilot does.
    link.mav.param_request_list_send(*link.target)
    assert link.wait_text("HyTAQ V").startswith("HyTAQ V0.")
    assert link.wait_text("Frame: ").startswith("Frame: QUAD/X")
    # Let the download finish, so that it does not mix with the next test's reads.
    link.wait("PARAM_VALUE", lambda m: m.param_index == m.param_count - 1, sim_timeout_s=10.0)


def test_param_read_by_name_and_index_with_types(link):
    expect = {"SCHED_LOOP_RATE": (M.MAV_PARAM_TYPE_INT16, 100.0), "FLTMODE6": (M.MAV_PARAM_TYPE_INT8, 17.0),
              "GRND_PITCH": (M.MAV_PARAM_TYPE_REAL32, 90.0), "WENC_CPR": (M.MAV_PARAM_TYPE_INT16, None),
              "SYSID_THISMAV": (None, 1.0), "GRND_SPD_MAX": (M.MAV_PARAM_TYPE_REAL32, 6.0)}
    for name, (ptype, value) in expect.items():
        m = link.param_request(name)
        if ptype is not None:
            assert m.param_type == ptype, name
        if value is not None:
            assert m.param_value == value, name
        by_index = link.param_request(index=m.param_index)
        assert (by_index.param_id, by_index.param_value) == (name, m.param_value)
    link.mav.param_request_read_send(*link.target, b"NO_SUCH_PARAM", -1)
    assert not [m for m in link.sync() if m.get_type() == "PARAM_VALUE"]


def test_param_set_converts_refuses_and_broadcasts(shared, link):
    udp = shared.udp
    other = Link(shared.sitl.tcp_url, source_system=200)
    default = link.param_request("GRND_SPD_P").param_value
    assert default != pytest.approx(0.35)
    try:
        udp.drain()  # room in its socket buffer for what follows
        m = link.param_set("GRND_SPD_P", 0.35)
        assert m.param_type == M.MAV_PARAM_TYPE_REAL32 and m.param_value == pytest.approx(0.35, abs=1e-7)
        # The change reaches every channel (UDP output) and every TCP client.
        for listener in (udp, other):
            assert listener.wait("PARAM_VALUE", lambda x: (x.param_id, x.param_value) == ("GRND_SPD_P", m.param_value))
        # An integer parameter takes an integral float sent as any type; the answer carries its own type.
        m = link.param_set("FLTMODE6", 2, "REAL32")
        assert (m.param_type, m.param_value) == (M.MAV_PARAM_TYPE_INT8, 2.0)
        assert link.param_request("FLTMODE6").param_value == 2.0
        # Refusals: out of range, not an integer, NaN. The value stays, with a STATUSTEXT.
        for name, bad, ptype, now in (("GRND_PITCH", 500.0, "REAL32", 90.0),
                                      ("FLTMODE6", 2.5, "INT8", 2.0),
                                      ("GRND_SPD_P", float("nan"), "REAL32", m.param_value),
                                      ("LAND_SPEED", 1e9, "INT16", 50.0)):
            answer = link.param_set(name, bad, ptype, keep=True)
            assert answer.param_value == pytest.approx(now if name != "GRND_SPD_P" else 0.35), name
            text = link.wait_text(name)
            assert any(why in text for why in ("out of range", "not an integer", "not a finite")), text
        # Unknown names are ignored.
        link.mav.param_set_send(*link.target, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
        assert not [x for x in link.sync() if x.get_type() == "PARAM_VALUE"]
    finally:
        link.param_set("GRND_SPD_P", default)
        link.param_set("FLTMODE6", 17, "INT8")
        other.close()


# ---- robustness ----------------------------------------------------------------------

def test_malformed_input_never_stops_the_channel(link):
    good = mavlink1.MAVLink(None, GCS_SYSID, 190)
    ping = good.param_request_read_encode(link.sysid, 1, b"GRND_PITCH", -1).pack(good)
    v2 = M.MAVLink(None, GCS_SYSID, 190)
    v2.WIRE_PROTOCOL_VERSION = "2.0"
    ping2 = v2.param_request_read_encode(link.sysid, 1, b"SYSID_THISMAV", -1).pack(v2)
    bad_crc = bytearray(ping2)
    bad_crc[-1] ^= 0xFF
    junk = [b"\x00" * 100, bytes(range(256)), b"\xfd\xff" + b"\x55" * 40, bytes(bad_crc),
            ping2[:9], b"\xfe\x09", b"\xfd\x05\x00\x00\x00\xff\x01\xde\xc0\x0e" + b"\x01" * 7,
            b"hello vehicle\r\n" * 20]
    for _i in range(3):
        for chunk in junk:
            link.write(chunk)
        # A good frame right after junk and a truncated frame: v1 and v2 both answered.
        link.write(ping)
        assert link.wait("PARAM_VALUE", lambda m: m.param_id == "GRND_PITCH").param_value == 90.0
        link.write(ping2)
        assert link.wait("PARAM_VALUE", lambda m: m.param_id == "SYSID_THISMAV").param_value == 1.0
    assert heartbeat(link).type == M.MAV_TYPE_QUADROTOR
    # A client vanishing mid-frame does not hurt the others.
    with socket.create_connection(("127.0.0.1", int(link.conn.port.getpeername()[1]))) as s:
        s.sendall(ping2[:7])
    link.advance(0.5)
    link.write(ping2)
    assert link.wait("PARAM_VALUE", lambda m: m.param_id == "SYSID_THISMAV")


def test_override_and_manual_control_reach_rc_channels(link):
    try:
        link.rc_override(ch1=1600, ch2=1400, ch4=1700)
        rc = link.wait("RC_CHANNELS", lambda m: m.chan1_raw == 1600)
        assert (rc.chan2_raw, rc.chan3_raw, rc.chan4_raw) == (1400, 1000, 1700)
        # Only SYSID_MYGCS (255) may override.
        stranger = mavlink1.MAVLink(None, 7, 1)
        link.write(stranger.rc_channels_override_encode(link.sysid, 1, 1900, *[65535] * 7).pack(stranger))
        link.sync()
        assert link.wait("RC_CHANNELS").chan1_raw == 1600
        # 0 releases a channel to the receiver.
        link.mav.rc_channels_override_send(*link.target, 0, 0, 0, 0, *[65535] * 4, *[0] * 10)
        rc = link.wait("RC_CHANNELS", lambda m: m.chan1_raw == 1500)
        assert (rc.chan2_raw, rc.chan4_raw) == (1500, 1500)
        # MANUAL_CONTROL: x pitch, y roll, r yaw -1000..1000, z throttle 0..1000 (RC1..4 1100..1900).
        link.mav.manual_control_send(link.sysid, 0, 500, 500, -1000, 0)
        rc = link.wait("RC_CHANNELS", lambda m: m.chan1_raw == 1700)
        assert (rc.chan2_raw, rc.chan3_raw, rc.chan4_raw) == (1500, 1500, 1100)
    finally:
        link.mav.rc_channels_override_send(*link.target, 0, 0, 0, 0, *[65535] * 4, *[0] * 10)
    link.wait("RC_CHANNELS", lambda m: m.chan3_raw == 1000)


# ---- a vehicle of its own ------------------------------------------------------------

def hold_sticks(link: Link, sim_s: float, **channels: int) -> list:
    """Keep RC override `channels` for `sim_s` simulated s (refreshed every 0.5 s); the messages."""
    out = []
    end = link.elapsed_s + sim_s
    while link.elapsed_s < end:
        link.rc_override(**channels)
        out += link.collect(min(0.5, end - link.elapsed_s))
    return out


def last(msgs: list, mtype: str):
    return [m for m in msgs if m.get_type() == mtype][-1]


def test_prearm_check_failure_refuses_arming(tmp_path):
    with Sitl(tmp_path) as sitl:
        link = Link(sitl.tcp_url)
        wait_ready_to_arm(link)
        link.param_set("SIM_RC_FAIL", 1, "INT8")  # the receiver loses its signal
        st = link.wait("SYS_STATUS", lambda m: not m.onboard_control_sensors_health
                       & M.MAV_SYS_STATUS_PREARM_CHECK)
        assert not st.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        ack = link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, keep=True)
        assert ack.result == M.MAV_RESULT_FAILED
        assert re.search("RC not found|Radio failsafe", link.wait_text("PreArm: "))
        assert heartbeat(link, lambda m: m.system_status == M.MAV_STATE_CRITICAL).base_mode & ARMED == 0
        # Forced arming skips the checks, as ArduPilot's 21196.
        assert link.arm(force=True).result == M.MAV_RESULT_ACCEPTED
        assert link.arm(False).result == M.MAV_RESULT_ACCEPTED
        link.param_set("SIM_RC_FAIL", 0, "INT8")
        link.wait_text("Radio failsafe cleared")
        wait_ready_to_arm(link)
        assert link.arm().result == M.MAV_RESULT_ACCEPTED
        link.close()


def test_gcs_failsafe_at_the_right_simulated_time(tmp_path):
    """FS_GCS_ENABLE 1: FS_GCS_TIMEOUT (5 s) of simulated time after the last message of the GCS."""
    with Sitl(tmp_path) as sitl:
        link = Link(sitl.tcp_url)
        link.param_set("FS_GCS_ENABLE", 1, "INT8")
        systime = M.MAVLINK_MSG_ID_SYSTEM_TIME
        link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, systime, 20_000)  # a stamp per GCS update
        # The last message: the SYSTEM_TIME that answers it carries the time it was heard.
        link.command(M.MAV_CMD_REQUEST_MESSAGE, systime)
        heard_ms = link.wait("SYSTEM_TIME").time_boot_ms
        text = link.wait("STATUSTEXT", lambda m: m.full == "GCS failsafe", sim_timeout_s=8.0)
        assert text.severity == M.MAV_SEVERITY_CRITICAL
        before_ms = link.sim_s * 1000
        after_ms = link.wait("SYSTEM_TIME").time_boot_ms
        # Checked at 10 Hz, sent with the next GCS update (50 Hz).
        assert 5000 <= after_ms - heard_ms <= 5120, (heard_ms, before_ms, after_ms)
        assert before_ms - heard_ms < 5100
        assert heartbeat(link).system_status == M.MAV_STATE_CRITICAL
        link.heartbeat()
        link.wait_text("GCS failsafe cleared")
        assert heartbeat(link).system_status == M.MAV_STATE_STANDBY
        link.close()


def test_rc_override_flies_alt_hold_then_lands(tmp_path):
    with Sitl(tmp_path) as sitl:
        link = Link(sitl.tcp_url)
        wait_ready_to_arm(link)
        hold_sticks(link, 0.5, ch1=1500, ch2=1500, ch3=1000, ch4=1500)
        assert link.arm().result == M.MAV_RESULT_ACCEPTED
        assert link.set_mode(MODES["ALT_HOLD"]).result == M.MAV_RESULT_ACCEPTED
        msgs = hold_sticks(link, 4.0, ch3=1800)  # above mid-stick: climb
        gp = last(msgs, "GLOBAL_POSITION_INT")
        assert 3.0 < gp.relative_alt / 1000 < 9.0 and gp.vz < -50  # NED: climbing
        assert last(msgs, "EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR
        assert last(msgs, "VFR_HUD").climb > 0.5
        assert min(last(msgs, "SERVO_OUTPUT_RAW").servo1_raw, last(msgs, "SERVO_OUTPUT_RAW").servo3_raw) > 1200
        msgs = hold_sticks(link, 4.0, ch3=1500)  # mid-stick: hold
        alts = [m.relative_alt / 1000 for m in msgs[len(msgs) // 2:] if m.get_type() == "GLOBAL_POSITION_INT"]
        assert max(alts) - min(alts) < 0.5, alts
        att = last(msgs, "ATTITUDE")
        assert abs(att.roll) < 0.1 and abs(att.pitch) < 0.1
        assert link.set_mode(MODES["LAND"]).result == M.MAV_RESULT_ACCEPTED
        descent = hold_sticks(link, 2.0, ch3=1500)
        assert last(descent, "VFR_HUD").climb == pytest.approx(-0.5, abs=0.2)  # LAND_SPEED 50 cm/s
        for _ in range(30):  # disarms on touchdown
            msgs = hold_sticks(link, 1.0, ch3=1500)
            if not last(msgs, "HEARTBEAT").base_mode & ARMED:
                break
        assert not heartbeat(link).base_mode & ARMED
        assert abs(link.wait("GLOBAL_POSITION_INT").relative_alt) < 300
        link.close()


@pytest.fixture(scope="module")
def rolling(tmp_path_factory):
    """Two simulated seconds of telemetry while rolling at half stick, after 8 s to settle."""
    with Sitl(tmp_path_factory.mktemp("rolling")) as sitl:
        link = Link(sitl.tcp_url)
        wait_ready_to_arm(link)
        assert link.set_mode(MODES["ROLLING"]).result == M.MAV_RESULT_ACCEPTED
        hold_sticks(link, 0.5, ch3=1100)
        assert link.arm().result == M.MAV_RESULT_ACCEPTED
        hold_sticks(link, 8.0, ch3=1500)  # half stick: GRND_SPD_MAX / 2 = 3 m/s
        msgs = hold_sticks(link, 2.0, ch3=1500)
        link.close()
    return msgs


def test_rolling_groundspeed_is_the_cage_speed(rolling):
    msgs = rolling
    wheel = [m for m in msgs if m.get_type() == "WHEEL_DISTANCE"]
    wheel_mps = (wheel[-1].distance[0] - wheel[0].distance[0]) / ((wheel[-1].time_usec - wheel[0].time_usec) * 1e-6)
    hud = last(msgs, "VFR_HUD")
    assert hud.groundspeed == pytest.approx(3.0, abs=0.4)
    assert hud.groundspeed == pytest.approx(abs(wheel_mps), rel=0.15)
    assert last(msgs, "GPS_RAW_INT").vel / 100 == pytest.approx(hud.groundspeed, rel=0.2)
    assert last(msgs, "EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert math.degrees(last(msgs, "ATTITUDE").pitch) < -30  # tilted forward (aviation pitch = -theta)
    hb = last(msgs, "HEARTBEAT")
    assert hb.custom_mode == MODES["ROLLING"] and hb.base_mode & ARMED
    # PID_TUNING of the speed loop (ACCZ, m/s).
    speed = last([m for m in msgs if m.get_type() == "PID_TUNING" and m.axis == M.PID_TUNING_ACCZ], "PID_TUNING")
    assert speed.desired == pytest.approx(3.0, abs=0.05)
    assert speed.achieved == pytest.approx(hud.groundspeed, abs=0.3)


def test_rolling_pid_tuning_pitch_in_degrees(rolling):
    """The pitch hold's PID_TUNING in degrees of the paper's theta, as the GRND log and ArduPilot."""
    pitch_deg = -math.degrees(last(rolling, "ATTITUDE").pitch)
    pitch = last([m for m in rolling if m.get_type() == "PID_TUNING" and m.axis == M.PID_TUNING_PITCH],
                 "PID_TUNING")
    assert pitch.achieved == pytest.approx(pitch_deg, abs=5.0)
    assert 30.0 < pitch.desired <= 90.0


def test_params_persist_across_a_restart(tmp_path):
    store = tmp_path / "eeprom.parm"
    with Sitl(tmp_path) as sitl:
        link = Link(sitl.tcp_url)
        default = link.param_request("GRND_SPD_P").param_value
        link.param_set("GRND_SPD_P", 0.35)
        link.param_set("FLTMODE6", 2, "INT8")
        link.advance(1.2)
        text = store.read_text()  # saved within 1 s, not only at exit
        assert "GRND_SPD_P" in text and "FLTMODE6" in text
        link.close()
    with Sitl(tmp_path) as sitl:
        link = Link(sitl.tcp_url)
        assert link.param_request("GRND_SPD_P").param_value == pytest.approx(0.35)
        assert link.param_request("FLTMODE6").param_value == 2.0
        assert link.param_request("FLTMODE5").param_value == 40.0
        link.close()
    with Sitl(tmp_path, "--wipe") as sitl:
        link = Link(sitl.tcp_url)
        assert link.param_request("GRND_SPD_P").param_value == default
        link.close()


def test_reboot_command_restarts_the_firmware_and_keeps_params(tmp_path):
    with Sitl(tmp_path) as sitl:
        link = Link(sitl.tcp_url)
        link.param_set("GRND_SPD_P", 0.4)
        wait_ready_to_arm(link)
        assert link.arm().result == M.MAV_RESULT_ACCEPTED
        ack = link.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, keep=True)
        assert ack.result == M.MAV_RESULT_FAILED
        link.wait_text("Reboot refused")
        assert link.arm(False).result == M.MAV_RESULT_ACCEPTED
        assert link.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0).result == M.MAV_RESULT_UNSUPPORTED
        link.advance(3.0)
        assert link.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1).result == M.MAV_RESULT_ACCEPTED
        version = link.wait("STATUSTEXT", lambda m: (m.full or "").startswith("HyTAQ V"), keep=True)
        msgs = link.drain()
        assert link.reboots == 1 and link.sim_s < 1.0  # time_boot_ms starts again
        assert version.severity == M.MAV_SEVERITY_INFO
        assert any(m.get_type() == "STATUSTEXT" and m.text.startswith("Frame:") for m in msgs + link.collect(0.5))
        assert link.param_request("GRND_SPD_P").param_value == pytest.approx(0.4)
        assert heartbeat(link).custom_mode == MODES["STABILIZE"]
        link.close()
    assert "GRND_SPD_P" in (tmp_path / "eeprom.parm").read_text()


def test_two_instances_side_by_side(tmp_path):
    ports = {7: (5830, 14620), 8: (5840, 14630)}
    for tcp, udp in ports.values():
        if port_in_use(tcp, socket.SOCK_STREAM) or port_in_use(udp, socket.SOCK_DGRAM):
            pytest.skip(f"default ports {tcp}/{udp} of instances 7 and 8 are taken")
    listeners = {n: Link(f"udpin:127.0.0.1:{udp}", first_heartbeat=False) for n, (_, udp) in ports.items()}
    procs = {n: Sitl(tmp_path / f"i{n}", "-I", str(n), tcp=None, no_out=False) for n in ports}
    try:
        links = {}
        for n, (tcp, udp) in ports.items():
            assert procs[n].ready["tcp"] == [f"127.0.0.1:{tcp}"]
            assert procs[n].ready["out"] == [f"udpout:127.0.0.1:{udp}"]
            links[n] = Link(f"tcp:127.0.0.1:{tcp}")
            assert links[n].sysid == n + 1
            assert listeners[n].wait("HEARTBEAT", sim_timeout_s=None).get_srcSystem() == n + 1
            assert links[n].param_request("SYSID_THISMAV").param_value == n + 1
        default = links[8].param_request("GRND_SPD_P").param_value
        assert links[7].param_set("GRND_SPD_P", 0.5).param_value == pytest.approx(0.5)
        assert links[8].param_request("GRND_SPD_P").param_value == default
        assert links[8].set_mode(MODES["ROLLING"]).result == M.MAV_RESULT_ACCEPTED
        assert heartbeat(links[7]).custom_mode == MODES["STABILIZE"]
        assert heartbeat(links[8]).custom_mode == MODES["ROLLING"]
        # Each listener hears only its own instance.
        for n, listener in listeners.items():
            # (pymavlink leaves the header of messages its dialect lacks, such as 437, unset.)
            heard = {m.get_srcSystem() for m in listener.drain() + listener.collect(1.0)
                     if not m.get_type().startswith("UNKNOWN_")}
            assert heard == {n + 1}, heard
        links[7].advance(1.0)
        for link in links.values():
            link.close()
    finally:
        codes = [p.stop() for p in procs.values()]
        for listener in listeners.values():
            listener.close()
    assert codes == [0, 0]
    assert "GRND_SPD_P" in (tmp_path / "i7" / "eeprom.parm").read_text()
    assert not (tmp_path / "i8" / "eeprom.parm").exists() or \
        "GRND_SPD_P" not in (tmp_path / "i8" / "eeprom.parm").read_text()


@pytest.mark.slow
def test_real_time_rates_and_command_latency(tmp_path):
    """At --speedup 1: a requested rate holds in simulated time and every command is answered.

    The wall-clock figures (rate against the host's clock, COMMAND_ACK
    latency) depend on how busy the host is: they are measured and reported
    here, figures to watch, not asserted.
    """
    with Sitl(tmp_path, speedup=1.0) as sitl:
        link = Link(sitl.tcp_url)
        att = M.MAVLINK_MSG_ID_ATTITUDE
        assert link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, att, 50_000).result == M.MAV_RESULT_ACCEPTED
        link.wait("ATTITUDE")
        t0 = time.monotonic()
        stamps = []
        while (now := time.monotonic()) - t0 < 3.0:
            m = link.recv(0.05)
            if m is not None and m.get_type() == "ATTITUDE":
                stamps.append((now, m.time_boot_ms))
        wall_hz = (len(stamps) - 1) / (stamps[-1][0] - stamps[0][0])
        sim_hz = (len(stamps) - 1) / ((stamps[-1][1] - stamps[0][1]) * 1e-3)
        speed = (stamps[-1][1] - stamps[0][1]) * 1e-3 / (stamps[-1][0] - stamps[0][0])

        rng = random.Random(1)
        latencies_ms = []
        for _i in range(100):
            time.sleep(rng.uniform(0.0, 0.02))  # commands arrive at any phase of the 50 Hz GCS task
            t = time.perf_counter()
            ack = link.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, MODES["STABILIZE"])
            latencies_ms.append((time.perf_counter() - t) * 1e3)
            assert ack.result == M.MAV_RESULT_ACCEPTED
        link.close()
    median_ms, p99_ms = median_p99(latencies_ms)
    report = (f"speedup 1: ATTITUDE requested 20 Hz -> {wall_hz:.2f} Hz wall, {sim_hz:.2f} Hz simulated "
              f"(simulated/wall {speed:.3f}) over {stamps[-1][0] - stamps[0][0]:.2f} s\n"
              f"COMMAND_LONG -> COMMAND_ACK over {len(latencies_ms)} commands: median {median_ms:.1f} ms, "
              f"p99 {p99_ms:.1f} ms, max {max(latencies_ms):.1f} ms\n")
    print(report)
    if LATENCY_REPORT.parent.is_dir():
        LATENCY_REPORT.write_text(report)
    assert sim_hz == pytest.approx(20.0, rel=0.02)
