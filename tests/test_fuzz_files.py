"""Fuzzing the file readers: parameter files (.parm, .param) and RC files (CSV, .tlog).

Whatever the bytes, a reader gives either values the vehicle can use or an
error naming ``file:line`` (`ParamFileError`, `RcFileError`), never another
exception. The inputs mix lines of the real grammar (names of the vehicle's
parameters, every separator, numbers in odd spellings, comments, CRLF, a
BOM) with arbitrary text and bytes; .tlog files are records of pymavlink-
encoded RC messages with any channel values and timestamps, damaged and
spliced with garbage.
"""

from __future__ import annotations

import math
import re
import struct
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.params import ParamFileError, ParamTable, parse_param_file
from hytaq_fw.vehicle import all_param_checks, all_param_defs
from sitl.rcfile import NUM_CHANNELS, PWM_MAX_US, PWM_MIN_US, RcFileError, RcScript, load_rc_file
from sitl.sim_params import SIM_PARAMS
from tests.fuzz_support import corpus, fuzz_settings, recorded


@pytest.fixture(scope="module")
def scratch() -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as d:
        yield Path(d)


def _table() -> ParamTable:
    table = ParamTable(all_param_defs(SIM_PARAMS))
    table.add_checks(all_param_checks())
    return table


NAMES = _table().names


def _line_count(data: bytes) -> int:
    return data.count(b"\n") + 1


def check_param_file(path: Path) -> None:
    """Values in range, or a ParamFileError naming a line of the file."""
    data = path.read_bytes()
    table = _table()
    try:
        entries = parse_param_file(path)
        warnings = table.load_defaults(path)
    except ParamFileError as exc:
        assert str(exc).startswith(f"{path}:{exc.line}: ") and 0 <= exc.line <= _line_count(data)
        assert "\n" not in str(exc) and len(exc.message) < 200
        return
    for name, value, line in entries:
        assert 1 <= line <= _line_count(data) and math.isfinite(value)
        if name in table:
            assert table.definition(name).coerce(table.get(name)) == table.get(name)
    assert all(re.match(rf"{re.escape(str(path))}:\d+: unknown parameter ", w) for w in warnings)


number = st.one_of(
    st.floats().map(repr), st.integers(-10**6, 10**6).map(str),
    st.sampled_from(["nan", "inf", "-inf", "1e999", "1_0", "0x10", "1.", ".5", "+3", "--1", "1e", "\u0663",
                     "\uff11", "1e-400", "3.4e38", "3.5e38", "", "1,5"]),
)
name = st.one_of(st.sampled_from(NAMES), st.from_regex(r"[A-Z][A-Z0-9_]{0,20}", fullmatch=True),
                 st.text(max_size=20))
separator = st.sampled_from([" ", ",", "=", "\t", " , ", " = ", "\u00a0", ";", ""])
param_line = st.one_of(
    st.builds(lambda n, s, v, c: f"{n}{s}{v}{c}", name, separator, number,
              st.sampled_from(["", " # note", "#", " extra"])),
    st.sampled_from(["", "# comment", "   ", "\r"]),
    st.text(max_size=60),
)


@st.composite
def param_file(draw: st.DrawFn) -> bytes:
    lines = draw(st.lists(param_line, max_size=30))
    text = draw(st.sampled_from(["\n", "\r\n"])).join(lines)
    data = text.encode("utf-8", "surrogatepass")
    if draw(st.booleans()):
        data = b"\xef\xbb\xbf" + data
    if draw(st.booleans()):
        at = draw(st.integers(0, len(data)))
        data = data[:at] + draw(st.binary(max_size=8)) + data[at:]
    return data


@fuzz_settings(1000)
@given(data=param_file(), suffix=st.sampled_from([".parm", ".param"]))
def test_any_parameter_file_gives_values_or_a_file_line_error(scratch, data, suffix):
    path = scratch / f"defaults{suffix}"
    path.write_bytes(data)
    with recorded("param", "file", data, suffix.lstrip(".")):
        check_param_file(path)


def check_rc_file(path: Path) -> None:
    """A script whose values are 0 (never set) or in the PWM range, or a file:line RcFileError."""
    try:
        script = load_rc_file(path)
    except RcFileError as exc:
        assert str(exc).startswith(f"{path}:{exc.line}: ") and exc.line >= 1
        assert "\n" not in str(exc)
        return
    assert isinstance(script, RcScript) and math.isfinite(script.duration_s) and script.duration_s >= 0
    for t in (0.0, script.duration_s / 2, script.duration_s, script.duration_s + 1):
        chans = script.channels_at(t)
        assert len(chans) == NUM_CHANNELS
        assert all(c == 0 or PWM_MIN_US <= c <= PWM_MAX_US for c in chans), chans


pwm = st.one_of(st.integers(0, 65535), st.sampled_from([0, 799, 800, 1500, 2200, 2201, 65534, 65535]))


@st.composite
def rc_message(draw: st.DrawFn) -> mavlink.MAVLink_message:
    kind = draw(st.sampled_from(["rc", "raw", "override", "heartbeat"]))
    if kind == "rc":
        return mavlink.MAVLink_rc_channels_message(
            draw(st.integers(0, 2**32 - 1)), draw(st.integers(0, 255)), *draw(st.lists(pwm, min_size=18, max_size=18)),
            255)
    if kind == "raw":
        return mavlink.MAVLink_rc_channels_raw_message(
            draw(st.integers(0, 2**32 - 1)), draw(st.integers(0, 255)), *draw(st.lists(pwm, min_size=8, max_size=8)),
            255)
    if kind == "override":
        return mavlink.MAVLink_rc_channels_override_message(1, 1, *draw(st.lists(pwm, min_size=18, max_size=18)))
    return mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)


@st.composite
def tlog(draw: st.DrawFn) -> bytes:
    mav = mavlink.MAVLink(None, 1, 1)
    out = bytearray()
    t_us = draw(st.integers(0, 2**63))
    for _ in range(draw(st.integers(0, 12))):
        t_us = min(2**64 - 1, max(0, t_us + draw(st.integers(-10**7, 10**7))))
        frame = bytearray(draw(rc_message()).pack(mav, force_mavlink1=draw(st.booleans())))
        damage = draw(st.sampled_from(["none", "none", "flip", "truncate", "garbage"]))
        if damage == "flip":
            frame[draw(st.integers(0, len(frame) - 1))] ^= 1 << draw(st.integers(0, 7))
        elif damage == "truncate":
            frame = frame[:draw(st.integers(0, len(frame) - 1))]
        elif damage == "garbage":
            frame += draw(st.binary(max_size=40))
        out += struct.pack(">Q", t_us) + frame
    return bytes(out)


@fuzz_settings(600)
@given(data=st.one_of(tlog(), st.binary(max_size=400)))
def test_any_tlog_gives_a_script_or_a_file_line_error(scratch, data):
    path = scratch / "flight.tlog"
    path.write_bytes(data)
    with recorded("rc_tlog", "tlog", data, "tlog"):
        check_rc_file(path)


@fuzz_settings(300)
@given(data=st.binary(max_size=400))
def test_any_bytes_as_csv_give_a_script_or_a_file_line_error(scratch, data):
    path = scratch / "rc.csv"
    path.write_bytes(b"time_s,ch1,ch3\n" + data)
    with recorded("rc_csv", "csv", b"time_s,ch1,ch3\n" + data, "csv"):
        check_rc_file(path)


def test_corpus_replays_cleanly():
    for path in corpus("param"):
        check_param_file(path)
    for path in corpus("rc_tlog") + corpus("rc_csv"):
        check_rc_file(path)
