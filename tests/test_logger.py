"""DataFlash logger: logs read back by pymavlink's DFReader and mavlogdump."""

from __future__ import annotations

import array
import errno
import importlib.util
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import DFReader, mavutil

import hytaq_fw.logger as logger_mod
from hytaq_fw.log_structures import MESSAGES_BY_NAME, VEHICLE_MESSAGES
from hytaq_fw.logger import FORMAT_TO_STRUCT, DataFlashLogger, LogMessage

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE = "HyTAQ Copter V0.1.0 (ArduCopter-compatible)"
HEADER_TYPES = {"FMT", "FMTU", "UNIT", "MULT"}

# A message using every format character once (16 fields is the maximum).
ALL_FORMATS = LogMessage.from_strings(
    "TALL", "QbBhHiIfdnNZcCeE", "TimeUS,b,B,h,H,i,I,f,d,n,N,Z,c,C,e,E",
    "s---------------", "F---------------")
ALL_FORMATS2 = LogMessage.from_strings(
    "TAL2", "QLMqag", "TimeUS,L,M,q,a,g", "sD----", "FG----")

GPS_WEEK = 2300
GPS_WEEK_MS = 123_456_000


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


def _f16(v: float) -> float:
    return struct.unpack("<e", struct.pack("<e", v))[0]


def _value(fmt: str, k: int):
    """Deterministic test value for a field of format ``fmt``; k varies it."""
    if fmt in "fdg":
        return 0.25 * k - 3.3
    if fmt in "nNZ":
        return f"s{k}"
    if fmt == "a":
        return list(range(k, k + 32))
    if fmt in "bc":
        return (k % 200) - 100
    if fmt in "hei":
        return -30000 + 7 * k
    if fmt == "L":
        return 418349000 + k
    if fmt == "q":
        return -(2**40) - k
    if fmt == "Q":
        return 2**40 + k
    return k % 250  # B, H, C, I, E, M


def _expected(fmt: str, v):
    """What DFReader returns for the stored value ``v`` of format ``fmt``."""
    if fmt == "f":
        return _f32(v)
    if fmt == "g":
        return _f16(v)
    if fmt == "a":
        return array.array("h", v)
    if fmt in "cCeE":
        return v / 100
    if fmt == "L":
        return v / 1e7
    return v


def _record_values(msg: LogMessage, time_us: int, k: int) -> tuple:
    values = [time_us]
    for i, (_label, fmt, _u, _m) in enumerate(msg.fields[1:], start=1):
        values.append(_value(fmt, k + i))
    if msg.name == "GPS":  # a valid GPS time so that DFReader can set a UTC time base
        values[3], values[4] = GPS_WEEK_MS, GPS_WEEK
    if msg.name == "MODE":
        values[1] = values[2] = 40
    return tuple(values)


def _write_full_log(log_dir: Path) -> tuple[DataFlashLogger, list[tuple[str, tuple]]]:
    """A log with every message type, several records each; returns (logger, calls)."""
    messages = (*VEHICLE_MESSAGES, ALL_FORMATS, ALL_FORMATS2)
    lg = DataFlashLogger(log_dir, messages, FIRMWARE)
    calls: list[tuple[str, tuple]] = [("MSG", (0, FIRMWARE))]
    lg.write_parm(100, "GRND_PITCH", 90.0, 90.0)
    lg.write_parm(100, "SCHED_LOOP_RATE", 100, None)
    calls += [("PARM", (100, "GRND_PITCH", 90.0, 90.0)),
              ("PARM", (100, "SCHED_LOOP_RATE", 100.0, math.nan))]
    t_us = 1000
    for k in range(3):
        for msg in messages:
            values = _record_values(msg, t_us, k)
            lg.write(msg.name, *values)
            calls.append((msg.name, values))
            t_us += 250
        lg.write_msg(t_us, f"step {k}")
        calls.append(("MSG", (t_us, f"step {k}")))
        lg.flush()
    lg.close()
    return lg, calls


def _expected_record(name: str, values: tuple) -> tuple:
    if name == "MSG":
        return values
    if name == "PARM":
        return (values[0], values[1], _f32(values[2]), values[3])
    fmt = {**MESSAGES_BY_NAME, "TALL": ALL_FORMATS, "TAL2": ALL_FORMATS2}[name].format
    return tuple(_expected(c, v) for c, v in zip(fmt, values))


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@pytest.fixture(scope="module")
def full_log(tmp_path_factory):
    lg, calls = _write_full_log(tmp_path_factory.mktemp("full") / "logs")
    return lg, calls


def _open(path: Path, fast_index: str, zero_time_base: bool, monkeypatch) -> DFReader.DFReader_binary:
    monkeypatch.setenv("PYMAVLINK_FAST_INDEX", fast_index)
    return DFReader.DFReader_binary(str(path), zero_time_base=zero_time_base)


@pytest.mark.parametrize("zero_time_base", [False, True])
@pytest.mark.parametrize("fast_index", ["0", "1"])
def test_every_record_round_trips(full_log, fast_index, zero_time_base, monkeypatch):
    """Streaming read (recv_msg) gives back every record, in order, with its values."""
    lg, calls = full_log
    log = _open(lg.path, fast_index, zero_time_base, monkeypatch)
    got = []
    while (m := log.recv_msg()) is not None:
        if m.get_type() not in HEADER_TYPES:
            got.append((m.get_type(), tuple(getattr(m, c) for c in m.fmt.columns), m._timestamp))
    log.close()
    assert [g[0] for g in got] == [c[0] for c in calls]
    for (name, values, _ts), (cname, cvalues) in zip(got, calls):
        expected = _expected_record(cname, cvalues)
        assert len(values) == len(expected), name
        assert all(_same(a, b) for a, b in zip(values, expected)), (name, values, expected)


@pytest.mark.parametrize("zero_time_base", [False, True])
@pytest.mark.parametrize("fast_index", ["0", "1"])
def test_indexed_reads_by_type(full_log, fast_index, zero_time_base, monkeypatch):
    """recv_match(type=...) (the offset index) finds each type's records, with timestamps."""
    lg, calls = full_log
    log = _open(lg.path, fast_index, zero_time_base, monkeypatch)
    # with a GPS week in the log and zero_time_base False, time is UTC (GPS epoch based)
    gps_t_us = next(v[0] for n, v in calls if n == "GPS")
    utc_s = 315964800 + GPS_WEEK * 7 * 86400 + GPS_WEEK_MS * 1e-3 - 18
    base_s = 0.0 if zero_time_base else utc_s - gps_t_us * 1e-6
    for name in ("GRND", "SIM", "PM", "TALL", "TAL2", "BAT", "PARM"):
        log.rewind()
        expected = [_expected_record(n, v) for n, v in calls if n == name]
        got = []
        while (m := log.recv_match(type=name)) is not None:
            got.append(tuple(getattr(m, c) for c in m.fmt.columns))
            assert m._timestamp == pytest.approx(base_s + m.TimeUS * 1e-6, abs=1e-6)
        assert len(got) == len(expected), name
        for g, e in zip(got, expected):
            assert all(_same(a, b) for a, b in zip(g, e)), (name, g, e)
    assert log.params["GRND_PITCH"] == 90.0
    assert log.param_defaults["GRND_PITCH"] == 90.0
    log.close()


@pytest.mark.parametrize("fast_index", ["0", "1"])
def test_units_and_multipliers(full_log, fast_index, monkeypatch):
    lg, _ = full_log
    log = _open(lg.path, fast_index, False, monkeypatch)
    fmts = {log.formats[t].name: log.formats[t] for t in log.name_to_id.values()}
    assert fmts["GRND"].units == ["µs", "m/s", "m/s", "deg", "deg", "N", "N.m", "N", "N"]
    assert fmts["SIM"].units == ["µs", "deg", "deg", "degheading", "m", "m", "m",
                                 "m/s", "m/s", "m/s", ""]
    bat = fmts["BAT"]
    assert [bat.get_unit(c) for c in ("Volt", "Curr", "CurrTot", "EnrgTot", "Res")] == \
        ["V", "A", "mAh", "W.h", "Ohm"]
    assert fmts["ATT"].get_unit("Pitch") == "deg"
    assert fmts["RCOU"].get_unit("C4") == "us"
    assert fmts["PM"].get_unit("Load") == "d%"  # 0.1 % steps, as ArduPilot
    assert fmts["PM"].get_unit("MaxT") == "µs"
    for name, msg in MESSAGES_BY_NAME.items():
        assert fmts[name].units is not None, name
        assert fmts[name].get_unit("TimeUS") == "µs", name
        assert fmts[name].columns == msg.labels.split(",")
    assert bat.instance_field == "Inst"  # '#' unit marks the instance field
    assert log.unit_lookup["t"] == "N.m" and log.mult_lookup["F"] == 1e-6
    log.close()


def test_firmware_message_first_and_vehicle_type(full_log, monkeypatch):
    lg, _ = full_log
    log = _open(lg.path, "1", False, monkeypatch)
    first = log.recv_match(type="MSG")
    assert "Copter" in first.Message and first.Message == FIRMWARE
    assert log.mav_type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    log.close()


def test_file_layout(full_log):
    """FMT(FMT) first; every type's FMT before its first record; records 0xA3 0x95."""
    lg, _ = full_log
    data = lg.path.read_bytes()
    assert lg.bytes_written == len(data)
    assert data[:3] == bytes((0xA3, 0x95, 128))
    assert data[3:5] == bytes((128, 89)) and data[5:8] == b"FMT"
    lengths = {128: 89}
    seen_fmt = {128}
    ofs = 0
    while ofs < len(data):
        assert data[ofs:ofs + 2] == b"\xa3\x95", ofs
        mtype = data[ofs + 2]
        assert mtype in seen_fmt, f"type {mtype} before its FMT"
        if mtype == 128:
            seen_fmt.add(data[ofs + 3])
            lengths[data[ofs + 3]] = data[ofs + 4]
        ofs += lengths[mtype]
    assert ofs == len(data)


def _run_mavlogdump(args: list[str], fast_index: str = "1") -> subprocess.CompletedProcess:
    env = {**os.environ, "PYMAVLINK_FAST_INDEX": fast_index}
    return subprocess.run([sys.executable, str(Path(sys.executable).parent / "mavlogdump.py"),
                           *args], capture_output=True, text=True, env=env, timeout=60)


WARNING_WORDS = ("warning", "bad header", "skipped", "unknown msg", "failed", "error",
                 "unsupported", "traceback")


@pytest.mark.parametrize("fast_index", ["0", "1"])
def test_mavlogdump_plain_no_warnings(full_log, fast_index):
    lg, calls = full_log
    proc = _run_mavlogdump([str(lg.path)], fast_index)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    lines = proc.stdout.splitlines()
    assert not [ln for ln in lines if any(w in ln.lower() for w in WARNING_WORDS)]
    grnd = [ln for ln in lines if ": GRND {" in ln]
    assert len(grnd) == sum(1 for n, _ in calls if n == "GRND")
    assert any("Copter" in ln for ln in lines if ": MSG {" in ln)


def test_mavlogdump_csv(full_log):
    lg, calls = full_log
    proc = _run_mavlogdump(["--format", "csv", "--types", "GRND", str(lg.path)])
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == "timestamp,TimeUS,TSpd,Spd,TPit,Pit,UF,UT,F1,F2"
    rows = [ln.split(",") for ln in lines[1:]]
    expected = [_expected_record(n, v) for n, v in calls if n == "GRND"]
    assert len(rows) == len(expected)
    for row, exp in zip(rows, expected):
        assert int(row[1]) == exp[0]
        assert [float(x) for x in row[2:]] == pytest.approx(list(exp[1:]))


def test_lastlog_numbering(tmp_path):
    log_dir = tmp_path / "logs"
    paths = []
    for _ in range(3):
        lg = DataFlashLogger(log_dir, VEHICLE_MESSAGES, FIRMWARE)
        lg.close()
        paths.append(lg.path.name)
    assert paths == ["00000001.BIN", "00000002.BIN", "00000003.BIN"]
    assert (log_dir / "LASTLOG.TXT").read_bytes() == b"3\r\n"
    # numbering wraps after max_logs, as ArduPilot's LOG_MAX_FILES
    lg = DataFlashLogger(log_dir, VEHICLE_MESSAGES, FIRMWARE, max_logs=3)
    lg.close()
    assert lg.path.name == "00000001.BIN"
    assert (log_dir / "LASTLOG.TXT").read_bytes() == b"1\r\n"
    # an unreadable LASTLOG.TXT: continue after the highest existing log
    (log_dir / "LASTLOG.TXT").write_text("garbage")
    (log_dir / "00000007.BIN").write_bytes(b"")
    lg = DataFlashLogger(log_dir, VEHICLE_MESSAGES, FIRMWARE)
    lg.close()
    assert lg.path.name == "00000008.BIN"
    assert (log_dir / "LASTLOG.TXT").read_bytes() == b"8\r\n"


def test_byte_identical_for_identical_calls(tmp_path):
    _, calls_a = _write_full_log(tmp_path / "a")
    _, calls_b = _write_full_log(tmp_path / "b")
    a = (tmp_path / "a" / "00000001.BIN").read_bytes()
    b = (tmp_path / "b" / "00000001.BIN").read_bytes()
    assert len(a) > 5000 and a == b


class _FullDisk:
    """A file wrapper that raises ENOSPC once ``capacity`` bytes are written."""

    def __init__(self, f, capacity: int) -> None:
        self._f = f
        self._room = capacity

    def write(self, data) -> int:
        if len(data) > self._room:
            self._f.write(bytes(data[:self._room]))
            self._room = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._room -= len(data)
        return self._f.write(data)

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def test_disk_full_stops_logging_without_raising(tmp_path, monkeypatch):
    real_open = open
    monkeypatch.setattr(logger_mod, "open",
                        lambda p, mode: _FullDisk(real_open(p, mode), 20_000), raising=False)
    lg = DataFlashLogger(tmp_path, VEHICLE_MESSAGES, FIRMWARE)
    assert lg.stopped_reason is None and lg.active
    written_before = lg.bytes_written
    for i in range(2000):
        lg.write("GRND", i * 10_000, 1.0, 1.0, 90.0, 89.0, 5.0, 0.1, 3.0, 2.0)
        if i % 20 == 0:
            lg.flush()
    assert lg.stopped_reason is not None and "No space left" in lg.stopped_reason
    assert not lg.active
    assert written_before <= lg.bytes_written < 20_000
    lg.write("GRND", 1, 1.0, 1.0, 90.0, 89.0, 5.0, 0.1, 3.0, 2.0)  # ignored, no exception
    lg.write_msg(2, "still fine")
    lg.flush()
    lg.close()
    # what reached the disk is still a readable log
    log = DFReader.DFReader_binary(str(lg.path))
    assert log.recv_match(type="MSG").Message == FIRMWARE
    log.close()


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_real_enospc_from_dev_full(tmp_path):
    (tmp_path / "00000001.BIN").symlink_to("/dev/full")
    (tmp_path / "LASTLOG.TXT").write_text("0\r\n")
    lg = DataFlashLogger(tmp_path, VEHICLE_MESSAGES, FIRMWARE)
    assert lg.stopped_reason is not None and "No space left" in lg.stopped_reason
    lg.write_msg(5, "ignored")
    lg.close()


def test_unopenable_directory_does_not_raise(tmp_path):
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")
    lg = DataFlashLogger(not_a_dir / "logs", VEHICLE_MESSAGES, FIRMWARE)
    assert lg.stopped_reason is not None and not lg.active
    lg.write("MODE", 1, 0, 0, 0)
    lg.flush()
    lg.close()


def test_text_is_truncated_on_character_boundaries(tmp_path, monkeypatch):
    lg = DataFlashLogger(tmp_path, VEHICLE_MESSAGES, FIRMWARE)
    lg.write_msg(10, "x" * 63 + "é and more")
    lg.write_parm(20, "A_VERY_LONG_PARAMETER_NAME", 1.5)
    lg.close()
    log = _open(lg.path, "1", False, monkeypatch)
    msgs = []
    while (m := log.recv_match(type="MSG")) is not None:
        msgs.append(m.Message)
    assert msgs == [FIRMWARE, "x" * 63]
    log.rewind()
    assert log.recv_match(type="PARM").Name == "A_VERY_LONG_PARA"
    log.close()


def test_bad_definitions_and_calls_are_rejected(tmp_path):
    with pytest.raises(ValueError):
        LogMessage("toolong", (("TimeUS", "Q", "s", "F"),))
    with pytest.raises(ValueError):
        LogMessage("X", (("TimeUS", "Q", "s", "F"), ("A", "x", "-", "-")))
    with pytest.raises(ValueError):
        LogMessage("X", (("TimeUS", "Q", "s", "F"), ("A", "f", "~", "-")))
    with pytest.raises(ValueError):
        LogMessage("X", (("TimeUS", "Q", "s", "F"),) + tuple((f"A{i}", "f", "-", "-") for i in range(16)))
    with pytest.raises(ValueError):
        LogMessage("X", (("TimeUS", "Q", "s", "F"), ("TimeUS", "f", "-", "-")))
    with pytest.raises(ValueError):
        DataFlashLogger(tmp_path, (MESSAGES_BY_NAME["GRND"], MESSAGES_BY_NAME["GRND"]), FIRMWARE)
    lg = DataFlashLogger(tmp_path, VEHICLE_MESSAGES, FIRMWARE)
    with pytest.raises(KeyError):
        lg.write("NOPE", 1)
    with pytest.raises(ValueError):
        lg.write("MODE", 1, 0)  # too few values
    with pytest.raises(ValueError):
        lg.write("MODE", 1, 300, 0, 0)  # does not fit uint8
    lg.close()


def test_struct_codes_match_pymavlink():
    """Record sizes agree with pymavlink's own table for every format character."""
    for c, code in FORMAT_TO_STRUCT.items():
        assert struct.calcsize("<" + code) == struct.calcsize("<" + DFReader.FORMAT_TO_STRUCT[c][0]), c
    for msg in VEHICLE_MESSAGES:
        assert msg.length == 3 + struct.calcsize(DFReader.DFFormat(0, msg.name, 0, msg.format, msg.labels).msg_struct)


def _load_logplot():
    spec = importlib.util.spec_from_file_location("logplot", ROOT / "tools" / "logplot.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_logplot_writes_png(tmp_path):
    lg = DataFlashLogger(tmp_path / "logs", VEHICLE_MESSAGES, FIRMWARE)
    lg.write("MODE", 0, 0, 0, 0)
    for i in range(200):
        t_us = i * 100_000
        t = i * 0.1
        spd = min(t * 0.3, 3.0)
        pit = min(t * 9.0, 90.0)
        if i == 50:
            lg.write("MODE", t_us, 40, 40, 1)
        lg.write("GRND", t_us, 3.0, spd, 90.0, pit, 5.0, 0.2, 3.0, 2.0)
        lg.write("ATT", t_us, 0.0, 0.0, -90.0, -pit, 0.0, 0.0)
        lg.write("CTUN", t_us, 0.5, 0.5, 0.5, 1.0, 0.9 * min(t, 1.0), 0.9, 0.0, 0.0)
        lg.write("SIM", t_us, 0.0, -pit, 0.0, spd * t, 0.0, -0.2, spd, 0.0, 0.0, 1)
        lg.write("BAT", t_us, 0, 11.1 - 0.001 * i, 11.2, 10.0 + math.sin(t), i * 0.3, i * 0.003,
                 0.01, 90)
    lg.close()
    out = tmp_path / "plot.png"
    assert _load_logplot().main([str(lg.path), "--out", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    import matplotlib.image
    img = matplotlib.image.imread(str(out))
    assert img.shape[0] > 500 and img.shape[1] > 500 and img.std() > 0.05
