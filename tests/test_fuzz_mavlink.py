"""Fuzzing the MAVLink input: the firmware's FrameParser and the endpoints' reassembly.

A stream is a list of segments: valid frames (pymavlink-encoded, MAVLink 1
and 2), frames damaged by a bit flip, truncation, a changed length byte or
splicing with another frame, and raw bytes (arbitrary, or the issue's flood
patterns); it is fed in random chunks. Whatever the stream: nothing raises,
every frame not damaged is decoded exactly once and in order, the drop
counters account for the bytes that are not (at least one drop if there are
any, never more drops than such bytes), and the work (calls of the framing
functions) is linear in the bytes plus a bounded amount per chunk. The
endpoints are also driven through real sockets on 127.0.0.1.
"""

from __future__ import annotations

import select
import socket
import time
from dataclasses import dataclass
from itertools import accumulate

from hypothesis import assume, given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

import hytaq_fw.gcs.channel as channel_module
import hytaq_fw.mavlink_framing as framing
from hytaq_fw.gcs.channel import DROP_REASONS, FrameParser
from hytaq_fw.mavlink_framing import MAX_FRAME_BYTES, first_message
from sitl.endpoints import FrameReassembler, TcpServerEndpoint, UdpInEndpoint
from tests.fuzz_support import corpus, counted_calls, fuzz_settings, recorded

_WORK_FUNCTIONS = ["next_marker", "frame_length", "header_length", "header_problem",
                   "checksum_ok", "first_message", "frame_problem"]
#: Framing calls allowed per input byte, and per chunk (a held frame is
#: looked at again when more bytes arrive: at most a frame's worth of calls).
WORK_PER_BYTE = 8
WORK_PER_CHUNK = 4 * MAX_FRAME_BYTES


def _messages(seq: int) -> list[mavlink.MAVLink_message]:
    """One of each message the vehicle streams or a ground station sends."""
    m = mavlink
    return [
        m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        m.MAVLink_attitude_message(seq, 0.1, -0.2, 3.0, 0.01, 0.02, 0.03),
        m.MAVLink_global_position_int_message(seq, 418349000, -876270000, 180000, 1000, 1, 2, 3, 9000),
        m.MAVLink_sys_status_message(1, 1, 1, 500, 11100, 120, 90, 0, 0, 0, 0, 0, 0),
        m.MAVLink_vfr_hud_message(1.5, 1.4, 90, 50, 2.0, 0.1),
        m.MAVLink_rc_channels_message(seq, 8, *([1500] * 18), 255),
        m.MAVLink_param_value_message(b"SIM_SPEEDUP", 1.0, 9, 300, seq % 300),
        m.MAVLink_param_request_read_message(1, 1, b"SYSID_THISMAV", -1),
        m.MAVLink_param_set_message(1, 1, b"SR0_EXTRA1", 4.0, 9),
        m.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        m.MAVLink_rc_channels_override_message(1, 1, *([1500] * 8), *([0] * 10)),
        m.MAVLink_statustext_message(6, b"fuzz " + bytes([65 + seq % 26]) * (seq % 40)),
        m.MAVLink_request_data_stream_message(1, 1, 0, 4, 1),
    ]


def encode(index: int, seq: int, v1: bool) -> bytes:
    mav = mavlink.MAVLink(None, 255, 190)
    mav.seq = seq % 256
    msg = _messages(seq)[index % len(_messages(0))]
    return bytes(msg.pack(mav, force_mavlink1=v1))


FLOODS = [b"\xfe", b"\xfd", b"\xfd\xff\x00", b"\xfe\xff", b"\xfd\x01\x00\x00\x00\x01\x01\x00\x00\x00"]

valid_frame = st.builds(encode, st.integers(0, 12), st.integers(0, 1000), st.booleans())


@st.composite
def damaged_frame(draw: st.DrawFn) -> bytes:
    """A valid frame with one kind of damage (it is then no message)."""
    frame = bytearray(draw(valid_frame))
    kind = draw(st.sampled_from(["flip", "truncate", "length", "splice"]))
    if kind == "flip":
        pos = draw(st.integers(0, len(frame) - 1))
        frame[pos] ^= 1 << draw(st.integers(0, 7))
    elif kind == "truncate":
        frame = frame[:draw(st.integers(1, len(frame) - 1))]
    elif kind == "length":
        frame[1] = draw(st.integers(0, 255).filter(lambda n: n != frame[1]))
    else:
        other = draw(valid_frame)
        frame = frame[:draw(st.integers(1, len(frame) - 1))] + other[draw(st.integers(1, len(other) - 1)):]
    return bytes(frame)


raw_bytes = st.one_of(
    st.binary(max_size=300),
    st.builds(lambda p, n: p * n, st.sampled_from(FLOODS), st.integers(1, 400)),
)
segment = st.one_of(
    st.tuples(st.just(True), valid_frame),
    st.tuples(st.just(False), damaged_frame()),
    st.tuples(st.just(False), raw_bytes),
)
chunk_sizes = st.lists(st.integers(1, 700), min_size=1, max_size=8)


@dataclass
class Stream:
    data: bytes
    intact: list[bytes]   # the frames not damaged, in order
    bad_bytes: int        # the bytes outside them
    spans: list[tuple[int, int]]  # where the intact frames lie in `data`


def make_stream(segments: list[tuple[bool, bytes]]) -> Stream:
    """The stream of `segments` ending with an intact HEARTBEAT (so nothing is left held)."""
    segments = [*segments, (True, encode(0, 7, False))]
    data = b"".join(s for _, s in segments)
    intact = [s for ok, s in segments if ok]
    spans, at = [], 0
    for ok, s in segments:
        if ok:
            spans.append((at, at + len(s)))
        at += len(s)
    return Stream(data, intact, len(data) - sum(map(len, intact)), spans)


def raw_stream(data: bytes) -> Stream:
    """`data` and a HEARTBEAT, its messages found where a parser finds them (the first
    valid frame from each point on)."""
    data += encode(0, 7, False)
    spans, i = [], first_message(data)
    while i >= 0:
        spans.append((i, i + framing.frame_length(data, i)))
        i = first_message(data, spans[-1][1])
    intact = [data[a:b] for a, b in spans]
    return Stream(data, intact, len(data) - sum(map(len, intact)), spans)


def chunks_of(data: bytes, sizes: list[int]) -> list[bytes]:
    out, i, k = [], 0, 0
    while i < len(data):
        out.append(data[i:i + sizes[k % len(sizes)]])
        i += sizes[k % len(sizes)]
        k += 1
    return out


def no_chance_message(segments: list[tuple[bool, bytes]]) -> bool:
    """No damaged or raw segment happens to hold a whole valid message of its own."""
    return all(ok or first_message(s) < 0 for ok, s in segments)


def check_parser(stream: Stream, chunks: list[bytes]) -> dict[str, int]:
    """Feed `chunks` to a FrameParser and check the invariants; returns its drop counters."""
    dropped = dict.fromkeys(DROP_REASONS, 0)
    parser = FrameParser(mavlink.MAVLink(None, 1, 1), dropped)
    decoded: list[bytes] = []
    with counted_calls([channel_module, framing], _WORK_FUNCTIONS) as calls:
        for chunk in chunks:
            decoded += [bytes(m.get_msgbuf()) for m in parser.feed(chunk)]
    work = sum(calls.values())
    assert work <= WORK_PER_BYTE * len(stream.data) + WORK_PER_CHUNK * len(chunks), calls
    assert decoded == stream.intact
    drops = sum(dropped.values())
    if stream.bad_bytes == 0:
        assert drops == 0, dropped
    else:
        assert 1 <= drops <= stream.bad_bytes, (dropped, stream.bad_bytes)
    return dropped


@fuzz_settings(1000)
@given(segments=st.lists(segment, max_size=12), sizes=chunk_sizes)
def test_frame_parser_decodes_every_intact_frame_once(segments, sizes):
    assume(no_chance_message(segments))
    stream = make_stream(segments)
    with recorded("mavlink", "frame_parser", stream.data):
        check_parser(stream, chunks_of(stream.data, sizes))


@fuzz_settings(500)
@given(data=st.binary(max_size=3000), sizes=chunk_sizes)
def test_frame_parser_takes_any_bytes(data, sizes):
    with recorded("mavlink", "any_bytes", data):
        stream = raw_stream(data)
        check_parser(stream, chunks_of(stream.data, sizes))
        check_reassembly(stream, chunks_of(stream.data, sizes))


def check_reassembly(stream: Stream, chunks: list[bytes]) -> None:
    """What the endpoint passes on for `chunks`: nothing altered, nothing left held,
    no message split between two pieces (another source's bytes may come between
    them), linear work, and then decoded as the stream itself is."""
    framer = FrameReassembler()
    with counted_calls([framing], _WORK_FUNCTIONS) as calls:
        passed = [framer.feed(c) for c in chunks]
    assert sum(calls.values()) <= WORK_PER_BYTE * len(stream.data) + WORK_PER_CHUNK * len(chunks)
    assert b"".join(passed) == stream.data and framer.idle
    passed = [p for p in passed if p]
    ends = set(accumulate(map(len, passed)))
    assert not any(a < end < b for a, b in stream.spans for end in ends), (passed, stream.spans)
    check_parser(stream, passed)


@fuzz_settings(800)
@given(segments=st.lists(segment, max_size=12), sizes=chunk_sizes)
def test_reassembly_passes_every_frame_on_whole(segments, sizes):
    assume(no_chance_message(segments))
    stream = make_stream(segments)
    with recorded("mavlink", "reassembly", stream.data):
        check_reassembly(stream, chunks_of(stream.data, sizes))


def _read_until(endpoint: TcpServerEndpoint | UdpInEndpoint, want: int) -> bytes:
    """Read `endpoint` until `want` bytes came through (a wall-clock guard for the kernel)."""
    got = bytearray()
    deadline = time.monotonic() + 5.0
    while len(got) < want and time.monotonic() < deadline:
        got += endpoint.read()
    return bytes(got)


@fuzz_settings(100)
@given(segments=st.lists(segment, max_size=8), sizes=chunk_sizes)
def test_tcp_endpoint_over_loopback(segments, sizes):
    assume(no_chance_message(segments))
    stream = make_stream(segments)
    with recorded("mavlink", "tcp", stream.data):
        server = TcpServerEndpoint("tcp", "127.0.0.1", 0)
        client = socket.create_connection(("127.0.0.1", int(server.url.rsplit(":", 1)[1])))
        try:
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            passed = []
            for chunk in chunks_of(stream.data, sizes):
                client.sendall(chunk)
                passed.append(server.read())
            passed.append(_read_until(server, len(stream.data) - sum(map(len, passed))))
            assert b"".join(passed) == stream.data
            check_parser(stream, [p for p in passed if p])
        finally:
            client.close()
            server.close()


def _drain_udp(endpoint: UdpInEndpoint) -> bytes:
    """Read `endpoint` until the datagrams sent so far are all taken from the kernel."""
    sock = endpoint._sock
    got = bytearray()
    select.select([sock], [], [], 1.0)  # a wall-clock guard: loopback delivers at once
    while select.select([sock], [], [], 0.0)[0]:
        got += endpoint.read()
    return bytes(got)


@fuzz_settings(100)
@given(segments=st.lists(segment, max_size=8), sizes=chunk_sizes)
def test_udp_endpoint_over_loopback(segments, sizes):
    """Datagrams are the chunks; the peer is set only once a valid message came."""
    assume(no_chance_message(segments))
    stream = make_stream(segments)
    with recorded("mavlink", "udp", stream.data):
        server = UdpInEndpoint("udpin", "127.0.0.1", 0)
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            client.bind(("127.0.0.1", 0))
            address = ("127.0.0.1", int(server.url.rsplit(":", 1)[1]))
            body, last = stream.data[:-len(stream.intact[-1])], stream.intact[-1]
            passed = []
            for chunk in chunks_of(body, sizes):
                client.sendto(chunk, address)
                passed.append(_drain_udp(server))
            # The peer moves only on a valid message (some may span datagrams).
            assert (server.peer is not None) == (first_message(b"".join(passed)) >= 0)
            client.sendto(last, address)
            passed.append(_drain_udp(server))
            assert server.peer == client.getsockname()
            assert b"".join(passed) == stream.data
            check_parser(stream, [p for p in passed if p])
        finally:
            client.close()
            server.close()


def test_corpus_replays_cleanly():
    """Every corpus input, whole, byte by byte and in odd chunks, through the
    parser and the endpoints' reassembly."""
    for path in corpus("mavlink"):
        stream = raw_stream(path.read_bytes())
        for sizes in ([len(stream.data)], [1], [7, 300]):
            check_parser(stream, chunks_of(stream.data, sizes))
            check_reassembly(stream, chunks_of(stream.data, sizes))
