"""Commands, modes and pilot input through the GCS, from pymavlink clients."""

from __future__ import annotations

import pytest
from gcs_harness import Bench, drain
from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


def command(conn, cmd, *params, target=(1, 0)):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(target[0], target[1], cmd, 0, *p)


def ack(bench, conn, cmd, max_steps=20):
    return bench.wait(conn, "COMMAND_ACK", lambda m: m.command == cmd, max_steps=max_steps)


def ack_texts(bench, conn, cmd):
    """The one COMMAND_ACK for `cmd` and the STATUSTEXTs sent with it."""
    msgs = bench.collect(conn, 0.06)
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == cmd]
    assert len(acks) == 1
    return acks[0], [m.text for m in msgs if m.get_type() == "STATUSTEXT"]


def test_arm_disarm_and_force(bench):
    conn = bench.tcp_client()
    v = bench.vehicle
    command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    a = ack(bench, conn, M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert a.result == M.MAV_RESULT_ACCEPTED and v.armed
    assert (a.target_system, a.target_component) == (255, 0)
    assert bench.wait(conn, "HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack(bench, conn, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
    assert not v.armed and v.called("disarm") == [("disarm", False)]
    v.prearm_failure = "Throttle not low"
    command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    a, texts = ack_texts(bench, conn, M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert a.result == M.MAV_RESULT_FAILED
    assert texts == ["PreArm: Throttle not low"] and not v.armed
    command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
    assert ack(bench, conn, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
    assert v.armed and v.called("arm")[-1] == ("arm", True)


def test_do_set_mode_every_vehicle_mode_and_refusals(bench):
    conn = bench.tcp_client(dialect="all")
    v = bench.vehicle
    for number in (2, 9, 17, 40, 0):
        command(conn, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)
        assert ack(bench, conn, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
        assert v.mode_number == number
        cur = bench.wait(conn, "CURRENT_MODE", max_steps=2)
        assert cur.custom_mode == number and cur.intended_custom_mode == number
        assert bench.wait(conn, "HEARTBEAT", lambda m, n=number: m.custom_mode == n)
    for number in (3, 5, 6, 99):  # AUTO, LOITER, RTL: not on this vehicle
        command(conn, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)
        a, texts = ack_texts(bench, conn, M.MAV_CMD_DO_SET_MODE)
        assert a.result == M.MAV_RESULT_FAILED and texts == [f"No such mode {number}"]
    assert v.mode_number == 0
    # MAVSDK's action.hold(): base mode 129, custom mode 17 (BRAKE).
    command(conn, M.MAV_CMD_DO_SET_MODE, 129, 17)
    assert ack(bench, conn, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    assert v.mode_number == 17
    # Without CUSTOM_MODE_ENABLED the custom mode means nothing.
    command(conn, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_SAFETY_ARMED, 40)
    assert ack(bench, conn, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_DENIED
    assert v.mode_number == 17


def test_vehicle_refusing_a_mode_gives_failed_and_its_reason(bench):
    conn = bench.tcp_client()
    v = bench.vehicle
    v.set_mode = lambda number, reason: v.refuse("Mode change to LAND failed: armed on ground")
    command(conn, M.MAV_CMD_DO_SET_MODE, 1, 9)
    a, texts = ack_texts(bench, conn, M.MAV_CMD_DO_SET_MODE)
    assert a.result == M.MAV_RESULT_FAILED
    assert texts == ["Mode change to LAND failed: armed on ground"]


def test_command_int_and_set_mode_message(bench):
    conn = bench.tcp_client()
    v = bench.vehicle
    conn.mav.command_int_send(1, 1, 0, M.MAV_CMD_DO_SET_MODE, 0, 0, 1, 40, 0, 0, 0, 0, 0)
    assert ack(bench, conn, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    assert v.mode_number == 40
    conn.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 2)
    a = ack(bench, conn, M.MAVLINK_MSG_ID_SET_MODE)
    assert a.command == 11 and a.result == M.MAV_RESULT_ACCEPTED and v.mode_number == 2
    conn.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    assert ack(bench, conn, 11).result == M.MAV_RESULT_FAILED and v.mode_number == 2
    # pymavlink's own helper (mavutil.set_mode) works with a mode number.
    conn.set_mode(17)
    assert ack(bench, conn, M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    assert v.mode_number == 17


def test_nav_land_reboot_and_unknown_command(bench):
    conn = bench.tcp_client()
    v = bench.vehicle
    command(conn, M.MAV_CMD_NAV_LAND)
    assert ack(bench, conn, M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
    assert v.mode_number == 9
    command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
    assert ack(bench, conn, M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_UNSUPPORTED
    conn.mav.command_int_send(1, 1, 0, 31337, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert ack(bench, conn, 31337).result == M.MAV_RESULT_UNSUPPORTED
    v.armed = True
    command(conn, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    assert ack(bench, conn, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN).result == M.MAV_RESULT_FAILED
    assert not v.called("reboot")
    v.armed = False
    command(conn, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    assert ack(bench, conn, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN).result == M.MAV_RESULT_ACCEPTED
    assert v.called("reboot") == [("reboot",)]
    command(conn, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 2)
    assert (ack(bench, conn, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN).result
            == M.MAV_RESULT_UNSUPPORTED)


def test_commands_for_another_system_or_component_are_ignored(bench):
    conn = bench.tcp_client()
    command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(2, 1))
    command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(1, 154))
    assert ack(bench, conn, M.MAV_CMD_COMPONENT_ARM_DISARM) is None
    assert not bench.vehicle.armed
    command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(0, 0))
    assert ack(bench, conn, M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED


def test_available_modes_via_the_all_dialect(bench):
    conn = bench.tcp_client(dialect="all")
    command(conn, M.MAV_CMD_REQUEST_MESSAGE, 435, 0)
    assert ack(bench, conn, M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    modes = [m for m in bench.collect(conn, 0.05) if m.get_type() == "AVAILABLE_MODES"]
    assert [(m.mode_index, m.custom_mode, m.mode_name) for m in modes] == [
        (1, 0, "STABILIZE"), (2, 2, "ALT_HOLD"), (3, 9, "LAND"), (4, 17, "BRAKE"),
        (5, 40, "ROLLING")]
    assert all(m.number_modes == 5 for m in modes)
    std = {m.mode_name: m.standard_mode for m in modes}
    assert std["ALT_HOLD"] == 4 and std["LAND"] == 7 and std["ROLLING"] == 0
    command(conn, M.MAV_CMD_REQUEST_MESSAGE, 435, 5)
    ack(bench, conn, M.MAV_CMD_REQUEST_MESSAGE)
    one = [m for m in bench.collect(conn, 0.05) if m.get_type() == "AVAILABLE_MODES"]
    assert [(m.mode_index, m.mode_name) for m in one] == [(5, "ROLLING")]
    command(conn, M.MAV_CMD_REQUEST_MESSAGE, 435, 6)
    assert ack(bench, conn, M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_FAILED
    command(conn, M.MAV_CMD_REQUEST_MESSAGE, 436)
    ack(bench, conn, M.MAV_CMD_REQUEST_MESSAGE)
    assert bench.wait(conn, "CURRENT_MODE", max_steps=2).custom_mode == 0


def test_available_modes_monitor_seq_changes_only_with_the_set(bench):
    conn = bench.tcp_client(dialect="all")
    monitors = [m for m in bench.collect(conn, 10.0) if m.get_type() == "AVAILABLE_MODES_MONITOR"]
    assert len(monitors) == 3 and len({m.seq for m in monitors}) == 1
    bench.vehicle.mode_number = 40  # a mode change is not a change of the set
    seq = monitors[0].seq
    assert bench.wait(conn, "AVAILABLE_MODES_MONITOR").seq == seq
    del bench.vehicle.modes[17]  # announced at once
    assert bench.wait(conn, "AVAILABLE_MODES_MONITOR", max_steps=1).seq != seq


def test_ardupilotmega_client_sees_standard_modes_as_unknown_only(bench):
    conn = bench.tcp_client()
    bench.vehicle.mode_number = 40
    msgs = bench.collect(conn, 4.0)
    assert {"UNKNOWN_436", "UNKNOWN_437"} <= {m.get_type() for m in msgs}


def test_rc_override_semantics_reach_the_vehicle(bench):
    conn = bench.tcp_client()
    v = bench.vehicle
    # ch1 1600, ch2 released (0), ch3 ignored (UINT16_MAX), ch4..8 1500;
    # ch9 ignored (0), ch10 released (UINT16_MAX-1), ch11 1700, ch12..18 ignored.
    conn.mav.rc_channels_override_send(1, 1, 1600, 0, 65535, 1500, 1500, 1500, 1500, 1500,
                                       0, 65534, 1700, 65535, 0, 0, 0, 0, 0, 0)
    bench.step(2)
    (_, channels, now_us), = v.called("rc_override")
    assert channels == [1600, 0, None, 1500, 1500, 1500, 1500, 1500,
                        None, 0, 1700, None, None, None, None, None, None, None]
    assert 0 < now_us <= v.now_us
    # Only from SYSID_MYGCS, only when aimed at this vehicle.
    conn.mav.rc_channels_override_send(2, 1, *([1234] * 8))
    other = Bench(vehicle=v)
    try:
        intruder = other.tcp_client(source_system=42)
        intruder.mav.rc_channels_override_send(1, 1, *([1234] * 8))
        other.step(2)
    finally:
        other.close()
    bench.step(2)
    assert len(v.called("rc_override")) == 1
    v.params.set("SYSID_MYGCS", 42)
    conn.mav.rc_channels_override_send(1, 0, *([1234] * 8))
    bench.step(2)
    assert len(v.called("rc_override")) == 1


def test_rc_override_from_mavlink1_client_leaves_extension_channels(bench):
    from pymavlink.dialects.v10 import ardupilotmega as v1
    conn = bench.tcp_client()
    enc = v1.MAVLink(None, 255, 190)
    frame = enc.rc_channels_override_encode(1, 1, 1900, 65535, 1000, 0, 65535, 65535, 65535,
                                            65535).pack(enc)
    assert frame[0] == 0xFE
    conn.write(frame)
    bench.step(2)
    (_, channels, _), = bench.vehicle.called("rc_override")
    assert channels == [1900, None, 1000, 0] + [None] * 14


def test_manual_control_and_gcs_presence(bench):
    conn = bench.tcp_client()
    v = bench.vehicle
    conn.mav.manual_control_send(1, 100, -200, 750, 1000, 0)
    bench.step(2)
    (_, x, y, z, r, _), = v.called("manual_control")
    assert (x, y, z, r) == (100, -200, 750, 1000)
    conn.mav.manual_control_send(3, 1, 1, 1, 1, 0)
    bench.step(2)
    assert len(v.called("manual_control")) == 1
    # Every message from SYSID_MYGCS counts as the ground station being there.
    seen = len(v.called("gcs_heartbeat"))
    assert seen >= 2
    conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    bench.step(1)
    assert len(v.called("gcs_heartbeat")) == seen + 1
    # A GCS heartbeat from another id (MAVSDK uses 245) counts; other vehicles do not.
    other = Bench(vehicle=v)
    try:
        mavsdk_like = other.tcp_client(source_system=245)
        mavsdk_like.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        mavsdk_like.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                       0, 0, 0)
        other.step(2)
        drain(mavsdk_like)
    finally:
        other.close()
    assert len(v.called("gcs_heartbeat")) == seen + 2


@pytest.mark.parametrize("mission_type", [M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE,
                                          M.MAV_MISSION_TYPE_RALLY])
def test_mission_download_is_empty_and_uploads_are_refused(bench, mission_type):
    # What a ground station asks on connecting: the lists are empty, so the transfer ends at once.
    conn = bench.tcp_client()
    conn.mav.mission_request_list_send(1, 1, mission_type)
    count = bench.wait(conn, "MISSION_COUNT")
    assert (count.count, count.mission_type, count.target_system) == (0, mission_type, 255)
    conn.mav.mission_count_send(1, 1, 3, mission_type)
    refused = bench.wait(conn, "MISSION_ACK")
    assert (refused.type, refused.mission_type) == (M.MAV_MISSION_UNSUPPORTED, mission_type)
    conn.mav.mission_clear_all_send(1, 1, mission_type)
    assert bench.wait(conn, "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
