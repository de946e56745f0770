"""Fuzzing the XBee API frame parser in API mode 1 and 2.

Streams of valid frames (what a host sends: transmit requests, AT
commands, with any frame data), damaged ones (bit flips, truncation, a
changed length, splicing) and raw bytes (arbitrary, or floods of
delimiters and escapes) are fed in random chunks at random times. Whatever
the stream: nothing raises; in API mode 2, where a raw 0x7E only ever
starts a frame, every frame not damaged comes out exactly once and in
order; in API mode 1 too, unless a damaged frame happens to pass its
checksum (one in 256) and swallow what follows; the drop counters account
for the bytes outside the frames; the work (searches of the buffer) is
linear in the bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

from hypothesis import assume, given
from hypothesis import strategies as st

from sitl.radio.api_frames import (
    AT_COMMAND,
    AT_COMMAND_QUEUE,
    MAX_FRAME_DATA,
    START,
    TRANSMIT_REQUEST,
    TX_REQUEST_16,
    TX_REQUEST_64,
    FrameParser,
    encode_frame,
)
from tests.fuzz_support import corpus, fuzz_settings, recorded

#: Buffer searches allowed per input byte and per chunk.
FINDS_PER_BYTE = 4
FINDS_PER_CHUNK = 4


class _CountingBuffer(bytearray):
    """The parser's raw buffer, counting its searches (the parser's unit of work)."""

    finds = 0

    def find(self, *args, **kwargs):  # type: ignore[no-untyped-def, override]
        _CountingBuffer.finds += 1
        return super().find(*args, **kwargs)


frame_data = st.builds(
    lambda t, body: bytes([t]) + body,
    st.sampled_from([TX_REQUEST_64, TX_REQUEST_16, AT_COMMAND, AT_COMMAND_QUEUE, TRANSMIT_REQUEST, 0x7E, 0x7D]),
    st.one_of(st.binary(max_size=40), st.binary(min_size=MAX_FRAME_DATA - 1, max_size=MAX_FRAME_DATA - 1),
              st.binary(max_size=MAX_FRAME_DATA - 1)),
)


@st.composite
def damaged(draw: st.DrawFn, escaped: bool) -> bytes:
    frame = bytearray(encode_frame(draw(frame_data), escaped))
    kind = draw(st.sampled_from(["flip", "truncate", "length", "splice"]))
    if kind == "flip":
        pos = draw(st.integers(1, len(frame) - 1))
        frame[pos] ^= 1 << draw(st.integers(0, 7))
    elif kind == "truncate":
        frame = frame[:draw(st.integers(1, len(frame) - 1))]
    elif kind == "length":
        frame[1:3] = draw(st.integers(0, 0xFFFF)).to_bytes(2, "big")
    else:
        other = encode_frame(draw(frame_data), escaped)
        frame = frame[:draw(st.integers(1, len(frame) - 1))] + other[draw(st.integers(1, len(other) - 1)):]
    return bytes(frame)


raw_bytes = st.one_of(
    st.binary(max_size=300),
    st.builds(lambda p, n: p * n, st.sampled_from([b"\x7e", b"\x7d", b"\x7e\x00", b"\x7e\xff\xff", b"\x7d\x5e"]),
              st.integers(1, 400)),
)


def segments(escaped: bool) -> st.SearchStrategy[list[tuple[bool, bytes]]]:
    return st.lists(st.one_of(
        st.tuples(st.just(True), st.builds(encode_frame, frame_data, st.just(escaped))),
        st.tuples(st.just(False), damaged(escaped)),
        st.tuples(st.just(False), raw_bytes),
    ), max_size=10)


@dataclass
class Stream:
    data: bytes
    intact: list[bytes]   # frame data of the frames not damaged, in order
    bad_bytes: int


def make_stream(segs: list[tuple[bool, bytes]], escaped: bool) -> Stream:
    """The stream of `segs`, then a valid frame (which ends any frame still open, in API 2)."""
    last = bytes([AT_COMMAND, 1]) + b"VR"
    segs = [*segs, (True, encode_frame(last, escaped))]
    intact = [FrameParser(escaped).feed(s)[0] for ok, s in segs if ok]
    data = b"".join(s for _, s in segs)
    return Stream(data, intact, len(data) - sum(len(s) for ok, s in segs if ok))


def no_chance_frame(segs: list[tuple[bool, bytes]], escaped: bool) -> bool:
    """No run of damaged or raw segments holds a valid frame of its own."""
    runs, run = [], b""
    for ok, s in segs:
        if ok:
            runs.append(run)
            run = b""
        else:
            run += s
    runs.append(run)
    return not any(FrameParser(escaped).feed(r + bytes([START])) for r in runs)


def check(stream: Stream, escaped: bool, sizes: list[int], gaps: list[bool], exact: bool = True) -> None:
    parser = FrameParser(escaped)
    parser._buf = _CountingBuffer()
    _CountingBuffer.finds = 0
    out: list[bytes] = []
    now_s, i, k = 0.0, 0, 0
    while i < len(stream.data):
        size = sizes[k % len(sizes)]
        if gaps[k % len(gaps)]:  # a silence: the frame in progress is dropped
            now_s += 2 * parser.gap_s
            out += parser.expire(now_s)
        now_s += 0.001
        out += parser.feed(stream.data[i:i + size], now_s)
        i += size
        k += 1
    # The end of the stream: a silence (in API 1 the only way to know a frame
    # was cut), each poll after it dropping the frame in progress.
    now_s += 2 * parser.gap_s
    for _ in range(stream.data.count(START) + 1):
        out += parser.expire(now_s)
    assert not parser.in_frame
    assert _CountingBuffer.finds <= FINDS_PER_BYTE * len(stream.data) + FINDS_PER_CHUNK * 2 * k
    assert parser.frames_ok == len(out)
    drops = parser.drops
    # API 1 only: a damaged frame that passes its checksum by chance.
    extras = [f for f in out if f not in stream.intact]
    if exact and not any(gaps):
        if escaped:
            assert out == stream.intact
        else:
            it = iter(out)
            assert extras or all(f in it for f in stream.intact)
    if exact and stream.bad_bytes == 0 and not any(gaps):
        assert not any(drops.values()), drops
    elif stream.bad_bytes:
        if exact:
            assert sum(drops.values()) >= 1 or (extras and not escaped), drops
        if escaped or not extras:  # a chance frame leaves the rest of what it took as garbage
            assert drops["garbage"] <= stream.bad_bytes
        frame_drops = sum(drops.values()) - drops["garbage"]
        assert frame_drops <= stream.data.count(START) + k, drops


@fuzz_settings(800)
@given(data=st.data(), escaped=st.booleans(), sizes=st.lists(st.integers(1, 700), min_size=1, max_size=6))
def test_valid_frames_come_out_once_whatever_surrounds_them(data, escaped, sizes):
    segs = data.draw(segments(escaped))
    assume(no_chance_frame(segs, escaped))
    stream = make_stream(segs, escaped)
    with recorded(f"xbee_api{2 if escaped else 1}", "frames", stream.data):
        check(stream, escaped, sizes, [False])


@fuzz_settings(500)
@given(raw=st.binary(max_size=3000), escaped=st.booleans(),
       sizes=st.lists(st.integers(1, 700), min_size=1, max_size=6),
       gaps=st.lists(st.booleans(), min_size=1, max_size=6))
def test_any_bytes_at_any_times(raw, escaped, sizes, gaps):
    stream = Stream(raw, [], len(raw))
    with recorded(f"xbee_api{2 if escaped else 1}", "any_bytes", raw):
        check(stream, escaped, sizes, gaps, exact=False)


def test_corpus_replays_cleanly():
    """Every corpus input, whole, byte by byte and in odd chunks, with and without silences."""
    for mode in (1, 2):
        for path in corpus(f"xbee_api{mode}"):
            raw = path.read_bytes()
            for sizes in ([max(1, len(raw))], [1], [7, 300]):
                for gaps in ([False], [False, True]):
                    check(Stream(raw, [], len(raw)), mode == 2, sizes, gaps, exact=False)
