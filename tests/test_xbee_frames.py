"""API frame encoding and the resynchronising parser, checked against digi-xbee."""

import sys

import pytest
from digi.xbee.models.address import XBee16BitAddress, XBee64BitAddress
from digi.xbee.models.mode import OperatingMode
from digi.xbee.packets.base import XBeeAPIPacket
from digi.xbee.packets.common import ATCommPacket, TransmitPacket
from digi.xbee.packets.factory import build_frame
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.radio import api_frames as af


def test_digi_documented_examples():
    # AT command NJ (Digi API frame examples) and the escaped-mode example.
    assert af.encode_frame(bytes((0x08, 0x52)) + b"NJ", False) == bytes.fromhex("7E000408524E4A0D")
    assert af.encode_frame(bytes((0x23, 0x11)), True) == bytes.fromhex("7E0002237D31CB")


@pytest.mark.parametrize("escaped", [False, True])
def test_receive_frames_decode_with_digi(escaped):
    payload = bytes(range(0x70, 0x90)) + b"\x11\x13\x7d\x7e"
    raw = af.encode_frame(af.rx64_frame_data(0x0013A2007E7D1113, -40, 0, payload), escaped)
    pkt = build_frame(bytearray(XBeeAPIPacket.unescape_data(raw) if escaped else raw))
    assert pkt.x64bit_source_addr == XBee64BitAddress.from_hex_string("0013A2007E7D1113")
    assert pkt.rssi == 40 and bytes(pkt.rf_data) == payload
    raw = af.encode_frame(af.zigbee_rx_frame_data(0x0013A20040C0FFED, 0x7E11, 1, payload), escaped)
    pkt = build_frame(bytearray(XBeeAPIPacket.unescape_data(raw) if escaped else raw))
    assert pkt.x16bit_source_addr == XBee16BitAddress.from_hex_string("7E11")
    assert bytes(pkt.rf_data) == payload and pkt.receive_options == 1
    assert (raw.count(0x7E) == 1) == escaped
    assert af.rx_payload(af.zigbee_rx_frame_data(5, 0, 1, payload)) == (5, payload)


@pytest.mark.parametrize("escaped", [False, True])
def test_parser_reads_digi_frames_byte_by_byte(escaped):
    mode = OperatingMode.ESCAPED_API_MODE if escaped else OperatingMode.API_MODE
    pkts = [ATCommPacket(0x7E, "NI", op_mode=mode),
            ATCommPacket(0x11, "DL", bytearray(b"\x13\x7d\x7e\x11"), op_mode=mode),
            TransmitPacket(0x13, XBee64BitAddress.from_hex_string("0013A20040C0FFED"),
                           XBee16BitAddress.from_hex_string("FFFE"), 0, 0,
                           rf_data=bytearray(b"\x7e" * 40), op_mode=mode)]
    stream = b"".join(bytes(p.output(escaped=escaped)) for p in pkts)
    parser = af.FrameParser(escaped)
    frames = []
    for b in stream:
        frames += parser.feed(bytes((b,)))
    assert frames == [bytes(p.get_frame_spec_data()) for p in pkts]
    assert not any(parser.drops.values())


GOOD = bytes((0x08, 0x01)) + b"NI"


def corpus(escaped):
    """(bytes, reason) pairs of malformed input, each followed by a good frame."""
    good = af.encode_frame(GOOD, escaped)
    bad_sum = bytearray(good)
    bad_sum[-1] ^= 0x55
    cases = [
        (bytes(bad_sum), "checksum"),
        (b"\x7e\xff\xff\x01\x02", "bad_length"),
        (b"\x7e\x01\x2d" + bytes(301), "bad_length"),
        (b"\x7e\x00\x00\xff", "bad_length"),
        (b"+++ATNI\rATCN\r\x00\xff", "garbage"),
    ]
    if escaped:
        cases += [
            (good[:5], "truncated"),
            (good[:-1] + b"\x7d", "truncated"),          # an escape at the very end
            (good[:4] + b"\x7d\x41" + good[4:], "bad_escape"),
        ]
    return good, cases


@pytest.mark.parametrize("escaped", [False, True])
def test_parser_survives_malformed_input(escaped):
    good, cases = corpus(escaped)
    for junk, reason in cases:
        for chunk in (1, 3, len(junk) + len(good)):
            parser = af.FrameParser(escaped)
            stream = junk + good + good
            frames = []
            for i in range(0, len(stream), chunk):
                frames += parser.feed(stream[i:i + chunk], 0.0)
            frames += parser.expire(1.0)
            assert frames[-2:] == [GOOD, GOOD], (junk, reason)
            assert parser.drops[reason] >= 1, (junk, reason, parser.drops)
            assert not parser.in_frame


def test_mode1_truncated_frame_found_by_length_then_gap():
    good = af.encode_frame(GOOD, False)
    parser = af.FrameParser(False, gap_s=0.25)
    # A cut frame swallows the next one by its length; the checksum fails and
    # the rescan behind the dropped delimiter finds the real frame.
    assert parser.feed(good[:5] + good, 0.0) == [GOOD]
    assert parser.drops["checksum"] == 1
    # A cut frame at the end of a burst is dropped after the inter-byte gap.
    assert parser.feed(b"\x7e\x00\x40\x10", 1.0) == []
    assert parser.expire(1.1) == [] and parser.in_frame
    assert parser.expire(1.3) == [] and not parser.in_frame
    assert parser.drops["truncated"] == 1
    assert parser.feed(good, 1.4) == [GOOD]


@settings(max_examples=150, deadline=None)
@given(junk=st.binary(max_size=60), cut=st.integers(0, 200))
def test_escaped_parser_always_recovers(junk, cut):
    # In API mode 2 a raw 0x7E only ever starts a frame, so whatever came
    # before, a good frame is found.
    frame = af.encode_frame(bytes((0x10, 0x11, 0x7E, 0x13)) + bytes(range(200)), True)
    stream = junk + frame
    parser = af.FrameParser(True)
    frames = parser.feed(stream[:cut]) + parser.feed(stream[cut:])
    assert frames[-1] == frame_data_of(frame)


def frame_data_of(frame):
    return bytes(XBeeAPIPacket.unescape_data(frame)[3:-1])


def _lines_per_byte(escaped, stream, chunk):
    """Python lines the parser runs per input byte (a count of work, not of time)."""
    parser = af.FrameParser(escaped)
    count = 0

    def trace(frame, event, arg):
        if frame.f_code.co_filename != af.__file__:
            return None

        def line(frame, event, arg):
            nonlocal count
            if event == "line":
                count += 1
            return line
        return line

    previous = sys.gettrace()
    sys.settrace(trace)
    try:
        for i in range(0, len(stream), chunk):
            parser.feed(stream[i:i + chunk])
    finally:
        sys.settrace(previous)
    return count / len(stream)


FLOODS = {
    # Delimiters claiming 300-byte frames every 3 bytes: each one used to
    # rescan the 300 bytes behind it.
    "long claims": b"\x7e\x01\x2c" * 2000,
    "delimiters": b"\x7e" * 6000,
    "escapes": b"\x7e\x00\x10" + b"\x7d" * 6000,
    "good frames": af.encode_frame(bytes(range(0x70, 0x90)), False) * 150,
}


@pytest.mark.parametrize("escaped", [False, True])
@pytest.mark.parametrize("chunk", [1, 64, 4096])
@pytest.mark.parametrize("flood", FLOODS.values(), ids=FLOODS.keys())
def test_parser_work_is_linear_in_the_bytes(escaped, chunk, flood):
    assert _lines_per_byte(escaped, flood, chunk) < 60


_PIECES = st.sampled_from([af.encode_frame(GOOD, False), af.encode_frame(GOOD, True), b"\x7e", b"\x7d",
                           b"\x7e\x01\x2c", b"\x7e\x00\x04", b"\x00", b"\xff"])


@settings(max_examples=150, deadline=None)
@given(pieces=st.lists(st.one_of(_PIECES, st.binary(max_size=8)), max_size=30),
       cuts=st.lists(st.integers(0, 300), max_size=8), escaped=st.booleans())
def test_how_bytes_are_split_into_feeds_changes_nothing(pieces, cuts, escaped):
    stream = b"".join(pieces)
    whole = af.FrameParser(escaped)
    frames = whole.feed(stream) + whole.expire(1.0)
    split = af.FrameParser(escaped)
    got = []
    last = 0
    for cut in sorted(cuts) + [len(stream)]:
        got += split.feed(stream[last:cut])
        last = max(last, cut)
    got += split.expire(1.0)
    assert got == frames and split.drops == whole.drops
