"""MAVFTP (FILE_TRANSFER_PROTOCOL): the board's files to ground stations, as ArduPilot.

The server speaks ArduPilot's opcodes and error codes over the 251-byte
FILE_TRANSFER_PROTOCOL payload: a 12-byte header (``seq, session, opcode,
size, req_opcode, burst_complete, padding, offset``) and up to 239 bytes of
data. A reply carries the request's sequence number plus one; a request
repeating the sequence number just answered gets the same reply again
without being run twice (a lost reply is retried that way).

One session at a time, as ArduPilot: OpenFileRO, OpenFileWO and CreateFile
open it under the client's session number; ReadFile, WriteFile,
BurstReadFile and TerminateSession must name it; it closes after
`SESSION_TIMEOUT_US` without a request. A burst read is queued and sent by
`service` in the room the port has left after the other traffic, at most
`BURST_PACKETS_PER_UPDATE` packets per GCS update, so telemetry keeps
flowing; the last packet of a burst has ``burst_complete`` set.

The filesystem is the board's state directory (`Hal.state_dir`): the FTP
root ``/`` is that directory, and a name resolves to a path inside it or is
refused. ``..`` components, names whose real path (after symlinks) leaves
the directory, over-long names and names with NUL bytes are refused
(FileProtected or Fail) and counted in `FtpStats.refused_paths`; nothing
outside is read, written or listed. ``@PARAM/param.pck`` is the parameter
table in ArduPilot's packed format (``?withdefaults=1`` adds the defaults).
"""

from __future__ import annotations

import errno
import io
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, cast

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.gcs.channel import Channel
from hytaq_fw.params import ParamTable, ParamType, ParamValue

# Opcodes (ArduPilot's GCS_FTP).
OP_NONE = 0
OP_TERMINATE_SESSION = 1
OP_RESET_SESSIONS = 2
OP_LIST_DIRECTORY = 3
OP_OPEN_FILE_RO = 4
OP_READ_FILE = 5
OP_CREATE_FILE = 6
OP_WRITE_FILE = 7
OP_REMOVE_FILE = 8
OP_CREATE_DIRECTORY = 9
OP_REMOVE_DIRECTORY = 10
OP_OPEN_FILE_WO = 11
OP_TRUNCATE_FILE = 12
OP_RENAME = 13
OP_CALC_FILE_CRC32 = 14
OP_BURST_READ_FILE = 15
OP_ACK = 128
OP_NACK = 129

# Error codes, the first data byte of a Nack.
ERR_NONE = 0
ERR_FAIL = 1
ERR_FAIL_ERRNO = 2
ERR_INVALID_DATA_SIZE = 3
ERR_INVALID_SESSION = 4
ERR_NO_SESSIONS_AVAILABLE = 5
ERR_EOF = 6
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_EXISTS = 8
ERR_FILE_PROTECTED = 9
ERR_FILE_NOT_FOUND = 10

HEADER = struct.Struct("<HBBBBBBI")
PAYLOAD_BYTES = 251
MAX_DATA_BYTES = PAYLOAD_BYTES - HEADER.size  # 239
#: The longest name: ArduPilot keeps the last data byte for its terminating NUL.
MAX_NAME_BYTES = MAX_DATA_BYTES - 1
SESSION_TIMEOUT_US = 3_000_000
#: Packets of one BurstReadFile before the client is asked to continue.
BURST_PACKETS = 64
#: Burst packets per GCS update at most (at 50 Hz, about 95 kB/s).
BURST_PACKETS_PER_UPDATE = 8
#: A FILE_TRANSFER_PROTOCOL frame at most (MAVLink 2 with a signature).
FRAME_BYTES = 12 + 254 + 13

PARAM_DIR = "@PARAM"
PARAM_FILE = "param.pck"
PARAM_MAGIC = 0x671B
PARAM_MAGIC_DEFAULTS = 0x671C
_PCK_INT8, _PCK_INT16, _PCK_INT32, _PCK_FLOAT = 1, 2, 3, 4
_PCK_FORMATS = {_PCK_INT8: "<b", _PCK_INT16: "<h", _PCK_INT32: "<i", _PCK_FLOAT: "<f"}
_PCK_LIMITS = {_PCK_INT8: 1 << 7, _PCK_INT16: 1 << 15, _PCK_INT32: 1 << 31}
_PCK_TYPE = {ParamType.INT8: _PCK_INT8, ParamType.UINT8: _PCK_INT16, ParamType.INT16: _PCK_INT16,
             ParamType.UINT16: _PCK_INT32, ParamType.INT32: _PCK_INT32,
             ParamType.UINT32: _PCK_INT32, ParamType.REAL32: _PCK_FLOAT}
_PCK_MAX_NAME = 16
_PCK_MAX_COMMON = 15


@dataclass(slots=True)
class FtpStats:
    """Counters of the FTP server: requests handled, Nacks sent, names refused."""

    requests: int = 0
    naks: int = 0
    resent: int = 0
    refused_paths: int = 0
    errors: dict[int, int] = field(default_factory=dict)


class FtpError(Exception):
    """A request that ends in a Nack with `code` (and an errno for FailErrno)."""

    def __init__(self, code: int, errno_value: int = 0) -> None:
        super().__init__(code)
        self.code = code
        self.errno_value = errno_value


def _os_error(exc: OSError) -> FtpError:
    """The Nack for a failed file operation, as ArduPilot maps errno."""
    if exc.errno == errno.ENOENT:
        return FtpError(ERR_FILE_NOT_FOUND)
    if exc.errno == errno.EEXIST:
        return FtpError(ERR_FILE_EXISTS)
    return FtpError(ERR_FAIL_ERRNO, (exc.errno or errno.EIO) & 0xFF)


def _pck_type(ptype: ParamType, value: ParamValue, default: ParamValue) -> int:
    """The packed type of a parameter: its own, or float when an integer does not fit."""
    code = _PCK_TYPE[ptype]
    limit = _PCK_LIMITS.get(code)
    if limit is not None and not all(-limit <= int(v) < limit for v in (value, default)):
        return _PCK_FLOAT
    return code


def pack_params(table: ParamTable, with_defaults: bool) -> bytes:
    """The table as ArduPilot's ``@PARAM/param.pck``, in index order.

    Header ``<HHH``: magic (0x671b, or 0x671c with defaults), the count in
    the file and the table's count. Each entry: a type byte (low nibble
    1 int8, 2 int16, 3 int32, 4 float; high nibble flags, bit 0 "a default
    follows"), a byte of (name length - 1) << 4 | the length of the prefix
    shared with the previous name, the rest of the name, the value, and with
    defaults, the default when it differs from the value.
    """
    out = bytearray(struct.pack("<HHH", PARAM_MAGIC_DEFAULTS if with_defaults else PARAM_MAGIC,
                                len(table), len(table)))
    last = b""
    for index in range(len(table)):
        name = table.name_at(index)
        raw = name.encode("ascii")[:_PCK_MAX_NAME]
        value = table.values[name]
        default = table.default(name)
        code = _pck_type(table.definition(name).ptype, value, default)
        common = 0
        while common < min(len(raw) - 1, len(last), _PCK_MAX_COMMON) and raw[common] == last[common]:
            common += 1
        flags = 1 if with_defaults and value != default else 0
        out += bytes((code | flags << 4, (len(raw) - common - 1) << 4 | common))
        out += raw[common:]
        fmt = _PCK_FORMATS[code]
        convert = float if code == _PCK_FLOAT else int
        out += struct.pack(fmt, convert(value))
        if flags:
            out += struct.pack(fmt, convert(default))
        last = raw
    return bytes(out)


def file_crc32(data: bytes, crc: int = 0) -> int:
    """ArduPilot's ``crc_crc32``: the reflected CRC-32 from a zero seed, no final inversion."""
    return zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


@dataclass(slots=True)
class _Request:
    """One decoded request, with who sent it and on which channel."""

    ch: Channel
    sysid: int
    compid: int
    seq: int
    session: int
    opcode: int
    size: int
    offset: int
    data: bytes


@dataclass(slots=True)
class _Burst:
    """A BurstReadFile in progress: where the next packet reads and its sequence number."""

    request: _Request
    offset: int
    chunk_bytes: int
    seq: int
    packets_left: int


class FtpServer:
    """The MAVFTP server of the board whose files are under `root`."""

    def __init__(self, root: Path, params: ParamTable) -> None:
        self.root = Path(root)
        self.params = params
        self.stats = FtpStats()
        self._file: BinaryIO | None = None
        self._writable = False
        self._session = 0
        self._last_request_us = 0
        self._burst: _Burst | None = None
        # The last reply, to send again when its request is repeated:
        # (channel index, sysid, compid, session, request seq, opcode) -> payload.
        self._last_key: tuple[int, int, int, int, int, int] | None = None
        self._last_reply = b""

    # ---- input -------------------------------------------------------------------------

    def handle(self, ch: Channel, msg: mavlink.MAVLink_file_transfer_protocol_message,
               now_us: int) -> None:
        """A FILE_TRANSFER_PROTOCOL request aimed at this vehicle."""
        raw = bytes(msg.payload)
        if len(raw) < HEADER.size:
            raw = raw.ljust(HEADER.size, b"\0")
        seq, session, opcode, size, _, _, _, offset = HEADER.unpack_from(raw)
        req = _Request(ch, msg.get_srcSystem(), msg.get_srcComponent(), seq, session, opcode,
                       size, offset, raw[HEADER.size:HEADER.size + min(size, MAX_DATA_BYTES)])
        key = (ch.index, req.sysid, req.compid, session, seq, opcode)
        if key == self._last_key and opcode != OP_BURST_READ_FILE:
            self.stats.resent += 1
            self._send(req, self._last_reply)
            return
        self.stats.requests += 1
        self._expire(now_us)
        self._last_request_us = now_us
        self._burst = None
        try:
            if size > MAX_DATA_BYTES:
                raise FtpError(ERR_INVALID_DATA_SIZE)
            reply = self._run(req)
        except FtpError as err:
            reply = self._nack(req, err)
        except OSError as exc:  # a read or seek of the session's file failed
            reply = self._nack(req, _os_error(exc))
        if reply is not None:
            self._last_key = key
            self._last_reply = reply
            self._send(req, reply)

    def _expire(self, now_us: int) -> None:
        """Close a session left idle too long (its client has gone)."""
        if self._file is not None and now_us - self._last_request_us > SESSION_TIMEOUT_US:
            self._close()

    def _close(self) -> None:
        if self._file is not None:
            self._file.close()
        self._file = None
        self._writable = False
        self._burst = None

    def _run(self, req: _Request) -> bytes | None:
        """Run one request; its Ack (None when a burst answers later)."""
        op = req.opcode
        if op == OP_NONE:
            return self._ack(req)
        if op == OP_TERMINATE_SESSION:
            self._check_session(req)
            self._close()
            return self._ack(req)
        if op == OP_RESET_SESSIONS:
            self._close()
            return self._ack(req)
        if op == OP_LIST_DIRECTORY:
            return self._list(req)
        if op in (OP_OPEN_FILE_RO, OP_OPEN_FILE_WO, OP_CREATE_FILE):
            return self._open(req)
        if op == OP_READ_FILE:
            f = self._session_file(req, writable=False)
            f.seek(req.offset)
            data = f.read(min(req.size, MAX_DATA_BYTES) or MAX_DATA_BYTES)
            if not data:
                raise FtpError(ERR_EOF)
            return self._ack(req, data)
        if op == OP_WRITE_FILE:
            f = self._session_file(req, writable=True)
            try:
                f.seek(req.offset)
                f.write(req.data)
                f.flush()
            except OSError as exc:
                raise _os_error(exc) from None
            return self._ack(req)
        if op == OP_BURST_READ_FILE:
            self._session_file(req, writable=False)
            chunk = min(req.size, MAX_DATA_BYTES) or MAX_DATA_BYTES
            self._burst = _Burst(req, req.offset, chunk, (req.seq + 1) & 0xFFFF, BURST_PACKETS)
            return None
        if op in (OP_REMOVE_FILE, OP_CREATE_DIRECTORY, OP_REMOVE_DIRECTORY, OP_TRUNCATE_FILE,
                  OP_RENAME, OP_CALC_FILE_CRC32):
            return self._file_op(req)
        raise FtpError(ERR_UNKNOWN_COMMAND)

    def _check_session(self, req: _Request) -> None:
        if self._file is None or req.session != self._session:
            raise FtpError(ERR_INVALID_SESSION)

    def _session_file(self, req: _Request, writable: bool) -> BinaryIO:
        """The open file of the request's session, opened for reading or writing."""
        self._check_session(req)
        assert self._file is not None
        if writable != self._writable:
            raise FtpError(ERR_FAIL)
        return self._file

    # ---- names -------------------------------------------------------------------------

    def _refuse(self, code: int) -> FtpError:
        self.stats.refused_paths += 1
        return FtpError(code)

    def _name(self, raw: bytes) -> str:
        """A name from request data: one trailing NUL allowed, none inside."""
        if raw.endswith(b"\0"):
            raw = raw[:-1]
        if b"\0" in raw or len(raw) > MAX_NAME_BYTES:
            raise self._refuse(ERR_FAIL)
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise self._refuse(ERR_FAIL) from None

    def _path(self, name: str) -> Path:
        """`name` (``/`` is the state directory) as a path inside it; refused otherwise.

        The real path, after every symlink, must be the directory or below it.
        """
        parts = [p for p in name.replace("\\", "/").split("/") if p not in ("", ".")]
        if ".." in parts:
            raise self._refuse(ERR_FILE_PROTECTED)
        root = Path(os.path.realpath(self.root))
        path = root.joinpath(*parts)
        real = Path(os.path.realpath(path))
        if real != root and root not in real.parents:
            raise self._refuse(ERR_FILE_PROTECTED)
        return path

    @staticmethod
    def _param_query(name: str) -> bool | None:
        """For ``@PARAM/param.pck[?withdefaults=1]``: whether defaults are wanted; else None."""
        path, _, query = name.lstrip("/").partition("?")
        if path != f"{PARAM_DIR}/{PARAM_FILE}":
            return None
        if query not in ("", "withdefaults=0", "withdefaults=1"):
            raise FtpError(ERR_FAIL)
        return query == "withdefaults=1"

    # ---- operations --------------------------------------------------------------------

    def _open(self, req: _Request) -> bytes:
        if self._file is not None:
            raise FtpError(ERR_NO_SESSIONS_AVAILABLE)
        name = self._name(req.data)
        with_defaults = self._param_query(name)
        if with_defaults is not None:
            if req.opcode != OP_OPEN_FILE_RO:
                raise self._refuse(ERR_FILE_PROTECTED)
            f: BinaryIO = io.BytesIO(pack_params(self.params, with_defaults))
        elif name.lstrip("/").startswith("@"):
            raise FtpError(ERR_FILE_NOT_FOUND)
        else:
            path = self._path(name)
            mode = {OP_OPEN_FILE_RO: "rb", OP_OPEN_FILE_WO: "r+b", OP_CREATE_FILE: "wb"}[req.opcode]
            if path.is_dir():
                raise FtpError(ERR_FAIL)
            try:
                f = cast(BinaryIO, open(path, mode))  # the session owns it
            except OSError as exc:
                raise _os_error(exc) from None
        self._file = f
        self._writable = req.opcode != OP_OPEN_FILE_RO
        self._session = req.session
        if req.opcode == OP_OPEN_FILE_RO:
            size = f.seek(0, io.SEEK_END)
            f.seek(0)
            return self._ack(req, struct.pack("<I", size))
        return self._ack(req)

    def _list(self, req: _Request) -> bytes:
        """Entries from index `offset` on, as many as fit: ``F<name>\\t<size>``, ``D<name>``.

        An entry that is neither (a symlink, a device) is ``S`` (skip), as is
        one too long for a reply, so that every index is answered.
        """
        name = self._name(req.data)
        if name.strip("/") == PARAM_DIR:
            size = len(pack_params(self.params, False))
            entries = [f"F{PARAM_FILE}\t{size}".encode()]
        else:
            path = self._path(name)
            try:
                listing = sorted(os.scandir(path), key=lambda e: e.name)
            except OSError as exc:
                raise _os_error(exc) from None
            entries = [f"D{PARAM_DIR}".encode()] if path == Path(os.path.realpath(self.root)) else []
            for entry in listing:
                if entry.is_dir(follow_symlinks=False):
                    entries.append(f"D{entry.name}".encode(errors="replace"))
                elif entry.is_file(follow_symlinks=False):
                    size = entry.stat(follow_symlinks=False).st_size
                    entries.append(f"F{entry.name}\t{size}".encode(errors="replace"))
                else:
                    entries.append(b"S")
        if req.offset >= len(entries):
            raise FtpError(ERR_EOF)
        out = bytearray()
        for entry_bytes in entries[req.offset:]:
            if len(entry_bytes) + 1 > MAX_DATA_BYTES:
                entry_bytes = b"S"
            if len(out) + len(entry_bytes) + 1 > MAX_DATA_BYTES:
                break
            out += entry_bytes + b"\0"
        return self._ack(req, bytes(out))

    def _file_op(self, req: _Request) -> bytes:
        """RemoveFile, CreateDirectory, RemoveDirectory, TruncateFile, Rename, CalcFileCRC32."""
        op = req.opcode
        if op == OP_RENAME:
            old_raw, sep, new_raw = req.data.partition(b"\0")
            if not sep:
                raise FtpError(ERR_FAIL)
            names = [self._name(old_raw), self._name(new_raw)]
        else:
            names = [self._name(req.data)]
        if any(n.lstrip("/").startswith("@") for n in names):
            if op == OP_CALC_FILE_CRC32 and self._param_query(names[0]) is not None:
                return self._ack(req, struct.pack(
                    "<I", file_crc32(pack_params(self.params, bool(self._param_query(names[0]))))))
            raise self._refuse(ERR_FILE_PROTECTED)
        paths = [self._path(n) for n in names]
        path = paths[0]
        if path == Path(os.path.realpath(self.root)) and op != OP_CALC_FILE_CRC32:
            raise self._refuse(ERR_FILE_PROTECTED)
        try:
            if op == OP_REMOVE_FILE:
                if path.is_dir():
                    raise FtpError(ERR_FAIL)
                path.unlink()
            elif op == OP_CREATE_DIRECTORY:
                path.mkdir()
            elif op == OP_REMOVE_DIRECTORY:
                path.rmdir()
            elif op == OP_TRUNCATE_FILE:
                if not path.is_file():
                    raise FtpError(ERR_FILE_NOT_FOUND if not path.exists() else ERR_FAIL)
                os.truncate(path, req.offset)
            elif op == OP_RENAME:
                path.rename(paths[1])
            else:
                crc = 0
                with open(path, "rb") as f:
                    while chunk := f.read(65536):
                        crc = file_crc32(chunk, crc)
                return self._ack(req, struct.pack("<I", crc))
        except OSError as exc:
            raise _os_error(exc) from None
        return self._ack(req)

    # ---- replies -----------------------------------------------------------------------

    @staticmethod
    def _reply(req: _Request, seq: int, opcode: int, data: bytes, offset: int,
               burst_complete: int = 0) -> bytes:
        return HEADER.pack(seq & 0xFFFF, req.session, opcode, len(data), req.opcode,
                           burst_complete, 0, offset) + data

    def _ack(self, req: _Request, data: bytes = b"") -> bytes:
        return self._reply(req, req.seq + 1, OP_ACK, data, req.offset)

    def _nack(self, req: _Request, err: FtpError) -> bytes:
        self.stats.naks += 1
        self.stats.errors[err.code] = self.stats.errors.get(err.code, 0) + 1
        data = bytes((err.code, err.errno_value)) if err.code == ERR_FAIL_ERRNO else bytes((err.code,))
        return self._reply(req, req.seq + 1, OP_NACK, data, req.offset)

    @staticmethod
    def _send(req: _Request, payload: bytes) -> None:
        req.ch.send(req.ch.mav.file_transfer_protocol_encode(
            0, req.sysid, req.compid, list(payload.ljust(PAYLOAD_BYTES, b"\0"))))

    def service(self, ch: Channel, room_bytes: int) -> int:
        """Send the pending burst's next packets on `ch`, as many as `room_bytes` takes.

        Returns the bytes queued.
        """
        burst = self._burst
        if burst is None or burst.request.ch is not ch or self._file is None:
            return 0
        count = min(BURST_PACKETS_PER_UPDATE, room_bytes // FRAME_BYTES)
        req = burst.request
        f = self._file
        for sent in range(count):
            try:
                f.seek(burst.offset)
                data = f.read(burst.chunk_bytes)
            except OSError as exc:
                self._burst = None
                self._send(req, self._nack(req, _os_error(exc)))
                return (sent + 1) * FRAME_BYTES
            burst.packets_left -= 1
            if not data:
                payload = self._reply(req, burst.seq, OP_NACK, bytes((ERR_EOF,)), burst.offset, 1)
                done = True
            else:
                done = len(data) < burst.chunk_bytes or burst.packets_left == 0
                payload = self._reply(req, burst.seq, OP_ACK, data, burst.offset, int(done))
            self._send(req, payload)
            burst.offset += len(data)
            burst.seq = (burst.seq + 1) & 0xFFFF
            if done:
                self._burst = None
                return (sent + 1) * FRAME_BYTES
        return count * FRAME_BYTES
