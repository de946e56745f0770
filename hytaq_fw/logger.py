"""DataFlash logger: ArduPilot's binary log format, written to ``NNNNNNNN.BIN``.

Every record is ``0xA3 0x95 <type>`` followed by the little-endian packed
fields.  A log opens with the FMT record describing FMT itself, then one FMT
per message type, the UNIT and MULT tables and one FMTU per type (units and
multipliers of each field), so that pymavlink's DFReader, ``mavlogdump.py``
and ground-station log viewers show names and units.  The first MSG record is
the firmware string.

The bytes written depend only on the calls made (no wall clock, no random), so
identical runs give byte-identical logs.  ``write`` is the hot path: one dict
look-up and one precompiled ``struct.Struct.pack`` into an in-memory buffer;
``flush`` (a scheduled task at a few Hz, and on exit) hands the buffer to the
file.  An ``OSError`` (disk full, removed card) stops logging for good and
sets ``stopped_reason``; it never reaches the caller, as on the real vehicle a
failing SD card must not stop the flight code.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import BinaryIO

HEAD_BYTE1 = 0xA3
HEAD_BYTE2 = 0x95
FORMAT_MSG_TYPE = 128  # FMT must be type 128 (ArduPilot LOG_FORMAT_MSG)
MAX_LOG_FILES = 500  # ArduPilot LOG_MAX_FILES default: numbering wraps to 1 after it

# DataFlash format character -> struct code (ArduPilot AP_Logger/LogStructure.h).
# c/C/e/E hold value*100 and L holds degrees*1e7 as integers; the caller passes
# those stored integers, as the C structs do.  'a' is int16[32], 'g' float16.
FORMAT_TO_STRUCT: dict[str, str] = {
    "a": "64s",
    "b": "b",
    "B": "B",
    "c": "h",
    "C": "H",
    "d": "d",
    "e": "i",
    "E": "I",
    "f": "f",
    "g": "e",
    "h": "h",
    "H": "H",
    "i": "i",
    "I": "I",
    "L": "i",
    "M": "B",
    "n": "4s",
    "N": "16s",
    "q": "q",
    "Q": "Q",
    "Z": "64s",
}
_TEXT_SIZES = {"n": 4, "N": 16, "Z": 64}
_ARRAY_STRUCT = struct.Struct("<32h")

# Unit ids as ArduPilot's log_Units table, plus 'N' (newton, commented out
# there) and 't' (newton metre) for this vehicle's thrust and torque fields.
UNITS: dict[str, str] = {
    "-": "",
    "?": "UNKNOWN",
    "A": "A",
    "a": "Ah",
    "d": "deg",
    "b": "B",
    "k": "deg/s",
    "D": "deglatitude",
    "e": "deg/s/s",
    "E": "rad/s",
    "G": "Gauss",
    "h": "degheading",
    "i": "A.s",
    "J": "W.s",
    "l": "l",
    "L": "rad/s/s",
    "m": "m",
    "n": "m/s",
    "N": "N",
    "o": "m/s/s",
    "O": "degC",
    "%": "%",
    "S": "satellites",
    "s": "s",
    "q": "rpm",
    "r": "rad",
    "t": "N.m",
    "U": "deglongitude",
    "u": "ppm",
    "v": "V",
    "P": "Pa",
    "w": "Ohm",
    "W": "Watt",
    "X": "W.h",
    "y": "l/s",
    "Y": "us",
    "z": "Hz",
    "#": "instance",
}

# Multiplier ids as ArduPilot's log_Multipliers table.  They label the raw
# logged value (TimeUS is 's' x 'F' = microseconds); readers do not rescale.
MULTIPLIERS: dict[str, float] = {
    "-": 0.0,
    "?": 1.0,
    "2": 1e2,
    "1": 1e1,
    "0": 1e0,
    "A": 1e-1,
    "B": 1e-2,
    "C": 1e-3,
    "D": 1e-4,
    "E": 1e-5,
    "F": 1e-6,
    "G": 1e-7,
    "I": 1e-9,
    "!": 3.6,
    "/": 3600.0,
}

_NAME_RE = re.compile(r"[A-Z][A-Z0-9]{0,3}\Z")
_LABEL_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


class LogMessage:
    """One log message type: name, fields with format/unit/multiplier ids.

    Parameters
    ----------
    name : str
        1-4 upper-case characters (FMT ``Name`` is char[4]).
    fields : tuple of (label, format char, unit id, multiplier id)
        At most 16 fields (FMT ``Format`` is char[16]), labels joined by commas
        at most 64 characters.  By convention the first field is
        ``("TimeUS", "Q", "s", "F")``.
    """

    __slots__ = ("name", "fields", "format", "labels", "unit_ids", "mult_ids",
                 "struct", "length", "_text_indexes", "_array_indexes")

    def __init__(self, name: str, fields: tuple[tuple[str, str, str, str], ...]) -> None:
        if not _NAME_RE.match(name):
            raise ValueError(f"log message name {name!r}: 1-4 characters A-Z/0-9")
        fields = tuple((label, fmt, unit, mult) for label, fmt, unit, mult in fields)
        if not 1 <= len(fields) <= 16:
            raise ValueError(f"{name}: {len(fields)} fields, 1 to 16 allowed")
        labels = []
        for label, fmt, unit, mult in fields:
            if not _LABEL_RE.match(label):
                raise ValueError(f"{name}: bad field label {label!r}")
            if fmt not in FORMAT_TO_STRUCT:
                raise ValueError(f"{name}.{label}: unknown format char {fmt!r}")
            if unit not in UNITS:
                raise ValueError(f"{name}.{label}: unknown unit id {unit!r}")
            if mult not in MULTIPLIERS:
                raise ValueError(f"{name}.{label}: unknown multiplier id {mult!r}")
            labels.append(label)
        if len(set(labels)) != len(labels):
            raise ValueError(f"{name}: duplicate field labels")
        self.name = name
        self.fields = fields
        self.format = "".join(f[1] for f in fields)
        self.labels = ",".join(labels)
        if len(self.labels) > 64:
            raise ValueError(f"{name}: labels longer than 64 characters")
        self.unit_ids = "".join(f[2] for f in fields)
        self.mult_ids = "".join(f[3] for f in fields)
        self.struct = struct.Struct("<" + "".join(FORMAT_TO_STRUCT[c] for c in self.format))
        self.length = 3 + self.struct.size
        if self.length > 255:
            raise ValueError(f"{name}: record of {self.length} bytes, 255 allowed")
        self._text_indexes = tuple(i for i, c in enumerate(self.format) if c in _TEXT_SIZES)
        self._array_indexes = tuple(i for i, c in enumerate(self.format) if c == "a")

    @classmethod
    def from_strings(cls, name: str, fmt: str, labels: str, units: str, mults: str) -> LogMessage:
        """Build from ArduPilot-style parallel strings (``"QffB"``, ``"TimeUS,A,B,C"``, ...)."""
        cols = labels.split(",")
        if not len(fmt) == len(cols) == len(units) == len(mults):
            raise ValueError(f"{name}: format, labels, units, multipliers have "
                             f"{len(fmt)}, {len(cols)}, {len(units)}, {len(mults)} entries")
        return cls(name, tuple(zip(cols, fmt, units, mults)))

    @property
    def needs_encoding(self) -> bool:
        """True if some fields take text or arrays, converted before packing."""
        return bool(self._text_indexes or self._array_indexes)

    def encode_values(self, values: tuple[object, ...]) -> tuple[object, ...]:
        """Turn str fields into bytes and 'a' sequences into 64 bytes."""
        out = list(values)
        if len(out) != len(self.fields):
            raise ValueError(f"{self.name}: {len(out)} values for {len(self.fields)} fields")
        for i in self._text_indexes:
            v = out[i]
            if isinstance(v, str):
                out[i] = _encode_text(v, _TEXT_SIZES[self.format[i]])
        for i in self._array_indexes:
            v = out[i]
            if isinstance(v, Iterable) and not isinstance(v, (bytes, bytearray)):
                out[i] = _ARRAY_STRUCT.pack(*v)
        return tuple(out)

    def __repr__(self) -> str:
        return f"LogMessage({self.name!r}, {self.format!r}, {self.labels!r})"


def _encode_text(text: str, size: int) -> bytes:
    """UTF-8, cut to ``size`` bytes on a character boundary."""
    raw = text.encode("utf-8")
    if len(raw) > size:
        raw = raw[:size].decode("utf-8", errors="ignore").encode("utf-8")
    return raw


# Messages every log carries (ArduPilot LOG_COMMON_STRUCTURES layouts).
FMT_MESSAGE = LogMessage.from_strings(
    "FMT", "BBnNZ", "Type,Length,Name,Format,Columns", "-b---", "-----")
UNIT_MESSAGE = LogMessage.from_strings("UNIT", "QbZ", "TimeUS,Id,Label", "s--", "F--")
FMTU_MESSAGE = LogMessage.from_strings(
    "FMTU", "QBNN", "TimeUS,FmtType,UnitIds,MultIds", "s---", "F---")
MULT_MESSAGE = LogMessage.from_strings("MULT", "Qbd", "TimeUS,Id,Mult", "s--", "F--")
PARM_MESSAGE = LogMessage.from_strings(
    "PARM", "QNff", "TimeUS,Name,Value,Default", "s---", "F---")
MSG_MESSAGE = LogMessage.from_strings("MSG", "QZ", "TimeUS,Message", "s-", "F-")
_HEADER_MESSAGES = (UNIT_MESSAGE, FMTU_MESSAGE, MULT_MESSAGE, PARM_MESSAGE, MSG_MESSAGE)


def next_log_number(log_dir: Path, max_logs: int = MAX_LOG_FILES) -> int:
    """The number of the next log, from ``LASTLOG.TXT`` as ArduPilot does.

    Without a readable LASTLOG.TXT the highest existing ``NNNNNNNN.BIN``
    is taken as the last log, so no log is overwritten.  Numbers wrap to 1
    after ``max_logs``.
    """
    last = None
    try:
        text = (log_dir / "LASTLOG.TXT").read_text(encoding="ascii", errors="replace")
        last = int(text.split()[0]) if text.split() else None
    except (OSError, ValueError):
        last = None
    if last is None or last < 0:
        numbers = [int(p.stem) for p in log_dir.glob("*.BIN") if p.stem.isdigit()]
        last = max(numbers, default=0)
    number = last + 1
    return 1 if number > max_logs else number


class DataFlashLogger:
    """Writes one DataFlash log ``log_dir/NNNNNNNN.BIN`` and updates LASTLOG.TXT.

    Parameters
    ----------
    log_dir : Path
        Created if missing.
    messages : iterable of LogMessage
        The vehicle's message types; PARM, MSG, FMT, FMTU, UNIT and MULT are
        always present and must not be repeated.
    firmware_string : str
        Written as the first MSG; it should name the vehicle type (pymavlink
        picks the mode names from a MSG containing "Copter").
    flush_threshold_bytes : int
        The buffer is also flushed when it grows past this size, bounding
        memory if ``flush`` is not called often enough.
    max_logs : int
        Log numbering wraps to 1 after this number (ArduPilot LOG_MAX_FILES).

    Attributes
    ----------
    path : Path or None
        The log file (None if the directory could not be read).
    bytes_written : int
        Bytes handed to the file so far (buffered bytes not included).
    stopped_reason : str or None
        Why logging stopped after an I/O error; None while logging works.
    """

    def __init__(self, log_dir: Path, messages: Iterable[LogMessage], firmware_string: str,
                 flush_threshold_bytes: int = 1 << 20, max_logs: int = MAX_LOG_FILES) -> None:
        # name -> (record header, the type's struct pack, the type)
        self._types: dict[str, tuple[bytes, Callable[..., bytes], LogMessage]] = {}
        self._buf = bytearray()
        self._file: BinaryIO | None = None
        self._threshold = flush_threshold_bytes
        self.bytes_written = 0
        self.stopped_reason: str | None = None
        self.path: Path | None = None

        all_messages = self._assign_types(list(messages))
        log_dir = Path(log_dir)
        try:
            log_dir.mkdir(parents=True, exist_ok=True)
            number = next_log_number(log_dir, max_logs)
            self.path = log_dir / f"{number:08d}.BIN"
            (log_dir / "LASTLOG.TXT").write_bytes(b"%d\r\n" % number)
            self._file = open(self.path, "wb")
        except OSError as exc:
            self._stop(f"cannot open log in {log_dir}: {exc.strerror or exc}")
            return
        self._write_headers(all_messages)
        self.write_msg(0, firmware_string)
        self.flush()

    # ----------------------------------------------------------------- set-up
    def _assign_types(self, messages: list[LogMessage]) -> list[tuple[int, LogMessage]]:
        """Give each message a type id: FMT 128, the others 1, 2, ... in order.

        Type 0 stays unused: pymavlink's streaming reader mistakes an FMTU's
        TimeUS (0 here) for its FmtType, harmless only while no type 0 exists.
        """
        assigned = [(FORMAT_MSG_TYPE, FMT_MESSAGE)]
        next_id = 1
        for msg in (*_HEADER_MESSAGES, *messages):
            if msg.name in self._types or msg.name == "FMT":
                raise ValueError(f"log message {msg.name} defined twice")
            if next_id == FORMAT_MSG_TYPE:
                next_id += 1
            if next_id > 255:
                raise ValueError("more than 254 log message types")
            hdr = bytes((HEAD_BYTE1, HEAD_BYTE2, next_id))
            self._types[msg.name] = (hdr, msg.struct.pack, msg)
            assigned.append((next_id, msg))
            next_id += 1
        self._types["FMT"] = (bytes((HEAD_BYTE1, HEAD_BYTE2, FORMAT_MSG_TYPE)),
                              FMT_MESSAGE.struct.pack, FMT_MESSAGE)
        return assigned

    def _write_headers(self, all_messages: list[tuple[int, LogMessage]]) -> None:
        """FMT for every type (FMT first), then UNIT, MULT, and FMTU per type.

        pymavlink's indexers apply an FMTU when they meet it, so the UNIT and
        MULT tables come before the first FMTU.
        """
        for type_id, msg in all_messages:
            self.write("FMT", type_id, msg.length, msg.name, msg.format, msg.labels)
        for unit_id, label in UNITS.items():
            self.write("UNIT", 0, ord(unit_id), label)
        for mult_id, mult in MULTIPLIERS.items():
            self.write("MULT", 0, ord(mult_id), mult)
        for type_id, msg in all_messages:
            self.write("FMTU", 0, type_id, msg.unit_ids, msg.mult_ids)

    # -------------------------------------------------------------- hot path
    def write(self, name: str, *values: object) -> None:
        """Append one record of type ``name``; values in field order.

        Raises KeyError for an unknown name and ValueError for values that do
        not fit the format (programming errors); never raises on I/O.
        """
        hdr, pack, msg = self._types[name]
        if self._file is None:
            return
        try:
            self._buf += hdr + pack(*values)
        except struct.error:
            if not msg.needs_encoding:
                raise ValueError(f"{name}: values {values!r} do not fit {msg.format!r}") from None
            try:
                self._buf += hdr + pack(*msg.encode_values(values))
            except struct.error as exc:
                raise ValueError(f"{name}: {exc}") from None
        if len(self._buf) >= self._threshold:
            self.flush()

    def write_msg(self, time_us: int, text: str) -> None:
        """A MSG record (text, cut to 64 bytes), as a STATUSTEXT copy."""
        self.write("MSG", time_us, _encode_text(text, 64))

    def write_parm(self, time_us: int, name: str, value: float,
                   default: float | None = None) -> None:
        """A PARM record; ``default`` None is logged as NaN (unknown)."""
        self.write("PARM", time_us, _encode_text(name, 16), value,
                   math.nan if default is None else default)

    # ------------------------------------------------------------------ I/O
    def flush(self) -> None:
        """Hand the buffered records to the file; on OSError stop logging."""
        if self._file is None or not self._buf:
            return
        try:
            self._file.write(self._buf)
            self._file.flush()
        except OSError as exc:
            self._stop(f"log write failed: {exc.strerror or exc}")
            return
        self.bytes_written += len(self._buf)
        self._buf.clear()

    def close(self) -> None:
        """Flush and close; further writes are ignored."""
        if self._file is None:
            return
        self.flush()
        if self._file is not None:
            try:
                self._file.close()
            except OSError as exc:
                self.stopped_reason = f"log close failed: {exc.strerror or exc}"
            self._file = None

    def _stop(self, reason: str) -> None:
        self.stopped_reason = reason
        self._buf.clear()
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass  # the data that could not be written is lost either way
            self._file = None

    @property
    def active(self) -> bool:
        """True while records are being accepted."""
        return self._file is not None

    def message_types(self) -> dict[str, LogMessage]:
        """Name -> LogMessage of every type in this log."""
        return {name: entry[2] for name, entry in self._types.items()}

    def __enter__(self) -> DataFlashLogger:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
