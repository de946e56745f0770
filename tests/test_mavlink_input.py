"""Hostile MAVLink input costs work linear in its bytes, and bounded work per update.

The parser's work is counted, not timed: checksum passes and the bytes they
cover (`crc_hqx` in the framing module), and pymavlink decodes.
"""

from __future__ import annotations

import random
import socket

import pytest
from gcs_harness import Bench
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.generator.mavcrc import x25crc_slow

import hytaq_fw.mavlink_framing as framing
from hytaq_fw.gcs.channel import DROP_REASONS, FrameParser
from sitl.endpoints import READ_BUDGET_BYTES

M = mavlink
GCS_ENC = M.MAVLink(None, 255, 190)
MIB = 1 << 20


def param_request(name: str = "WENC_CPR") -> bytes:
    return M.MAVLink_param_request_read_message(1, 1, name.encode(), -1).pack(GCS_ENC)


def v2_frame(msg_id: int, payload: bytes, crc_extra: int | None = None) -> bytes:
    if crc_extra is None:
        crc_extra = M.mavlink_map[msg_id].crc_extra
    header = bytes([0xFD, len(payload), 0, 0, 0, 255, 190]) + msg_id.to_bytes(3, "little")
    crc = x25crc_slow(header[1:] + payload + bytes([crc_extra])).crc
    return header + payload + crc.to_bytes(2, "little")


class Work:
    """What a parser did: checksum passes, bytes checksummed, pymavlink decodes."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.crc_calls = 0
        self.crc_bytes = 0
        self.decodes = 0
        real_crc = framing.crc_hqx

        def counting_crc(data, value):
            self.crc_calls += 1
            self.crc_bytes += len(data)
            return real_crc(data, value)

        monkeypatch.setattr(framing, "crc_hqx", counting_crc)

    def parser(self) -> tuple[FrameParser, dict[str, int]]:
        mav = M.MAVLink(None)
        real_decode = mav.decode

        def counting_decode(buf):
            self.decodes += 1
            return real_decode(buf)

        mav.decode = counting_decode
        dropped = dict.fromkeys(DROP_REASONS, 0)
        return FrameParser(mav, dropped), dropped


def feed_in_chunks(parser: FrameParser, data: bytes, chunk: int = READ_BUDGET_BYTES) -> list:
    """As the endpoints deliver it: one budget's worth per ground-station update."""
    out = []
    for i in range(0, len(data), chunk):
        out += parser.feed(data[i:i + chunk])
    return out


# ------------------------------------------------------------------ checksum and framing
@given(seed=st.integers(0, 2**32 - 1))
def test_frame_check_agrees_with_pymavlink_on_random_frames(seed):
    """Random messages of every kind, MAVLink 1 and 2, one byte spoiled or not:
    the checksum computed with crc_hqx is pymavlink's.

    One deliberate difference: a payload longer than its message's is
    refused (pymavlink cuts it), as nobody sends one.
    """
    rng = random.Random(seed)
    msg_id = rng.choice(sorted(M.mavlink_map))
    payload = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 256)))
    if rng.random() < 0.5:
        frame = bytearray(v2_frame(msg_id, payload))
    else:
        header = bytes([0xFE, len(payload), 0, 255, 190, msg_id & 0xFF])
        extra = mavlink1.mavlink_map[msg_id & 0xFF].crc_extra if (msg_id & 0xFF) in mavlink1.mavlink_map else 0
        crc = x25crc_slow(header[1:] + payload + bytes([extra])).crc
        frame = bytearray(header + payload + crc.to_bytes(2, "little"))
    if rng.random() < 0.5:  # spoil a byte after the marker, length and flags
        frame[rng.randrange(3, len(frame))] ^= 1 << rng.randrange(8)
    problem = framing.frame_problem(frame, 0)
    wire_id = frame[5] if frame[0] == 0xFE else int.from_bytes(frame[7:10], "little")
    if frame[1] > framing.MAX_PAYLOAD_BYTES.get(wire_id, 255):
        assert problem == framing.BAD_CRC
        return
    mav = M.MAVLink(None)
    try:
        msg = mav.decode(bytearray(frame))
    except M.MAVError:
        assert problem == framing.BAD_CRC
    else:
        if isinstance(msg, M.MAVLink_unknown):
            assert problem == framing.UNKNOWN_ID
        else:
            assert problem is None


def test_frame_check_on_packed_messages():
    v2 = param_request()
    enc1 = mavlink1.MAVLink(None, 255, 190)
    v1 = enc1.param_request_read_encode(1, 1, b"FLTMODE1", -1).pack(enc1)
    signer = M.MAVLink(None, 255, 190)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    signed = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(signer)
    for frame in (v1, v2, signed):
        assert framing.frame_length(frame, 0) == len(frame)
        assert framing.frame_problem(frame, 0) is None
    flipped = bytearray(v2)
    flipped[12] ^= 0x10
    assert framing.frame_problem(flipped, 0) == framing.BAD_CRC
    unknown = v2_frame(4242, b"\x01\x02", crc_extra=7)
    assert framing.frame_problem(unknown, 0) == framing.UNKNOWN_ID
    assert framing.first_message(b"junk\xfe\x01" + v2 + b"\xfd") == 6
    assert framing.first_message(b"junk\xfe\x01" + v2 + b"\xfd", 7) == -1
    assert framing.first_message(bytes(flipped) + unknown + b"\xfe" * 300) == -1


@given(data=st.data())
def test_next_marker_finds_the_first_start_marker(data):
    buf = data.draw(st.binary(max_size=60))
    start = data.draw(st.integers(0, len(buf)))
    expected = next((i for i in range(start, len(buf)) if buf[i] in (0xFD, 0xFE)), len(buf))
    assert framing.next_marker(buf, start) == expected
    assert framing.next_marker(bytearray(buf), start) == expected


# ------------------------------------------------------------------ the parser's work
def test_a_mebibyte_of_0xfe_is_checked_in_c_and_decoded_never(monkeypatch):
    work = Work(monkeypatch)
    parser, dropped = work.parser()
    tail = b"\x00" * 300 + param_request()
    msgs = feed_in_chunks(parser, b"\xfe" * MIB) + parser.feed(tail)
    fed = MIB + len(tail)
    assert [m.get_type() for m in msgs] == ["PARAM_REQUEST_READ"]
    # Every 0xFE is a candidate MAVLink 1 frame (DEBUG, 254 bytes of
    # payload) failing its checksum: one pass each, nothing decoded.
    assert work.decodes == 1
    assert work.crc_calls <= 2 * fed
    assert work.crc_bytes <= framing.MAX_FRAME_BYTES * fed
    assert dropped["bad_crc"] >= 1 and dropped["garbage"] >= 1


def hostile_streams(size: int) -> dict[str, bytes]:
    """The floods that stalled the vehicle, and a few more, of about `size` bytes."""
    rng = random.Random(size)
    absurd = v2_frame(M.MAVLINK_MSG_ID_COMMAND_LONG, bytes(rng.randrange(256) for _ in range(33)))
    good = param_request()
    cut = good[:9]
    streams = {
        "0xFE": b"\xfe" * size,
        "FD FF 00": b"\xfd\xff\x00" * (size // 3),
        "valid-CRC absurd frames": absurd * (size // len(absurd)),
        "truncated then good": (cut + good) * (size // (len(cut) + len(good))),
        "random": bytes(rng.randrange(256) for _ in range(size)),
        "markers in garbage": bytes(rng.choice((0xFD, 0xFE, 0x00, 0x41)) for _ in range(size)),
    }
    return streams


@pytest.mark.parametrize("name", list(hostile_streams(16)))
def test_parser_work_is_linear_in_the_bytes_received(monkeypatch, name):
    figures = []
    for size in (16 * 1024, 64 * 1024):
        work = Work(monkeypatch)
        parser, _ = work.parser()
        msgs = feed_in_chunks(parser, hostile_streams(size)[name])
        # Decoding only what passed the checksum: one decode per message.
        assert work.decodes == len(msgs), name
        assert work.crc_calls <= 2 * size, name
        assert work.crc_bytes <= framing.MAX_FRAME_BYTES * size, name
        figures.append((work.crc_bytes + work.crc_calls + 100 * work.decodes) / size)
    # The same work per byte at four times the size.
    assert figures[1] <= 1.1 * figures[0] + 1.0, (name, figures)


def test_3_mb_of_fd_ff_00_costs_no_decode(monkeypatch):
    """MAVLink 2 headers of an unknown message: known unknown from the header alone."""
    work = Work(monkeypatch)
    parser, dropped = work.parser()
    assert feed_in_chunks(parser, b"\xfd\xff\x00" * (MIB // 3), chunk=256 * 1024) == []
    assert work.decodes == 0 and work.crc_calls == 0
    assert dropped["unknown_id"] + dropped["garbage"] >= 1


# ------------------------------------------------------------------ bounded work per update
def test_a_flooding_tcp_client_gets_a_bounded_share_and_the_other_is_answered(monkeypatch):
    """1/4 MiB of 0xFE on one connection: every update reads at most the budget,
    the vehicle's heartbeat keeps its 1 Hz in simulated time, and a request
    on another connection is answered within a second."""
    b = Bench()
    try:
        ep = b.endpoints[0]
        reads = []
        real_read = ep.read

        def counting_read():
            data = real_read()
            reads.append(len(data))
            return data

        monkeypatch.setattr(ep, "read", counting_read)
        listener = b.tcp_client()
        port = int(ep.url.rsplit(":", 1)[1])
        flooder = socket.create_connection(("127.0.0.1", port))
        flooder.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        flooder.setblocking(False)
        flood = memoryview(b"\xfe" * (MIB // 4))
        sent = 0
        b.step()
        beats = []
        for _ in range(100):  # two simulated seconds
            try:
                sent += flooder.send(flood[sent:])
            except BlockingIOError:
                pass
            b.step()
            beats += [b.vehicle.now_us for m in b.collect(listener, 0) if m.get_type() == "HEARTBEAT"]
        listener.mav.param_request_read_send(1, 1, b"WENC_CPR", -1)
        answer = b.wait(listener, "PARAM_VALUE", max_steps=50)
        assert answer is not None and answer.param_id == "WENC_CPR"
        assert sent > 16 * READ_BUDGET_BYTES  # a real flood was waiting to be read
        assert max(reads) <= READ_BUDGET_BYTES + framing.MAX_FRAME_BYTES
        assert len(beats) >= 2
        assert sum(b.gcs.stats[0].dropped.values()) > 0
        flooder.close()
    finally:
        b.close()


@pytest.mark.parametrize("junk", [b"\xfe" * 300, b"\xfd\xff\x00" * 100, b"\xfe", b"\xfe\xff\x00\x00\x00",
                                  b"\xfe\x83" * 100, b"\xfe\xff\x00\x00\x00\x83\x00"])
def test_a_request_right_after_garbage_is_decoded_at_once(junk):
    """Garbage is not waited for: the request behind it comes out of the same
    feed, whether a header rules the garbage out (a bare 0xFE claims 262
    bytes) or a plausible one (ENCAPSULATED_DATA, 0x83) is cut short by it."""
    parser = FrameParser(M.MAVLink(None), dict.fromkeys(DROP_REASONS, 0))
    msgs = parser.feed(junk + param_request("FLTMODE1"))
    assert [m.param_id for m in msgs] == ["FLTMODE1"]


def test_one_clients_cut_frames_never_hold_up_another_clients_request():
    """After a flood of plausible frame starts on one connection (all read),
    a ground station on another connection is answered at once."""
    b = Bench()
    try:
        port = int(b.endpoints[0].url.rsplit(":", 1)[1])
        flooder = socket.create_connection(("127.0.0.1", port))
        flooder.sendall(b"\xfe\x83" * 5000)
        gcs = b.tcp_client()
        b.step(20)  # 10 kB at up to 4 kB per update: all read
        gcs.mav.param_request_read_send(1, 1, b"WENC_CPR", -1)
        assert b.wait(gcs, "PARAM_VALUE", max_steps=5) is not None
        flooder.close()
    finally:
        b.close()
