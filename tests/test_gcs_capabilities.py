"""AUTOPILOT_VERSION's capabilities: each advertised bit is exercised, none is advertised
without the handler that implements it."""

from __future__ import annotations

import pytest
from gcs_harness import Bench
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.gcs import ftp
from hytaq_fw.gcs.ftp import HEADER
from hytaq_fw.gcs.gcs import CAPABILITY_HANDLERS

M = mavlink


def autopilot_version(bench, conn):
    conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0)
    msg = bench.wait(conn, "AUTOPILOT_VERSION", max_steps=20)
    assert msg is not None
    return msg


def check_mavlink2(bench, conn) -> None:
    msg = autopilot_version(bench, conn)
    assert msg.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2


def check_param_float(bench, conn) -> None:
    conn.mav.param_set_send(1, 1, b"GRND_SPD_P", 0.35, M.MAV_PARAM_TYPE_REAL32)
    msg = bench.wait(conn, "PARAM_VALUE", lambda m: m.param_id == "GRND_SPD_P", max_steps=20)
    assert msg.param_type == M.MAV_PARAM_TYPE_REAL32 and msg.param_value == pytest.approx(0.35)


def check_param_c_cast(bench, conn) -> None:
    conn.mav.param_request_read_send(1, 1, b"WENC_CPR", -1)
    msg = bench.wait(conn, "PARAM_VALUE", lambda m: m.param_id == "WENC_CPR", max_steps=20)
    assert msg.param_type == M.MAV_PARAM_TYPE_INT32 and msg.param_value == 4096.0


def check_command_int(bench, conn) -> None:
    conn.mav.command_int_send(1, 1, 0, M.MAV_CMD_REQUEST_MESSAGE, 0, 0,
                              M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    ack = bench.wait(conn, "COMMAND_ACK", lambda m: m.command == M.MAV_CMD_REQUEST_MESSAGE, max_steps=20)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert bench.wait(conn, "AUTOPILOT_VERSION", max_steps=20) is not None


def check_ftp(bench, conn) -> None:
    header = HEADER.pack(7, 0, ftp.OP_LIST_DIRECTORY, 1, 0, 0, 0, 0)
    conn.mav.file_transfer_protocol_send(0, 1, 1, list((header + b"/").ljust(251, b"\0")))
    msg = bench.wait(conn, "FILE_TRANSFER_PROTOCOL", max_steps=20)
    seq, _, opcode, size, req_opcode, *_ = HEADER.unpack_from(bytes(msg.payload))
    assert (seq, opcode, req_opcode) == (8, ftp.OP_ACK, ftp.OP_LIST_DIRECTORY)
    assert b"Dlogs\0" in bytes(msg.payload[12:12 + size])


CHECKS = {
    M.MAV_PROTOCOL_CAPABILITY_MAVLINK2: check_mavlink2,
    M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT: check_param_float,
    M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST: check_param_c_cast,
    M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT: check_command_int,
    M.MAV_PROTOCOL_CAPABILITY_FTP: check_ftp,
}


def bits(mask: int) -> set[int]:
    return {1 << i for i in range(64) if mask >> i & 1}


@pytest.fixture
def bench(tmp_path):
    (tmp_path / "logs").mkdir()
    b = Bench(state_dir=tmp_path)
    yield b
    b.close()


def test_every_advertised_capability_works(bench):
    conn = bench.tcp_client()
    advertised = bits(autopilot_version(bench, conn).capabilities)
    assert advertised == set(CHECKS)  # a new capability needs its check here
    for bit in sorted(advertised):
        CHECKS[bit](bench, conn)


def test_what_is_not_implemented_is_not_advertised(bench):
    caps = autopilot_version(bench, bench.tcp_client()).capabilities
    for bit in (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT,
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
                M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET, M.MAV_PROTOCOL_CAPABILITY_TERRAIN,
                M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 << 1):
        assert not caps & bit
    # their messages have no handler, so nothing answers them
    for msg_id in (M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
                   M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT):
        assert msg_id not in bench.gcs._handlers


def test_capabilities_follow_the_handlers(bench, tmp_path):
    assert bench.gcs.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP
    no_files = Bench()  # a board without a filesystem: no FTP handler, no FTP bit
    try:
        assert not no_files.gcs.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP
        assert bench.gcs.capabilities & ~no_files.gcs.capabilities == M.MAV_PROTOCOL_CAPABILITY_FTP
    finally:
        no_files.close()
    # a handler registered for a capability's message turns its bit on
    bench.gcs._handlers[M.MAVLINK_MSG_ID_MISSION_ITEM_INT] = lambda ch, msg, now_us: None
    assert bench.gcs.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert set(CAPABILITY_HANDLERS) >= set(CHECKS) - {M.MAV_PROTOCOL_CAPABILITY_MAVLINK2}
