"""Log download over MAVLink, as ArduPilot's AP_Logger MAVLink log transfer.

The logs are the board's ``NNNNNNNN.BIN`` files (`GcsVehicle.log_dir`); a
log's id is its number. LOG_REQUEST_LIST (ids ``start .. end``) answers one
LOG_ENTRY per log in that range, in ascending id order (id, num_logs,
last_log_num, time_utc = the file's modification time, size); with no logs
at all, a single LOG_ENTRY whose num_logs is 0. LOG_REQUEST_DATA (id, ofs,
count) answers LOG_DATA of 90 bytes each from ``ofs`` until ``count`` bytes or
the end of the log, the last one shorter; ``ofs`` at or beyond the end gives
one LOG_DATA with count 0; an id with no log ends any transfer and answers
nothing (ArduPilot). The log being written is flushed first and sent up to
its size at the request: the bytes written so far. LOG_REQUEST_END stops a
transfer. LOG_ERASE removes every log except the one being written, and is
refused with a STATUSTEXT while armed (ArduPilot does not touch its storage
while it may be flying).

One transfer runs at a time, on the channel that asked for it (a request on
another channel replaces it). Entries and data are paced: after the
telemetry streams, each GCS update sends at most `SENDS_AT_REST` messages
(`SENDS_ARMED` while armed, so a download in flight costs the loop little)
and never more than the port has room for.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.gcs.channel import Channel
from hytaq_fw.gcs.vehicle_interface import GcsVehicle
from hytaq_fw.hal import UNBOUNDED_TX_SPACE

M = mavlink
LOG_DATA_LEN = 90
#: LOG_DATA and LOG_ENTRY frames at most (MAVLink 2 with a signature).
_FRAME_OVERHEAD_BYTES = 12 + 13
LOG_DATA_FRAME_BYTES = _FRAME_OVERHEAD_BYTES + mavlink.MAVLink_log_data_message.unpacker.size
LOG_ENTRY_FRAME_BYTES = _FRAME_OVERHEAD_BYTES + mavlink.MAVLink_log_entry_message.unpacker.size
SENDS_AT_REST = 32
SENDS_ARMED = 4
_LOG_NAME = re.compile(r"(\d{8})\.BIN\Z")
_UINT16_MAX = 0xFFFF

#: Whether a message (with target_system and target_component) is aimed at this vehicle.
ForUs = Callable[[Any], bool]
SendText = Callable[[int, str], None]


def log_files(log_dir: Path | None) -> dict[int, Path]:
    """Id -> path of every ``NNNNNNNN.BIN`` in `log_dir`, ascending ids."""
    if log_dir is None:
        return {}
    try:
        names = os.listdir(log_dir)
    except OSError:
        return {}
    found = {}
    for name in names:
        match = _LOG_NAME.match(name)
        if match is not None and 0 < int(match.group(1)) <= _UINT16_MAX:
            found[int(match.group(1))] = log_dir / name
    return dict(sorted(found.items()))


def last_log_number(log_dir: Path, ids: list[int]) -> int:
    """The last log's number: LASTLOG.TXT, else the highest id (0 with none)."""
    try:
        words = (log_dir / "LASTLOG.TXT").read_text(encoding="ascii", errors="replace").split()
        if words and words[0].isdigit():
            return min(int(words[0]), _UINT16_MAX)
    except OSError:
        pass
    return max(ids, default=0)


class LogTransfer:
    """The LOG_* handlers and the paced sender of the one running transfer."""

    def __init__(self, vehicle: GcsVehicle, for_us: ForUs, send_text: SendText) -> None:
        self._vehicle = vehicle
        self._for_us = for_us
        self._send_text = send_text
        self._channel: int | None = None
        # Listing: the LOG_ENTRY fields still to send, in order.
        self._entries: list[tuple[int, int, int, int, int]] = []
        # Sending: the log, the next offset and the bytes still to send.
        self._file: BinaryIO | None = None
        self._log_id = 0
        self._offset = 0
        self._remaining = 0
        self._send_empty = False

    @property
    def active(self) -> bool:
        """Whether a listing or a download is under way."""
        return self._channel is not None

    # ---- handlers (the GCS dispatch table's signature) -------------------------------

    def handle_request_list(self, ch: Channel, msg: mavlink.MAVLink_log_request_list_message,
                            now_us: int) -> None:
        """LOG_REQUEST_LIST: queue one LOG_ENTRY per log with an id in start .. end."""
        if not self._for_us(msg):
            return
        self._end()
        log_dir = self._vehicle.log_dir
        self._vehicle.flush_log()  # the size listed is what a download then gets
        logs = log_files(log_dir)
        if not logs or log_dir is None:
            self._entries = [(0, 0, 0, 0, 0)]
        else:
            last = last_log_number(log_dir, list(logs))
            self._entries = []
            for log_id, path in logs.items():
                if msg.start <= log_id <= msg.end:
                    try:
                        st = path.stat()
                    except OSError:
                        continue
                    self._entries.append((log_id, len(logs), last, int(st.st_mtime), st.st_size))
        if self._entries:
            self._channel = ch.index

    def handle_request_data(self, ch: Channel, msg: mavlink.MAVLink_log_request_data_message,
                            now_us: int) -> None:
        """LOG_REQUEST_DATA: send `count` bytes of log `id` from `ofs`."""
        if not self._for_us(msg):
            return
        self._end()
        path = log_files(self._vehicle.log_dir).get(msg.id)
        if path is None:
            return
        self._vehicle.flush_log()  # the log being written: every byte logged so far
        try:
            f = open(path, "rb")
            size = os.fstat(f.fileno()).st_size
        except OSError:
            return
        self._file = f
        self._channel = ch.index
        self._log_id = msg.id
        self._offset = msg.ofs
        self._remaining = min(msg.count, max(0, size - msg.ofs))
        self._send_empty = self._remaining == 0

    def handle_request_end(self, ch: Channel, msg: mavlink.MAVLink_log_request_end_message,
                           now_us: int) -> None:
        """LOG_REQUEST_END: stop the running transfer."""
        if self._for_us(msg):
            self._end()

    def handle_erase(self, ch: Channel, msg: mavlink.MAVLink_log_erase_message,
                     now_us: int) -> None:
        """LOG_ERASE: remove every log but the one being written; refused while armed."""
        if not self._for_us(msg):
            return
        if self._vehicle.armed:
            self._send_text(M.MAV_SEVERITY_WARNING, "Log erase refused while armed")
            return
        self._end()
        writing = self._vehicle.flush_log()
        removed = 0
        for path in log_files(self._vehicle.log_dir).values():
            if path != writing:
                try:
                    path.unlink()
                    removed += 1
                except OSError as exc:
                    self._send_text(M.MAV_SEVERITY_WARNING,
                                    f"Log erase: {path.name}: {exc.strerror or exc}")
        self._send_text(M.MAV_SEVERITY_INFO, f"Log erase: {removed} logs removed")

    # ---- the paced sender ------------------------------------------------------------

    def service(self, ch: Channel, room_bytes: int = UNBOUNDED_TX_SPACE) -> int:
        """Send the next entries or data on `ch` if its transfer runs there.

        At most `SENDS_AT_REST` messages (`SENDS_ARMED` armed), as many as fit
        in `room_bytes`; returns the bytes queued.
        """
        if self._channel != ch.index:
            return 0
        sends = SENDS_ARMED if self._vehicle.armed else SENDS_AT_REST
        if self._entries:
            count = max(0, min(sends, room_bytes // LOG_ENTRY_FRAME_BYTES, len(self._entries)))
            for entry in self._entries[:count]:
                ch.send(ch.mav.log_entry_encode(*entry))
            del self._entries[:count]
            if not self._entries:
                self._channel = None
            return count * LOG_ENTRY_FRAME_BYTES
        return self._send_data(ch, min(sends, room_bytes // LOG_DATA_FRAME_BYTES))

    def _send_data(self, ch: Channel, count: int) -> int:
        f = self._file
        if f is None or count <= 0:
            return 0
        if self._send_empty:
            ch.send(ch.mav.log_data_encode(self._log_id, self._offset, 0, bytes(LOG_DATA_LEN)))
            self._end()
            return LOG_DATA_FRAME_BYTES
        try:
            f.seek(self._offset)
            data = f.read(min(self._remaining, count * LOG_DATA_LEN))
        except OSError:
            data = b""
        if not data:  # the file shrank or failed: end of log, as ArduPilot reports errors
            ch.send(ch.mav.log_data_encode(self._log_id, self._offset, 0, bytes(LOG_DATA_LEN)))
            self._end()
            return LOG_DATA_FRAME_BYTES
        sent = 0
        for start in range(0, len(data), LOG_DATA_LEN):
            chunk = data[start:start + LOG_DATA_LEN]
            ch.send(ch.mav.log_data_encode(self._log_id, self._offset, len(chunk),
                                           chunk.ljust(LOG_DATA_LEN, b"\0")))
            self._offset += len(chunk)
            self._remaining -= len(chunk)
            sent += 1
            if len(chunk) < LOG_DATA_LEN:
                self._remaining = 0
        if self._remaining <= 0:
            self._end()
        return sent * LOG_DATA_FRAME_BYTES

    def _end(self) -> None:
        """Stop whatever runs (nothing more is sent for it)."""
        self._channel = None
        self._entries = []
        self._remaining = 0
        self._send_empty = False
        if self._file is not None:
            self._file.close()
            self._file = None
