"""Malformed input is dropped and counted; MAVLink 1 ground stations work."""

from __future__ import annotations

import socket

from gcs_harness import Bench, FakeVehicle, drain
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.gcs import GCS

M = mavlink
GCS_ENC = M.MAVLink(None, 255, 190)


def frame_v2(msg_id: int, payload: bytes, crc_extra: int | None = None, seq: int = 0) -> bytes:
    """A MAVLink 2 frame built by hand, so tests can also build broken ones."""
    if crc_extra is None:
        crc_extra = M.mavlink_map[msg_id].crc_extra
    header = bytes([0xFD, len(payload), 0, 0, seq, 255, 190]) + msg_id.to_bytes(3, "little")
    crc = M.x25crc(header[1:] + payload + bytes([crc_extra])).crc
    return header + payload + crc.to_bytes(2, "little")


def good_frame(name: str = "WENC_CPR") -> bytes:
    return M.MAVLink_param_request_read_message(1, 1, name.encode(), -1).pack(GCS_ENC)


class LoopPort:
    """A SerialPort in memory: what the test feeds in, what the GCS wrote."""

    def __init__(self) -> None:
        self.rx = bytearray()
        self.tx = bytearray()

    def read(self) -> bytes:
        data = bytes(self.rx)
        self.rx.clear()
        return data

    def write(self, data: bytes) -> int:
        self.tx += data
        return len(data)


def replies(port: LoopPort) -> list:
    mav = M.MAVLink(None)
    mav.robust_parsing = True
    msgs = mav.parse_buffer(bytes(port.tx)) or []
    port.tx.clear()
    assert not [m for m in msgs if m.get_type() == "BAD_DATA"]
    return msgs


def run(gcs: GCS, vehicle: FakeVehicle, steps: int = 1) -> None:
    for _ in range(steps):
        vehicle.now_us += 20_000
        gcs.update()


def param_replies(port: LoopPort) -> list[str]:
    return [m.param_id for m in replies(port) if m.get_type() == "PARAM_VALUE"]


def test_malformed_corpus_is_counted_by_reason_and_the_channel_survives():
    v = FakeVehicle()
    port = LoopPort()
    gcs = GCS(v, [port])
    good = good_frame()
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = frame_v2(4242, b"\x01\x02\x03", crc_extra=0)
    bad_flags = bytearray(good)
    bad_flags[2] = 0x40  # an incompatibility flag nobody defined
    corpus = [
        (b"hello, vehicle! \x00\x01\x02", "garbage"),
        (bytes(bad_crc), "bad_crc"),
        (good[:9], "truncated"),          # cut short, the next frame follows at once
        (unknown, "unknown_id"),
        (bytes(bad_flags), "bad_crc"),
    ]
    for junk, reason in corpus:
        before = dict(gcs.stats[0].dropped)
        port.rx += junk + good
        run(gcs, v)
        assert param_replies(port) == ["WENC_CPR"], reason
        after = gcs.stats[0].dropped
        assert {k: after[k] - before[k] for k in after} == {
            k: int(k == reason) for k in after}, reason
    assert gcs.stats[0].rx_frames == len(corpus)


def test_a_frame_split_byte_by_byte_still_decodes():
    v = FakeVehicle()
    port = LoopPort()
    gcs = GCS(v, [port])
    data = good_frame("FLTMODE1") + good_frame("GRND_SPD_P")
    names = []
    for b in data:
        port.rx.append(b)
        run(gcs, v)
        names += param_replies(port)
    assert names == ["FLTMODE1", "GRND_SPD_P"]
    assert sum(gcs.stats[0].dropped.values()) == 0


# Every message type the GCS handles, with any payload bytes at all.
HANDLED = [M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
           M.MAVLINK_MSG_ID_PARAM_REQUEST_READ, M.MAVLINK_MSG_ID_PARAM_SET,
           M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM, M.MAVLINK_MSG_ID_SET_MODE,
           M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT,
           M.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE, M.MAVLINK_MSG_ID_MANUAL_CONTROL,
           M.MAVLINK_MSG_ID_TIMESYNC]


@st.composite
def handled_frames(draw):
    msg_id = draw(st.sampled_from(HANDLED))
    size = M.mavlink_map[msg_id].unpacker.size
    payload = draw(st.binary(min_size=size, max_size=size))
    return frame_v2(msg_id, payload)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frames=st.lists(st.one_of(handled_frames(), st.binary(max_size=40)), max_size=6))
def test_any_handled_message_with_any_field_values_never_breaks_the_channel(frames):
    v = FakeVehicle()
    port = LoopPort()
    gcs = GCS(v, [port])
    port.rx += b"".join(frames)
    run(gcs, v)
    replies(port)
    # Whatever came before, a request aimed at "all" (0, 0) is still answered.
    port.rx += b"\x00" * 300 + M.MAVLink_param_request_read_message(
        0, 0, b"WENC_CPR", -1).pack(GCS_ENC)
    run(gcs, v, 2)
    assert "WENC_CPR" in param_replies(port)


def test_mavlink1_ground_station_is_understood():
    b = Bench()
    try:
        port = b.endpoints[0].url.rsplit(":", 1)[1]
        sock = socket.create_connection(("127.0.0.1", int(port)))
        enc = mavlink1.MAVLink(None, 255, 190)
        sock.sendall(enc.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0,
                                          3).pack(enc))
        sock.sendall(enc.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0,
                                             0, 0, 0, 0).pack(enc))
        sock.sendall(enc.param_request_read_encode(1, 1, b"FLTMODE1", -1).pack(enc))
        b.step(3)
        sock.setblocking(False)
        data = sock.recv(65536)
        sock.close()
        mav = M.MAVLink(None)
        mav.robust_parsing = True
        msgs = mav.parse_buffer(data)
        types = {m.get_type() for m in msgs}
        assert {"COMMAND_ACK", "PARAM_VALUE", "HEARTBEAT"} <= types
        assert b.vehicle.armed and b.vehicle.called("gcs_heartbeat")
        assert sum(b.gcs.stats[0].dropped.values()) == 0
    finally:
        b.close()


def test_two_tcp_clients_interleaving_partial_frames():
    b = Bench()
    try:
        port = int(b.endpoints[0].url.rsplit(":", 1)[1])
        one = socket.create_connection(("127.0.0.1", port))
        two = socket.create_connection(("127.0.0.1", port))
        f1, f2 = good_frame("FLTMODE1"), good_frame("GRND_SPD_P")
        listener = b.tcp_client()
        for a, c in ((f1[:7], f2[:5]), (f1[7:20], f2[5:11]), (f1[20:], f2[11:])):
            one.sendall(a)
            two.sendall(c)
            b.step()
        got = [m.param_id for m in b.collect(listener, 0.1) if m.get_type() == "PARAM_VALUE"]
        assert sorted(got) == ["FLTMODE1", "GRND_SPD_P"]
        assert sum(b.gcs.stats[0].dropped.values()) == 0
        one.close()
        two.close()
    finally:
        b.close()


def test_ground_station_gone_and_back_keeps_the_channel():
    b = Bench()
    try:
        first = b.tcp_client()
        assert b.wait(first, "HEARTBEAT") is not None
        first.close()
        b.step(60)
        again = b.tcp_client()
        again.mav.param_request_read_send(1, 1, b"FLTMODE1", -1)
        assert b.wait(again, "PARAM_VALUE") is not None
        assert b.endpoints[0].client_count == 1
        drain(again)
    finally:
        b.close()


def test_pymavlink_udp_listener_sees_telemetry_unasked():
    """A plain udpin listener (MAVProxy's default) gets heartbeats and streams."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
    b = Bench(urls=(f"udpout:127.0.0.1:{port}",))
    try:
        b.clients.append(listener)
        assert b.wait(listener, "HEARTBEAT") is not None
        assert b.wait(listener, "ATTITUDE") is not None
    finally:
        b.close()
