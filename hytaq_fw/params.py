"""Parameters: declarations, the run-time table, defaults files and the store.

Like ArduPilot's AP_Param: every parameter is declared once next to the code
that owns it (`param(...)` gives a `ParamDef`), the vehicle gathers the
declarations into one `ParamTable` whose indices are fixed by name order, the
defaults come from the declarations and from `.parm`/`.param` files, and the
values changed at run time persist in `STATE_DIR/eeprom.parm` (`ParamStore`).

REAL32 values are kept as the firmware's float32 would hold them, written as
the shortest decimal that survives the float32 round trip (0.1 stays 0.1, and
0.1 received as a float32 from a ground station is 0.1 again). The value of
an integer parameter is always a plain `int`, of a REAL32 one always a
`float`; `ParamTable.get_int` and `get_float` say so to the type checker.
"""

from __future__ import annotations

import enum
import errno
import math
import numbers
import os
import re
import struct
from collections import ChainMap
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TypeAlias, TypeGuard

from .atomic_file import fsync_dir, write_atomically
from .enums import Severity
from .param_checks import ParamCheck

__all__ = [
    "ParamValue",
    "ParamType",
    "ParamDef",
    "param",
    "ParamTable",
    "ParamError",
    "ParamFileError",
    "parse_param_file",
    "ParamStore",
    "render_param_reference",
]


class ParamType(enum.IntEnum):
    """Storage type of a parameter; the values are MAVLink's MAV_PARAM_TYPE."""

    UINT8 = 1
    INT8 = 2
    UINT16 = 3
    INT16 = 4
    UINT32 = 5
    INT32 = 6
    REAL32 = 9


_INT_LIMITS = {
    ParamType.UINT8: (0, 0xFF),
    ParamType.INT8: (-0x80, 0x7F),
    ParamType.UINT16: (0, 0xFFFF),
    ParamType.INT16: (-0x8000, 0x7FFF),
    ParamType.UINT32: (0, 0xFFFFFFFF),
    ParamType.INT32: (-0x80000000, 0x7FFFFFFF),
}
_FLT32_MAX = 3.4028234663852886e38
_F32 = struct.Struct("<f")
_NAME_RE = re.compile(r"[A-Z][A-Z0-9_]{0,15}\Z")
_NUMBER_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")
_SEPARATORS_RE = re.compile(r"[\s,=]+")
_GROUP_RE = re.compile(r"[A-Z]+")

#: A parameter's value: an `int` for the integer types, a `float` for REAL32.
ParamValue: TypeAlias = float | int


class ParamError(ValueError):
    """A parameter value or declaration was refused (message names the parameter)."""


class ParamFileError(ValueError):
    """A parameter file could not be used; `str()` is ``path:line: message``.

    `line` is 1-based; 0 means the file as a whole (unreadable, for instance).
    """

    def __init__(self, path: str | os.PathLike[str], line: int, message: str) -> None:
        self.path = path
        self.line = line
        self.message = message
        super().__init__(f"{path}:{line}: {message}")


def _float32(value: float) -> float:
    """`value` rounded to the nearest float32, as a Python float."""
    rounded: float = _F32.unpack(_F32.pack(value))[0]
    return rounded


def _canonical_real32(value: float) -> float:
    """The shortest decimal that rounds to the same float32 as `value`.

    Six significant digits always suffice when any shorter decimal does, and
    nine always suffice.
    """
    f32 = _float32(value)
    for digits in (6, 7, 8):
        candidate = float(f"{f32:.{digits}g}")
        if _float32(candidate) == f32:
            return candidate
    return float(f"{f32:.9g}")


def _fmt(value: ParamValue) -> str:
    """Readable exact form of a value for messages and documents."""
    if isinstance(value, float):
        if value.is_integer() and abs(value) < 1e15:
            return str(int(value))
        return repr(value)
    return str(value)


def _is_real(value: object) -> TypeGuard[float]:
    """Whether `value` is a real number (an int, a float...) and not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True, slots=True)
class ParamDef:
    """Declaration of one parameter (ArduPilot's @Param block).

    `values` are the enum labels (ArduPilot @Values) as ``(value, label)``.
    Construction validates the declaration and raises `ParamError`; REAL32
    numbers are stored in their float32 canonical form.
    """

    name: str
    ptype: ParamType
    default: ParamValue
    minimum: float
    maximum: float
    units: str
    description: str
    values: tuple[tuple[int, str], ...] = ()
    #: A change takes effect only after a reboot (the vehicle says so when it is set).
    reboot_required: bool = False

    def __post_init__(self) -> None:
        name = self.name
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise ParamError(
                f"{name!r}: a parameter name is 1-16 characters of A-Z, 0-9 and _, "
                "starting with a letter"
            )
        try:
            ptype = ParamType(self.ptype)
        except ValueError:
            raise ParamError(f"{name}: unknown parameter type {self.ptype!r}") from None
        lo, hi = self.minimum, self.maximum
        if not (_is_real(lo) and _is_real(hi) and math.isfinite(lo) and math.isfinite(hi)):
            raise ParamError(f"{name}: range {lo!r} .. {hi!r} must be two finite numbers")
        if lo > hi:
            raise ParamError(f"{name}: empty range {_fmt(lo)} .. {_fmt(hi)}")
        default = self.default
        if ptype is ParamType.REAL32:
            if lo < -_FLT32_MAX or hi > _FLT32_MAX:
                raise ParamError(f"{name}: range {_fmt(lo)} .. {_fmt(hi)} exceeds float32")
            if not (_is_real(default) and math.isfinite(default)):
                raise ParamError(f"{name}: default {default!r} is not a finite number")
            lo, hi = _canonical_real32(lo), _canonical_real32(hi)
            default = _canonical_real32(default)
        else:
            type_lo, type_hi = _INT_LIMITS[ptype]
            if lo < type_lo or hi > type_hi:
                raise ParamError(
                    f"{name}: range {_fmt(lo)} .. {_fmt(hi)} exceeds {ptype.name} "
                    f"({type_lo} .. {type_hi})"
                )
            if not isinstance(default, int) or isinstance(default, bool):
                raise ParamError(f"{name}: default {default!r} of an {ptype.name} must be an int")
            default = int(default)  # a plain int, not an IntEnum member
        if not lo <= default <= hi:
            raise ParamError(
                f"{name}: default {_fmt(default)} outside range {_fmt(lo)} .. {_fmt(hi)}"
            )
        if not isinstance(self.units, str):
            raise ParamError(f"{name}: units must be a string")
        if not isinstance(self.description, str) or not self.description.strip() or (
            "\n" in self.description
        ):
            raise ParamError(f"{name}: the description must be one non-empty line")
        values = tuple((v, label) for v, label in self.values)
        seen: set[int] = set()
        for v, label in values:
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi or v in seen:
                raise ParamError(f"{name}: enum value {v!r} is not a new int inside the range")
            if not isinstance(label, str) or not label.strip():
                raise ParamError(f"{name}: enum value {v} needs a label")
            seen.add(v)
        object.__setattr__(self, "ptype", ptype)
        object.__setattr__(self, "minimum", lo)
        object.__setattr__(self, "maximum", hi)
        object.__setattr__(self, "default", default)
        object.__setattr__(self, "values", values)

    def coerce(self, value: object, source: str = "") -> ParamValue:
        """`value` converted to this parameter's type, or `ParamError`.

        Integer types take integral numbers only and give a plain `int` (3.0
        is 3, as ArduPilot casts a PARAM_SET's float; 3.5 is refused); REAL32
        takes any finite number and gives the `float` of its float32
        canonical form. Values outside the range, NaN and infinities are
        refused.
        """
        problem = None
        result: ParamValue = 0
        if not _is_real(value):
            problem = "is not a number"
        else:
            try:
                x = float(value)
            except OverflowError:
                x = math.inf
            if not math.isfinite(x):
                problem = "is not a finite number"
            elif self.ptype is ParamType.REAL32:
                if abs(x) > _FLT32_MAX:
                    problem = "is out of range"
                else:
                    result = _canonical_real32(x)
            elif isinstance(value, int):
                result = int(value)
            elif not x.is_integer():
                problem = f"is not an integer ({self.ptype.name})"
            else:
                result = int(x)
        if problem is None and not self.minimum <= result <= self.maximum:
            problem = "is out of range"
        if problem is not None:
            shown = _fmt(value) if _is_real(value) else repr(value)
            origin = f" (from {source})" if source else ""
            raise ParamError(
                f"{self.name}: {shown} {problem} (range {_fmt(self.minimum)} .. "
                f"{_fmt(self.maximum)}){origin}"
            )
        return result


def param(
    name: str,
    ptype: ParamType,
    default: ParamValue,
    lo: float,
    hi: float,
    units: str,
    description: str,
    values: Iterable[tuple[int, str]] = (),
    *,
    reboot_required: bool = False,
) -> ParamDef:
    """Declare a parameter; raises `ParamError` for an invalid declaration.

    Parameters
    ----------
    name : ArduPilot-style name, at most 16 characters of ``[A-Z0-9_]``.
    ptype : storage type; integer types need an int default.
    default : value when neither a defaults file nor the store says otherwise.
    lo, hi : accepted range, inclusive.
    units : unit symbol as ArduPilot's @Units ("m/s", "Hz", "PWM"), or "".
    description : one line saying what it does.
    values : enum labels, ``[(0, "Disabled"), (1, "Enabled")]``.
    reboot_required : a change takes effect only after a reboot.
    """
    return ParamDef(name, ptype, default, lo, hi, units, description, tuple(values),
                    reboot_required)


class ParamTable:
    """All of the vehicle's parameters: definitions, defaults, current values.

    Indices follow name order, so they are stable for a given set of
    parameters as ArduPilot's are. The hot path reads `values` directly; every
    change goes through `set` (or `set_default`) and is announced to listeners.
    An integer parameter's value is an `int` and a REAL32's a `float`, so
    `values["X"]` of an integer parameter can index and count; code that
    needs the exact type from the checker too uses `get_int`/`get_float`.
    """

    __slots__ = ("values", "names", "_defs", "_index", "_defaults", "_user_set", "_listeners",
                 "_checks")

    def __init__(self, defs: Iterable[ParamDef]) -> None:
        by_name: dict[str, ParamDef] = {}
        for d in defs:
            if d.name in by_name:
                raise ParamError(f"{d.name}: declared twice")
            by_name[d.name] = d
        self.names: tuple[str, ...] = tuple(sorted(by_name))
        self._defs = {n: by_name[n] for n in self.names}
        self._index = {n: i for i, n in enumerate(self.names)}
        self._defaults: dict[str, ParamValue] = {n: d.default for n, d in self._defs.items()}
        self.values: dict[str, ParamValue] = dict(self._defaults)
        self._user_set: set[str] = set()
        self._listeners: list[Callable[[str, ParamValue], None]] = []
        self._checks: dict[str, list[ParamCheck]] = {}

    def __len__(self) -> int:
        return len(self.names)

    def __contains__(self, name: object) -> bool:
        return name in self._defs

    def _def(self, name: str) -> ParamDef:
        try:
            return self._defs[name]
        except KeyError:
            raise ParamError(f"{name}: unknown parameter") from None

    def index_of(self, name: str) -> int:
        """Index of `name` (PARAM_VALUE.param_index)."""
        self._def(name)
        return self._index[name]

    def name_at(self, index: int) -> str:
        """Name of the parameter at `index`."""
        if not 0 <= index < len(self.names):
            raise ParamError(f"index {index}: no such parameter (0 .. {len(self.names) - 1})")
        return self.names[index]

    def definition(self, name: str) -> ParamDef:
        """The declaration of `name`."""
        return self._def(name)

    def default(self, name: str) -> ParamValue:
        """Current default of `name` (the declaration's, or a defaults file's)."""
        self._def(name)
        return self._defaults[name]

    def get(self, name: str) -> ParamValue:
        """Current value of `name`."""
        self._def(name)
        return self.values[name]

    def get_int(self, name: str) -> int:
        """Current value of the integer parameter `name`; `ParamError` for a REAL32."""
        value = self.get(name)
        if not isinstance(value, int):
            raise ParamError(f"{name}: a REAL32 parameter, read with get_float")
        return value

    def get_float(self, name: str) -> float:
        """Current value of the REAL32 parameter `name`; `ParamError` for an integer one."""
        value = self.get(name)
        if isinstance(value, int):
            raise ParamError(f"{name}: an {self._defs[name].ptype.name} parameter, "
                             "read with get_int")
        return value

    def set(self, name: str, value: object, *, source: str = "") -> ParamValue:
        """Change a value at run time and return what is now stored.

        Refuses (with `ParamError`, the value unchanged) unknown names, values
        that are not numbers, NaN/inf, out-of-range values and non-integral
        values of integer parameters. `source` says where the value came from
        and appears in error messages. Listeners hear of actual changes only.
        """
        if name not in self._defs:
            origin = f" (from {source})" if source else ""
            raise ParamError(f"{name}: unknown parameter, value {value!r} ignored{origin}")
        new = self._defs[name].coerce(value, source)
        problem = self._conflict(ChainMap({name: new}, self.values), {name})
        if problem is not None:
            raise ParamError(f"{problem}{f' (from {source})' if source else ''}")
        self._user_set.add(name)
        self._store(name, new)
        return new

    def set_default(self, name: str, value: object) -> None:
        """Change the default of `name` (from a defaults file).

        The value follows unless it was set at run time (or from the store).
        """
        new = self._def(name).coerce(value)
        self._defaults[name] = new
        if name not in self._user_set:
            self._store(name, new)

    def _store(self, name: str, new: ParamValue) -> None:
        if self.values[name] != new:
            self.values[name] = new
            for listener in self._listeners:
                listener(name, new)

    def add_listener(self, fn: Callable[[str, ParamValue], None]) -> None:
        """Call ``fn(name, value)`` after every change of a value."""
        self._listeners.append(fn)

    # --- rules between parameters (`param_checks`) --------------------------

    def add_checks(self, checks: Iterable[ParamCheck]) -> None:
        """Rules every change must keep from now on (the values already there are not judged)."""
        for check in checks:
            for name in check.names:
                self._def(name)
                self._checks.setdefault(name, []).append(check)

    def _conflict(self, values: Mapping[str, float | int], changed: Iterable[str]) -> str | None:
        """The first rule about a `changed` name that `values` break, as text; None if none."""
        for name in changed:
            for check in self._checks.get(name, ()):
                problem = check.problem(values)
                if problem is not None:
                    return problem
        return None

    def load_defaults(self, path: str | os.PathLike[str]) -> list[str]:
        """Apply a `.parm`/`.param` file as defaults; later lines win.

        The whole file is checked before anything is applied: a bad line or
        value, or values that break a rule between parameters once the file
        is applied, raise `ParamFileError` naming the (last such) line. Names
        the vehicle does not have are ignored, as ArduPilot does (so a full
        parameter dump from another vehicle loads); they come back as warning
        strings.
        """
        entries = parse_param_file(path)
        warnings = []
        checked: dict[str, float | int] = {}
        line_of: dict[str, int] = {}
        for name, value, line in entries:
            if name not in self._defs:
                warnings.append(f"{path}:{line}: unknown parameter {name} ignored")
                continue
            try:
                checked[name] = self._defs[name].coerce(value)
            except ParamError as err:
                raise ParamFileError(path, line, str(err)) from None
            line_of[name] = line
        after = ChainMap({n: v for n, v in checked.items() if n not in self._user_set}, self.values)
        for name in sorted(checked, key=line_of.__getitem__):
            for check in self._checks.get(name, ()):
                problem = check.problem(after)
                if problem is not None:
                    line = max(line_of.get(n, 0) for n in check.names)
                    raise ParamFileError(path, line, problem)
        for name, value in checked.items():
            self.set_default(name, value)
        return warnings

    def changed_from_default(self) -> dict[str, ParamValue]:
        """Values that differ from their defaults, in index order."""
        defaults = self._defaults
        return {n: v for n, v in self.values.items() if v != defaults[n]}

    @staticmethod
    def as_float(ptype: ParamType, value: ParamValue) -> float:
        """The float32 that ArduPilot puts in PARAM_VALUE.param_value (a C cast)."""
        return _float32(float(value))


#: File text quoted in a message is cut to this many characters, so that a
#: warning about a huge line still fits a few STATUSTEXT chunks.
QUOTE_MAX_CHARS = 24


def _quote(text: str) -> str:
    """`text` quoted in ASCII (escapes for the rest), cut to QUOTE_MAX_CHARS characters."""
    shown = ascii(text[:QUOTE_MAX_CHARS + 1])[1:-1]
    if len(shown) > QUOTE_MAX_CHARS:
        return f"'{shown[:QUOTE_MAX_CHARS]}'..."
    return f"'{shown}'"


def _parse_line(text: str) -> tuple[str, float] | str | None:
    """One line: None if blank or comment, ``(name, value)``, or a reason string."""
    text = text.split("#", 1)[0].strip()
    if not text:
        return None
    fields = [f for f in _SEPARATORS_RE.split(text) if f]
    if not fields:
        return f"no parameter name, only separators {_quote(text)}"
    name = fields[0]
    if not _NAME_RE.match(name):
        return f"bad parameter name {_quote(name)}"
    if len(fields) < 2:
        return f"{name}: missing value"
    if len(fields) > 2:
        return f"{name}: unexpected text after the value: {_quote(' '.join(fields[2:]))}"
    value = float(fields[1]) if _NUMBER_RE.match(fields[1]) else math.inf
    if not math.isfinite(value):  # not a number, or one too large for a float (1e999)
        return f"{name}: value {_quote(fields[1])} is not a finite number"
    return name, value


def parse_param_file(path: str | os.PathLike[str]) -> list[tuple[str, float, int]]:
    """Read a parameter file into ``(name, value, line)`` entries, in file order.

    Accepts ArduPilot `.parm` lines (``NAME VALUE``, ``NAME,VALUE`` or
    ``NAME=VALUE``, any whitespace around the separator) and Mission Planner
    `.param` files (``NAME,VALUE``, CRLF); ``#`` starts a comment anywhere.
    Anything else raises `ParamFileError` with the line number.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise ParamFileError(path, 0, f"cannot read: {err.strerror or err}") from None
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    entries = []
    for number, raw in enumerate(data.split(b"\n"), start=1):
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ParamFileError(path, number, "not a text line") from None
        parsed = _parse_line(text)
        if isinstance(parsed, str):
            raise ParamFileError(path, number, parsed)
        if parsed is not None:
            entries.append((parsed[0], parsed[1], number))
    return entries


#: Errors a save can recover from by giving up the store's reserve: out of
#: file descriptors (process or system) or of disk space (device or quota).
_RESERVE_ERRORS = frozenset({errno.EMFILE, errno.ENFILE, errno.ENOSPC, errno.EDQUOT})


class ParamStore:
    """The persistent store (`eeprom.parm`): values that differ from defaults.

    Listens to the table; `poll` writes a change within 0.5 s of simulated
    time (at most one write per 0.5 s under a flood). Writes are atomic
    (temporary file, fsync, rename): a crash leaves either the old or the new
    store, never a mixture, and the next `load` removes the temporary files
    a crash left.

    Like the board's EEPROM, the store does not share its resources with the
    rest of the firmware: from `load` (the boot) it holds a reserve file,
    ``.eeprom.parm.reserve``, open: one file descriptor and RESERVE_BYTES of
    disk set aside. When a save fails for want of descriptors or of space
    (ground-station clients, a log that filled the disk), the reserve is
    given up, the save tried again, and the reserve taken back. A save that
    still fails keeps the old store and the change pending, is retried at
    the write interval, and is reported (`poll`, `error`): the value is live
    but not stored.
    """

    WRITE_INTERVAL_S = 0.5
    #: While saves keep failing, the ground station is told again this often.
    REPORT_INTERVAL_S = 30.0
    #: Disk kept for the store: more than two copies of a store in which
    #: every parameter differs from its default.
    RESERVE_BYTES = 64 * 1024
    HEADER = "# HyTAQ stored parameters: values changed from their defaults\n"

    def __init__(self, table: ParamTable, path: Path) -> None:
        self.table = table
        self.path = Path(path)
        self.dirty = False
        #: Why the last save failed; None while the store holds every live value.
        self.error: str | None = None
        self._on_disk: str | None = None
        self._last_write_s: float | None = None
        self._reported: tuple[str, float] | None = None  # (error, simulated time) last reported
        self._corrupt_in_place = False  # a corrupt store that could not be moved aside yet
        self._reserve_fd: int | None = None
        self._reserve_path = self.path.with_name(f".{self.path.name}.reserve")
        table.add_listener(self._on_change)

    def _on_change(self, name: str, value: ParamValue) -> None:
        self.dirty = True

    def mark_dirty(self) -> None:
        """Ask for a write at the next due `poll` (or `flush`)."""
        self.dirty = True

    # --- boot -------------------------------------------------------------

    def load(self) -> list[str]:
        """Apply the stored values; return warnings to send as STATUSTEXT.

        Unknown names and refused values are skipped with a warning (values
        that only make sense together are applied in as many rounds as they
        need). A store that cannot be parsed is renamed to
        ``eeprom.parm.corrupt-N`` and none of it is applied; if it cannot be
        renamed (a read-only directory) the vehicle still starts on defaults,
        and the rename is tried again before the first save overwrites it.
        """
        self._remove_leftover_temp_files()
        try:
            return self._load()
        finally:
            # Taken last: at a reboot with every descriptor in use, the one the old
            # store's reserve freed is what reads the store.
            self._take_reserve()

    def _load(self) -> list[str]:
        label = self.path.name
        if not self.path.exists():
            self._on_disk = self.HEADER
            return []
        try:
            entries = parse_param_file(self.path)
        except ParamFileError as err:
            self._on_disk = self.HEADER
            problem = f"{label} corrupt (line {err.line}: {err.message})"
            try:
                aside = self._move_corrupt_aside()
            except OSError as move_err:
                self._corrupt_in_place = True
                return [f"{problem}; cannot move it aside ({move_err.strerror or move_err}), "
                        "using defaults"]
            return [f"{problem}; moved to {aside}, using defaults"]
        warnings = []
        pending: list[tuple[str, float, int]] = []
        for name, value, line in entries:
            if name in self.table:
                pending.append((name, value, line))
            else:
                warnings.append(f"{label}:{line}: unknown parameter {name} ignored")
        while pending:
            refused = []
            for name, value, line in pending:
                try:
                    self.table.set(name, value, source=f"{label}:{line}")
                except ParamError as err:
                    refused.append((name, value, line, err))
            if len(refused) == len(pending):
                warnings += [f"{err}; skipped" for *_, err in refused]
                break
            pending = [(name, value, line) for name, value, line, _ in refused]
        try:
            self._on_disk = self.path.read_text(encoding="utf-8")
        except OSError:
            self._on_disk = None  # not known: the next change rewrites it
        self.dirty = False
        return warnings

    def _move_corrupt_aside(self) -> str:
        """Rename the store to the first free ``eeprom.parm.corrupt-N``; returns that name."""
        n = 1
        while (aside := self.path.with_name(f"{self.path.name}.corrupt-{n}")).exists():
            n += 1
        os.rename(self.path, aside)
        self._corrupt_in_place = False
        try:
            fsync_dir(self.path.parent)
        except OSError:
            pass  # moved all the same; at worst a crash now brings it back, still corrupt
        return aside.name

    def _remove_leftover_temp_files(self) -> None:
        """Temporary files of a save that a crash interrupted (never a store)."""
        for leftover in self.path.parent.glob(f".{self.path.name}.*.tmp"):
            try:
                leftover.unlink()
            except OSError:
                pass  # a read-only directory: harmless, the store itself is whole

    # --- the reserve --------------------------------------------------------

    def _take_reserve(self) -> None:
        """Hold the reserve file open, with as much of RESERVE_BYTES as the disk gives.

        In a directory where it cannot be created, the directory itself is
        held: the descriptor is still set aside.
        """
        if self._reserve_fd is not None:
            return
        try:
            fd = os.open(self._reserve_path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        except OSError:
            try:
                fd = os.open(self.path.parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
            except OSError:
                return
        else:
            try:
                size = os.fstat(fd).st_size
                if size < self.RESERVE_BYTES:
                    os.pwrite(fd, bytes(self.RESERVE_BYTES - size), size)
            except OSError:
                pass  # a full disk: the reserve is what it could get
        self._reserve_fd = fd

    def _give_up_reserve(self) -> None:
        """Close the reserve and free its disk, for a save that needs them."""
        fd = self._reserve_fd
        if fd is None:
            return
        self._reserve_fd = None
        try:
            os.ftruncate(fd, 0)
        except OSError:
            pass  # the directory held as the reserve: nothing to free
        os.close(fd)

    def close(self) -> None:
        """Save what is pending (see `flush`) and release the reserve (exit, reboot)."""
        self.flush()
        fd, self._reserve_fd = self._reserve_fd, None
        if fd is not None:
            os.close(fd)

    # --- saving -------------------------------------------------------------

    def wipe(self) -> None:
        """Erase the store (``--wipe``); corrupt copies kept aside stay."""
        if self.path.exists():
            self.path.unlink()
            fsync_dir(self.path.parent)
        self._on_disk = self.HEADER

    def render(self) -> str:
        """The store's text for the table's current values."""
        lines = [self.HEADER]
        for name, value in self.table.changed_from_default().items():
            lines.append(f"{name} {value!r}\n")
        return "".join(lines)

    def flush(self) -> bool:
        """Write the store now if anything changed; return whether it wrote.

        Never raises for an I/O error: the old store stays, no temporary
        file is left, the store stays dirty and `error` says why.
        """
        if not self.dirty:
            return False
        text = self.render()
        if text == self._on_disk:
            self.dirty = False
            self.error = None
            return False
        try:
            try:
                self._write(text)
            except OSError as err:
                if err.errno not in _RESERVE_ERRORS or self._reserve_fd is None:
                    raise
                self._give_up_reserve()
                try:
                    self._write(text)
                finally:
                    self._take_reserve()
        except OSError as err:
            self.error = err.strerror or str(err)
            return False
        self._on_disk = text
        self.dirty = False
        self.error = None
        return True

    def _write(self, text: str) -> None:
        """One atomic write of `text`; raises OSError, leaving the old store and no temporary file."""
        directory = self.path.parent
        directory.mkdir(parents=True, exist_ok=True)
        if self._corrupt_in_place:  # a corrupt store is kept, never overwritten
            if self.path.exists():
                self._move_corrupt_aside()
            self._corrupt_in_place = False
        write_atomically(self.path, text, 0o644)

    def poll(self, now_s: float) -> tuple[Severity, str] | None:
        """Flush when due; call often with simulated time.

        Returns a STATUSTEXT for the ground station, or None: an error when a
        save fails (again every REPORT_INTERVAL_S while saves keep failing,
        and at once if the reason changes), and a notice when a save works
        again. Failed saves are retried at the write interval.
        """
        if not self.dirty:
            return None
        last = self._last_write_s
        if last is not None and 0.0 <= now_s - last < self.WRITE_INTERVAL_S:
            return None
        self._last_write_s = now_s
        self.flush()
        reported = self._reported
        if self.error is None:
            self._reported = None
            return None if reported is None else (Severity.INFO, "Param store: saved")
        if reported is not None and reported[0] == self.error and (
                0.0 <= now_s - reported[1] < self.REPORT_INTERVAL_S):
            return None
        self._reported = (self.error, now_s)
        return Severity.ERROR, f"Param store: could not save: {self.error}; values live, not stored"


def _group_of(name: str) -> str:
    """Reference section of a name: its leading letters (RC1_MIN -> RC)."""
    match = _GROUP_RE.match(name)
    return match.group(0) if match else name


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def render_param_reference(defs: Iterable[ParamDef]) -> str:
    """Markdown reference of `defs`: one section and table per name prefix."""
    table = ParamTable(defs)
    groups: dict[str, list[ParamDef]] = {}
    for name in table.names:
        groups.setdefault(_group_of(name), []).append(table.definition(name))
    out = [
        "# Parameter reference\n",
        "\n",
        "Generated by `tools/gen_param_docs.py` from the declarations in `hytaq_fw/`;\n",
        "do not edit by hand. Integer parameters are sent in PARAM_VALUE as a float\n",
        f"cast, as ArduPilot does. {len(table)} parameters.\n",
    ]
    for group, members in groups.items():
        out.append(f"\n## {group}\n\n")
        out.append("| Name | Type | Default | Range | Units | Description | Values |\n")
        out.append("|---|---|---|---|---|---|---|\n")
        for d in members:
            values = ", ".join(f"{v}: {label}" for v, label in d.values)
            out.append(
                f"| `{d.name}` | {d.ptype.name} | {_fmt(d.default)} | "
                f"{_fmt(d.minimum)} .. {_fmt(d.maximum)} | {_cell(d.units)} | "
                f"{_cell(d.description)} | {_cell(values)} |\n"
            )
    return "".join(out)
