"""RC command files: the simulated receiver's channel values over time.

Two sources give the same thing, a piecewise-constant PWM value per channel:

- CSV text (SPEC section 9): a ``time_s`` column then any subset of
  ``ch1``..``ch16``, one row per change, empty cells keeping the previous
  value.  Every violation raises :class:`RcFileError` naming ``file:line``,
  lines counted from 1 over the physical file.
- A MAVLink telemetry log (``.tlog``): RC_CHANNELS, RC_CHANNELS_RAW and
  RC_CHANNELS_OVERRIDE replayed on the log's own timeline (time 0 is the
  first such message).  Overrides sit on top of the received values with
  MAVLink semantics: in ch1..8, 0 releases the channel and UINT16_MAX leaves
  it unchanged; in ch9..18, 0 and UINT16_MAX leave it unchanged and
  UINT16_MAX-1 releases it.  UINT16_MAX in RC_CHANNELS(_RAW) marks an unused
  channel.

A channel that was never given a value reads 0.
"""

from __future__ import annotations

import bisect
import math
import re
from collections.abc import Sequence
from pathlib import Path

NUM_CHANNELS = 16
PWM_MIN_US = 800
PWM_MAX_US = 2200
UINT16_MAX = 65535

_CHANNEL_COLUMN = re.compile(r"ch([1-9]|1[0-6])\Z")
_INTEGER = re.compile(r"[+-]?[0-9]+\Z")
_RC_TYPES = ["RC_CHANNELS", "RC_CHANNELS_RAW", "RC_CHANNELS_OVERRIDE"]


class RcFileError(ValueError):
    """A bad RC command file; ``str()`` is ``"path:line: message"``."""

    def __init__(self, path: str | Path, line: int, message: str) -> None:
        self.path = str(path)
        self.line = line
        self.message = message
        super().__init__(f"{self.path}:{line}: {message}")

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.message}"


class RcScript:
    """PWM values of 16 channels (us, 0 = never set) held between change times.

    Parameters
    ----------
    times_s : sequence of float
        Change times in seconds, non-decreasing.  Of rows with the same
        time, the last one wins.
    frames : sequence of 16-int sequences
        The complete channel state from each change time on.
    """

    __slots__ = ("_times", "_frames", "_cursor")

    def __init__(self, times_s: Sequence[float], frames: Sequence[Sequence[int]]) -> None:
        if len(times_s) != len(frames):
            raise ValueError("times_s and frames differ in length")
        if any(b < a for a, b in zip(times_s, times_s[1:])):
            raise ValueError("times_s must be non-decreasing")
        if any(len(f) != NUM_CHANNELS for f in frames):
            raise ValueError(f"every frame needs {NUM_CHANNELS} channels")
        self._times = [float(t) for t in times_s]
        self._frames = [tuple(int(v) for v in f) for f in frames]
        self._cursor = -1  # index of the row in force at the last query

    @property
    def duration_s(self) -> float:
        """Time of the last change (0 for an empty script)."""
        return self._times[-1] if self._times else 0.0

    def __len__(self) -> int:
        return len(self._times)

    def channels_at(self, time_s: float) -> list[int]:
        """The 16 channel values in force at ``time_s``.

        Queries are O(1) amortised when time increases (a cursor walks the
        rows); a query back in time falls back to a binary search.
        """
        times = self._times
        i = self._cursor
        if i >= 0 and time_s < times[i]:
            i = bisect.bisect_right(times, time_s) - 1
        else:
            last = len(times) - 1
            while i < last and times[i + 1] <= time_s:
                i += 1
        self._cursor = i
        if i < 0:
            return [0] * NUM_CHANNELS
        return list(self._frames[i])


def load_rc_file(path: str | Path) -> RcScript:
    """Load a CSV RC command file, or a ``.tlog`` (by suffix)."""
    path = Path(path)
    if path.suffix.lower() == ".tlog":
        return _load_tlog(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RcFileError(path, 1, f"cannot read: {exc.strerror or exc}") from None
    return parse_rc_csv(data, path)


def parse_rc_csv(data: bytes, path: str | Path = "<rc>") -> RcScript:
    """Parse CSV RC command text (SPEC section 9); ``path`` names it in errors."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        bad_line = data.count(b"\n", 0, exc.start) + 1
        raise RcFileError(path, bad_line, "not UTF-8 text") from None

    columns: list[int] | None = None  # channel index (0-based) of each column after time_s
    state = [0] * NUM_CHANNELS
    times: list[float] = []
    frames: list[tuple[int, ...]] = []
    prev_time = -math.inf
    for lineno, raw in enumerate(text.split("\n"), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        if columns is None:
            columns = _parse_header(cells, lineno, path)
            continue
        if len(cells) != len(columns) + 1:
            raise RcFileError(path, lineno,
                              f"expected {len(columns) + 1} cells, got {len(cells)}")
        time_s = _parse_time(cells[0], lineno, path)
        if time_s < prev_time:
            raise RcFileError(path, lineno,
                              f"time_s {cells[0]} is before the previous row's {prev_time:g}")
        prev_time = time_s
        for chan, cell in zip(columns, cells[1:]):
            if cell:
                state[chan] = _parse_pwm(cell, chan, lineno, path)
        times.append(time_s)
        frames.append(tuple(state))
    if columns is None:
        raise RcFileError(path, 1, "missing header row 'time_s,ch1,...'")
    return RcScript(times, frames)


def _parse_header(cells: list[str], lineno: int, path) -> list[int]:
    if cells[0] != "time_s":
        if _is_number(cells[0]):
            raise RcFileError(path, 1, f"missing header row 'time_s,ch1,...' "
                                       f"(line {lineno} is data)")
        raise RcFileError(path, lineno, f"first column must be 'time_s', got '{cells[0]}'")
    seen = {"time_s"}
    columns = []
    for cell in cells[1:]:
        if cell in seen:
            raise RcFileError(path, lineno, f"duplicate column '{cell}'")
        match = _CHANNEL_COLUMN.match(cell)
        if not match:
            raise RcFileError(path, lineno, f"unknown column '{cell}' (expected ch1..ch16)")
        seen.add(cell)
        columns.append(int(match.group(1)) - 1)
    return columns


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _parse_time(cell: str, lineno: int, path) -> float:
    if not cell:
        raise RcFileError(path, lineno, "time_s is empty")
    try:
        time_s = float(cell)
    except ValueError:
        raise RcFileError(path, lineno, f"time_s '{cell}' is not a number") from None
    if not math.isfinite(time_s):
        raise RcFileError(path, lineno, f"time_s '{cell}' is not finite")
    if time_s < 0.0:
        raise RcFileError(path, lineno, f"time_s {cell} is negative")
    return time_s


def _parse_pwm(cell: str, chan: int, lineno: int, path) -> int:
    if not _INTEGER.match(cell):
        raise RcFileError(path, lineno, f"ch{chan + 1} '{cell}' is not an integer PWM value")
    value = int(cell)
    if not PWM_MIN_US <= value <= PWM_MAX_US:
        raise RcFileError(path, lineno,
                          f"ch{chan + 1} {value} outside {PWM_MIN_US}-{PWM_MAX_US} us")
    return value


def _load_tlog(path: Path) -> RcScript:
    """Replay the RC messages of a MAVLink telemetry log.

    The file is read with pymavlink's plain log reader (``mavlogfile``,
    what ``mavlink_connection`` picks for a log) so that no path is ever
    mistaken for a network address or an executable.
    """
    from pymavlink import mavutil

    try:
        log = mavutil.mavlogfile(str(path), robust_parsing=True)
    except OSError as exc:
        raise RcFileError(path, 1, f"cannot read: {exc.strerror or exc}") from None
    radio = [0] * NUM_CHANNELS
    override = [0] * NUM_CHANNELS  # 0 = not overridden
    times: list[float] = []
    frames: list[tuple[int, ...]] = []
    t0 = None
    last_t = 0.0
    try:
        while True:
            msg = log.recv_match(type=_RC_TYPES)
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "RC_CHANNELS":
                _apply_received(radio, msg, 0, NUM_CHANNELS)
            elif kind == "RC_CHANNELS_RAW":
                if msg.port > 1:
                    continue
                _apply_received(radio, msg, 8 * msg.port, 8)
            else:
                _apply_override(override, msg)
            if t0 is None:
                t0 = msg._timestamp
            last_t = max(last_t, msg._timestamp - t0)  # a clock step back holds the time
            frame = tuple(o or r for o, r in zip(override, radio))
            if frames and frame == frames[-1]:
                continue
            times.append(last_t)
            frames.append(frame)
    finally:
        log.close()
    if t0 is None:
        raise RcFileError(path, 1, "no RC_CHANNELS, RC_CHANNELS_RAW or "
                                   "RC_CHANNELS_OVERRIDE messages in the log")
    return RcScript(times, frames)


def _apply_received(radio: list[int], msg, first: int, count: int) -> None:
    """RC_CHANNELS(_RAW) values from channel ``first``; UINT16_MAX = unused."""
    for k in range(count):
        if first + k >= NUM_CHANNELS:
            break
        value = getattr(msg, f"chan{k + 1}_raw")
        if value != UINT16_MAX:
            radio[first + k] = value


def _apply_override(override: list[int], msg) -> None:
    """RC_CHANNELS_OVERRIDE with MAVLink's ignore/release values."""
    for k in range(NUM_CHANNELS):
        value = getattr(msg, f"chan{k + 1}_raw", 0)
        if k < 8:
            if value == UINT16_MAX:
                continue
            override[k] = value  # 0 releases the channel
        elif value == UINT16_MAX - 1:
            override[k] = 0
        elif value not in (0, UINT16_MAX):
            override[k] = value
