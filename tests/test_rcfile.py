"""RC command files: CSV validation with file:line, held values, .tlog replay."""

from __future__ import annotations

import bisect
import random
import struct
import tracemalloc
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl.rcfile import RcFileError, RcScript, load_rc_file, parse_rc_csv

SPEC_EXAMPLE = """\
# time is simulated seconds since boot
time_s,ch1,ch2,ch3,ch4,ch5
0.0,1500,1500,1000,1500,1000
3.0,,,,2000,
5.0,,,,1500,1700
"""


def _write(tmp_path: Path, text: str | bytes, name: str = "rc.csv") -> Path:
    path = tmp_path / name
    if isinstance(text, str):
        path.write_text(text, encoding="utf-8", newline="")
    else:
        path.write_bytes(text)
    return path


def _chans(*values: int) -> list[int]:
    return list(values) + [0] * (16 - len(values))


def test_spec_example_values_held_between_rows(tmp_path):
    script = load_rc_file(_write(tmp_path, SPEC_EXAMPLE))
    assert script.duration_s == 5.0
    assert script.channels_at(0.0) == _chans(1500, 1500, 1000, 1500, 1000)
    assert script.channels_at(2.999) == _chans(1500, 1500, 1000, 1500, 1000)
    assert script.channels_at(3.0) == _chans(1500, 1500, 1000, 2000, 1000)
    assert script.channels_at(4.5) == _chans(1500, 1500, 1000, 2000, 1000)
    assert script.channels_at(5.0) == _chans(1500, 1500, 1000, 1500, 1700)
    assert script.channels_at(1e6) == _chans(1500, 1500, 1000, 1500, 1700)


def test_before_first_row_nothing_is_set_and_subset_columns(tmp_path):
    text = "time_s,ch16,ch3\n2.0,1900,1100\n2.0,,1200\n"
    script = load_rc_file(_write(tmp_path, text, "rc.txt"))
    assert script.channels_at(1.0) == [0] * 16
    expected = [0] * 16
    expected[15], expected[2] = 1900, 1200  # same time: the later row wins
    assert script.channels_at(2.0) == expected


def test_comments_blank_lines_crlf_bom_and_spaces(tmp_path):
    text = ("\ufeff# comment\r\n\r\n   \r\n  # indented comment\r\n"
            " time_s , ch1 \r\n 0.5 , 1600 \r\n\r\n#x\r\n1 , \r\n")
    script = load_rc_file(_write(tmp_path, text))
    assert script.channels_at(0.7) == _chans(1600)
    assert script.channels_at(1.0) == _chans(1600)
    assert len(script) == 2


def test_header_only_is_an_empty_script(tmp_path):
    script = load_rc_file(_write(tmp_path, "time_s,ch1\n"))
    assert script.duration_s == 0.0 and script.channels_at(10.0) == [0] * 16


def test_pwm_bounds_are_inclusive(tmp_path):
    script = load_rc_file(_write(tmp_path, "time_s,ch1,ch2\n0,800,2200\n"))
    assert script.channels_at(0)[:2] == [800, 2200]


# (file text, line of the error, words in the message)
BAD_FILES = [
    ("", 1, "missing header"),
    ("# only a comment\n\n", 1, "missing header"),
    ("0.0,1500\n", 1, "missing header"),
    ("# comment\n\n0.0,1500\n", 1, "missing header"),
    ("# c\ntime,ch1\n", 2, "first column must be 'time_s'"),
    ("# c\n\ntime_s,ch1,ch17\n", 3, "unknown column 'ch17'"),
    ("time_s,ch1,throttle\n", 1, "unknown column 'throttle'"),
    ("time_s,ch0\n", 1, "unknown column 'ch0'"),
    ("time_s,ch1,\n", 1, "unknown column ''"),
    ("time_s,ch2,ch2\n", 1, "duplicate column 'ch2'"),
    ("time_s,ch1,time_s\n", 1, "duplicate column 'time_s'"),
    ("time_s,ch1\n0,1500,1500\n", 2, "expected 2 cells, got 3"),
    ("time_s,ch1,ch2\n0,1500\n", 2, "expected 3 cells, got 2"),
    ("time_s,ch1\n0,1500\n# c\n\n1,1500,\n", 5, "expected 2 cells, got 3"),
    ("time_s,ch1\nabc,1500\n", 2, "time_s 'abc' is not a number"),
    ("time_s,ch1\n,1500\n", 2, "time_s is empty"),
    ("time_s,ch1\nnan,1500\n", 2, "not finite"),
    ("time_s,ch1\ninf,1500\n", 2, "not finite"),
    ("time_s,ch1\n-0.5,1500\n", 2, "negative"),
    ("time_s,ch1\n0,1500\n2.0,1500\n# c\n1.5,1500\n", 5, "before the previous row's 2"),
    ("time_s,ch1\n0,1500.5\n", 2, "ch1 '1500.5' is not an integer"),
    ("time_s,ch1,ch4\n0,1500,high\n", 2, "ch4 'high' is not an integer"),
    ("time_s,ch1\n0,799\n", 2, "ch1 799 outside 800-2200"),
    ("time_s,ch1\n0,1500\n1,2201\n", 3, "ch1 2201 outside 800-2200"),
    ("time_s,ch1\n0,1500 # note\n", 2, "not an integer"),
    ("time_s,ch1\n0,1500\n1_0,1500\n", 3, "time_s '1_0' is not a number"),   # float() reads 10
    ("time_s,ch1\n0,1500\n\u0661,1500\n", 3, "is not a number"),            # an Arabic-Indic 1
    ("time_s,ch1\ninfinity,1500\n", 2, "not finite"),
    ("time_s,ch1\n0,1_500\n", 2, "ch1 '1_500' is not an integer"),
    ("1_0,1500\n", 1, "first column must be 'time_s'"),
]


@pytest.mark.parametrize("text,line,words", BAD_FILES)
def test_each_violation_names_file_and_line(tmp_path, text, line, words):
    path = _write(tmp_path, text)
    with pytest.raises(RcFileError) as info:
        load_rc_file(path)
    err = info.value
    assert (err.path, err.line) == (str(path), line)
    assert str(err).startswith(f"{path}:{line}: ")
    assert words in err.message and str(err) == f"{path}:{line}: {err.message}"
    assert isinstance(err, ValueError)


def test_non_utf8_byte_reports_its_line(tmp_path):
    path = _write(tmp_path, b"time_s,ch1\n0,1500\n# caf\xe9\n")
    with pytest.raises(RcFileError) as info:
        load_rc_file(path)
    assert info.value.line == 3


def test_missing_file(tmp_path):
    with pytest.raises(RcFileError) as info:
        load_rc_file(tmp_path / "absent.csv")
    assert str(info.value).startswith(f"{tmp_path / 'absent.csv'}:1: ")


def test_cursor_matches_binary_search_forwards_and_backwards():
    rng = random.Random(7)
    times = sorted(round(rng.uniform(0, 50), 1) for _ in range(300))
    frames = [[800 + i] * 16 for i in range(len(times))]
    script = RcScript(times, frames)

    def reference(t):
        i = bisect.bisect_right(times, t) - 1
        return [0] * 16 if i < 0 else frames[i]

    queries = [i * 0.01 for i in range(5200)]  # the loop-rate pattern: increasing
    queries += [rng.uniform(-1, 55) for _ in range(500)]  # and arbitrary jumps
    for t in queries:
        assert script.channels_at(t) == reference(t), t


def test_returned_list_is_a_copy():
    script = RcScript([0.0], [[1500] * 16])
    script.channels_at(0.0)[0] = 1
    assert script.channels_at(0.0)[0] == 1500


# ---------------------------------------------------------------- .tlog

def _tlog(path: Path, entries, mavlink=mavlink2) -> Path:
    """Write (time_s, message) pairs as a tlog: big-endian us timestamp + frame."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with open(path, "wb") as f:
        for t_s, msg in entries:
            f.write(struct.pack(">Q", int(t_s * 1e6)) + msg.pack(mav))
    return path


T0 = 1_700_000_000.0  # tlog timestamps are unix time


def test_tlog_rc_channels_and_override_semantics(tmp_path):
    m = mavlink2
    unused = [65535] * 18

    def rc_channels(boot_ms, values):
        chans = (list(values) + unused)[:18]
        return m.MAVLink_rc_channels_message(boot_ms, len(values), *chans, 255)

    def override(c1_8, c9_18=(0,) * 10):
        return m.MAVLink_rc_channels_override_message(1, 1, *c1_8, *c9_18)

    hold = 65535
    entries = [
        (T0 + 0.0, m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)),  # not RC: ignored
        (T0 + 1.0, rc_channels(1000, [1500, 1500, 1000, 1500, 1100])),
        (T0 + 2.0, override([hold, hold, 1600, hold, hold, hold, hold, hold])),
        (T0 + 3.0, override([hold, hold, hold, 1900, hold, hold, hold, hold], (1300,) + (0,) * 9)),
        (T0 + 4.0, rc_channels(4000, [1400, 1500, 1000, 1500, 1100])),
        (T0 + 5.0, override([hold, hold, 0, hold, hold, hold, hold, hold], (65534,) + (0,) * 9)),
    ]
    script = load_rc_file(_tlog(tmp_path / "flight.tlog", entries))
    assert script.duration_s == pytest.approx(4.0)  # time 0 = first RC message
    assert script.channels_at(0.0) == _chans(1500, 1500, 1000, 1500, 1100)
    assert script.channels_at(1.0) == _chans(1500, 1500, 1600, 1500, 1100)
    at2 = _chans(1500, 1500, 1600, 1900, 1100)
    at2[8] = 1300  # ch9 override
    assert script.channels_at(2.5) == at2
    at3 = list(at2)
    at3[0] = 1400  # received value changes; overrides stay on top
    assert script.channels_at(3.0) == at3
    # 0 releases ch3 back to the receiver; 65534 releases ch9 (never received: 0)
    assert script.channels_at(4.0) == _chans(1400, 1500, 1000, 1900, 1100)


def test_tlog_mavlink1_rc_channels_raw_ports(tmp_path):
    m = mavlink1
    entries = [
        (T0 + 10.0, m.MAVLink_rc_channels_raw_message(0, 0, 1100, 1200, 1300, 1400,
                                                      1500, 1600, 1700, 1800, 255)),
        (T0 + 10.5, m.MAVLink_rc_channels_raw_message(500, 1, 1910, 1920, 65535, 65535,
                                                      65535, 65535, 65535, 2000, 255)),
        (T0 + 11.0, m.MAVLink_rc_channels_raw_message(1000, 2, *([1234] * 8), 255)),  # ch17+
    ]
    script = load_rc_file(_tlog(tmp_path / "v1.tlog", entries, mavlink1))
    assert script.channels_at(0.2) == _chans(1100, 1200, 1300, 1400, 1500, 1600, 1700, 1800)
    assert script.channels_at(0.5) == [1100, 1200, 1300, 1400, 1500, 1600, 1700, 1800,
                                       1910, 1920, 0, 0, 0, 0, 0, 2000]
    assert script.duration_s == pytest.approx(0.5)


def test_tlog_without_rc_messages_is_an_error(tmp_path):
    entries = [(T0, mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))]
    path = _tlog(tmp_path / "norc.tlog", entries)
    with pytest.raises(RcFileError) as info:
        load_rc_file(path)
    assert str(info.value).startswith(f"{path}:1: ") and "RC_CHANNELS" in str(info.value)


def test_memory_per_row_is_about_the_file_size(tmp_path):
    rows = 100_000
    path = tmp_path / "long.csv"
    with open(path, "w") as f:
        f.write("time_s,ch1,ch2,ch3,ch4,ch5\n")
        for i in range(rows):
            f.write(f"{i * 0.01:.2f},{1100 + i % 900},1500,{1000 + i % 1000},1500,1300\n")
    size = path.stat().st_size
    tracemalloc.start()
    try:
        script = load_rc_file(path)
        _, peak = tracemalloc.get_traced_memory()
        kept, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(script) == rows and script.channels_at(999.995)[:3] == [1100 + 99_999 % 900, 1500, 1999]
    # 8 bytes of time and 2 per channel value: 18 bytes for a 30-byte row.
    assert kept / rows < 25
    assert peak < size
    assert peak / rows < 30


def test_tlog_pwm_values_are_range_checked_like_csv(tmp_path):
    m = mavlink2
    hold = 65535
    good = m.MAVLink_rc_channels_message(0, 4, 1500, 1500, 1000, 1500, *([hold] * 14), 255)
    cases = [
        (m.MAVLink_rc_channels_message(10, 4, 1500, 1500, 2500, 1500, *([hold] * 14), 255), "ch3 2500"),
        (m.MAVLink_rc_channels_raw_message(10, 1, 1500, 700, *([hold] * 6), 255), "ch10 700"),
        (m.MAVLink_rc_channels_override_message(1, 1, hold, 3000, *([hold] * 6), *([0] * 10)), "ch2 3000"),
        (m.MAVLink_rc_channels_override_message(1, 1, *([hold] * 8), 0, 100, *([0] * 8)), "ch10 100"),
    ]
    for n, (bad, words) in enumerate(cases):
        entries = [(T0, m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)), (T0 + 0.5, good), (T0 + 1.0, bad)]
        path = _tlog(tmp_path / f"bad{n}.tlog", entries)
        with pytest.raises(RcFileError) as info:
            load_rc_file(path)
        assert info.value.line == 3 and words in info.value.message, info.value
        assert "outside 800-2200 us" in info.value.message


_CELLS = st.sampled_from(["time_s", "ch1", "ch3", "ch16", "ch17", "0", "1.5", "1_0", "1e3", "-1", "nan", "inf",
                          "800", "2200", "2201", "", " ", "#", "\ufeff", "\u0661", "0x10", "+5", ".5"])
_LINES = st.lists(st.lists(_CELLS, max_size=5).map(",".join), max_size=8).map("\n".join)


@settings(max_examples=200, deadline=None)
@given(text=st.one_of(_LINES, st.text(max_size=80)), junk=st.binary(max_size=8))
def test_any_text_is_a_script_or_a_file_line_error(text, junk):
    data = text.encode("utf-8", "surrogatepass") + junk
    try:
        script = parse_rc_csv(data, "fuzz.csv")
    except RcFileError as exc:
        assert str(exc).startswith("fuzz.csv:") and 1 <= exc.line <= data.count(b"\n") + 1
        return
    for t in (0.0, 1.0, 1e3):
        row = script.channels_at(t)
        assert len(row) == 16 and all(v == 0 or 800 <= v <= 2200 for v in row)
