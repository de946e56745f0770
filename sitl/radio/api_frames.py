"""Digi XBee API frames: encoding, and an incremental, resynchronising parser.

A frame is ``7E | length (u16 BE) | frame data | checksum`` with checksum
``0xFF - (sum(frame data) & 0xFF)``. API mode 1 sends it as is; API mode 2
(escaped) sends every byte after the delimiter that is 7E, 7D, 11 or 13 as
``7D, byte ^ 0x20``. Frame data starts with the frame type.
"""

from __future__ import annotations

import struct
from itertools import accumulate

START = 0x7E
ESCAPE = 0x7D
XON = 0x11
XOFF = 0x13
_NEEDS_ESCAPE = frozenset((START, ESCAPE, XON, XOFF))
# bytes.translate cannot expand, so escaping goes through this table.
_ESCAPED = [bytes((b,)) if b not in _NEEDS_ESCAPE else bytes((ESCAPE, b ^ 0x20))
            for b in range(256)]

# Longest frame data the parser accepts: a ZigBee transmit request with a
# 255-byte payload is 269 bytes, so anything longer is taken as a corrupt
# length field.
MAX_FRAME_DATA = 300

# Frame types used here.
TX_REQUEST_64 = 0x00       # 802.15.4
TX_REQUEST_16 = 0x01       # 802.15.4
AT_COMMAND = 0x08
AT_COMMAND_QUEUE = 0x09
TRANSMIT_REQUEST = 0x10    # ZigBee
RX_64 = 0x80               # 802.15.4
AT_RESPONSE = 0x88
TX_STATUS = 0x89           # 802.15.4
MODEM_STATUS = 0x8A
TRANSMIT_STATUS = 0x8B     # ZigBee
RECEIVE_PACKET = 0x90      # ZigBee

# Why the parser dropped something (keys of FrameParser.drops): a frame with a
# bad checksum, cut short, with a length of 0 or over MAX_FRAME_DATA, with an
# escape of a byte that is never escaped; and single bytes outside any frame.
DROP_REASONS = ("checksum", "truncated", "bad_length", "bad_escape", "garbage")

_U16 = struct.Struct(">H")
_RX64_HEAD = struct.Struct(">BQBB")           # type, src64, RSSI (-dBm), options
_RX_ZB_HEAD = struct.Struct(">BQHB")          # type, src64, src16, options
_AT_RESPONSE_HEAD = struct.Struct(">BB2sB")   # type, frame id, command, status
_TX_STATUS = struct.Struct(">BBB")            # type, frame id, status
_TRANSMIT_STATUS = struct.Struct(">BBHBBB")   # type, id, dst16, retries, delivery, discovery


def checksum(frame_data: bytes) -> int:
    """API frame checksum of `frame_data`."""
    return 0xFF - (sum(frame_data) & 0xFF)


def encode_frame(frame_data: bytes, escaped: bool) -> bytes:
    """Wrap `frame_data` in an API frame; `escaped` selects API mode 2."""
    body = _U16.pack(len(frame_data)) + frame_data + bytes((checksum(frame_data),))
    if escaped and (b"\x7e" in body or b"\x7d" in body or b"\x11" in body or b"\x13" in body):
        table = _ESCAPED
        body = b"".join([table[b] for b in body])
    return bytes((START,)) + body


def rx64_frame_data(src64: int, rssi_dbm: int, options: int, payload: bytes) -> bytes:
    """802.15.4 RX packet, 64-bit source (0x80); RSSI is sent as -dBm."""
    return _RX64_HEAD.pack(RX_64, src64, min(255, max(0, -rssi_dbm)), options) + payload


def zigbee_rx_frame_data(src64: int, src16: int, options: int, payload: bytes) -> bytes:
    """ZigBee Receive Packet (0x90)."""
    return _RX_ZB_HEAD.pack(RECEIVE_PACKET, src64, src16, options) + payload


def at_response_frame_data(frame_id: int, command: bytes, status: int,
                           value: bytes = b"") -> bytes:
    """AT Command Response (0x88); `command` is the two ASCII letters."""
    return _AT_RESPONSE_HEAD.pack(AT_RESPONSE, frame_id, command, status) + value


def tx_status_frame_data(frame_id: int, status: int = 0) -> bytes:
    """802.15.4 TX Status (0x89); status 0 is success."""
    return _TX_STATUS.pack(TX_STATUS, frame_id, status)


def transmit_status_frame_data(frame_id: int, dst16: int, delivery: int = 0,
                               retries: int = 0, discovery: int = 0) -> bytes:
    """ZigBee Transmit Status (0x8B); delivery status 0 is success."""
    return _TRANSMIT_STATUS.pack(TRANSMIT_STATUS, frame_id, dst16, retries,
                                 delivery, discovery)


def modem_status_frame_data(status: int = 0) -> bytes:
    """Modem Status (0x8A); 0 is "hardware reset"."""
    return bytes((MODEM_STATUS, status))


def rx_payload(frame_data: bytes) -> tuple[int, bytes] | None:
    """Source address and payload of an RX frame (0x80 or 0x90), else None."""
    if not frame_data:
        return None
    ftype = frame_data[0]
    if ftype == RX_64 and len(frame_data) >= _RX64_HEAD.size:
        return _RX64_HEAD.unpack_from(frame_data)[1], frame_data[_RX64_HEAD.size:]
    if ftype == RECEIVE_PACKET and len(frame_data) >= _RX_ZB_HEAD.size:
        return _RX_ZB_HEAD.unpack_from(frame_data)[1], frame_data[_RX_ZB_HEAD.size:]
    return None


class FrameParser:
    """Incremental, length-driven API frame parser for one byte stream.

    Feed it bytes as they come; it returns the frame data of every complete
    frame with a good checksum. After a bad checksum, a bad length (0 or over
    MAX_FRAME_DATA), a bad escape or a truncated frame it drops the frame, counts it in
    :attr:`drops` and resynchronises on the next 0x7E *after the dropped
    frame's delimiter* (so a frame that began inside the dropped one is still
    found). Bytes outside any frame count as ``garbage``.

    A frame is known to be truncated when, in API mode 2, a raw 0x7E arrives
    inside it, or when :meth:`expire` is called with no byte received for
    `gap_s` seconds while a frame is incomplete (the only way in API mode 1).

    The work is linear in the bytes received: in API mode 2 a raw 0x7E only
    ever starts a frame, so each byte is read once; in API mode 1, where a
    delimiter may sit inside a frame, each candidate delimiter is checked in
    constant time from running sums of the bytes.

    Parameters
    ----------
    escaped : bool
        API mode 2 (True) or 1 (False); may be changed between feeds.
    gap_s : float
        Inter-byte silence after which an incomplete frame is dropped.
    """

    def __init__(self, escaped: bool = True, gap_s: float = 0.25) -> None:
        self._escaped = escaped
        self.gap_s = gap_s
        self.drops = dict.fromkeys(DROP_REASONS, 0)
        self.frames_ok = 0
        # Unconsumed raw bytes; when not empty, _buf[0] is the delimiter of
        # the frame in progress. _sums[i] is sum(_buf[:i]).
        self._buf = bytearray()
        self._sums = [0]
        self._covered = 0           # API 1: _buf[:_covered] lies in a dropped frame (not garbage)
        self._data = bytearray()    # API 2: unescaped length + frame data + checksum so far
        self._raw_i = 1             # API 2: next raw byte of _buf to unescape
        self._escape_next = False
        self._last_byte_s = 0.0

    @property
    def escaped(self) -> bool:
        """API mode 2 (True) or 1 (False)."""
        return self._escaped

    @escaped.setter
    def escaped(self, escaped: bool) -> None:
        if escaped != self._escaped:
            self._escaped = escaped
            self._restart_frame()

    @property
    def in_frame(self) -> bool:
        """A frame has started and is not complete yet."""
        return bool(self._buf)

    def reset(self) -> None:
        """Forget any frame in progress without counting it (e.g. new stream)."""
        self._buf.clear()
        self._sums = [0]
        self._covered = 0
        self._restart_frame()

    def _restart_frame(self) -> None:
        self._data.clear()
        self._raw_i = 1
        self._escape_next = False

    def expire(self, now_s: float) -> list[bytes]:
        """Drop an incomplete frame idle for `gap_s`; returns frames found behind it."""
        if not self._buf or now_s - self._last_byte_s < self.gap_s:
            return []
        self.drops["truncated"] += 1
        self._restart_frame()
        if not self._escaped:
            self._covered = len(self._buf)
            return self._parse_plain(1)
        # Behind the delimiter, up to the next one, is the dropped frame.
        nxt = self._buf.find(START, 1)
        if nxt < 0:
            self.reset()
            return []
        self._consume(nxt)
        return self._parse_escaped()

    def feed(self, data: bytes, now_s: float = 0.0) -> list[bytes]:
        """Parse `data` (received at `now_s`); returns the new frames' data."""
        if not data:
            return []
        self._last_byte_s = now_s
        self._buf += data
        sums = accumulate(data, initial=self._sums[-1])
        next(sums)
        self._sums.extend(sums)
        return self._parse_escaped() if self._escaped else self._parse_plain(0)

    def _consume(self, n: int) -> None:
        """Forget the first `n` raw bytes."""
        if n >= len(self._buf):
            self._buf.clear()
            self._sums = [0]
            self._covered = 0
        elif n:
            del self._buf[:n]
            del self._sums[:n]
            self._covered = max(0, self._covered - n)

    def _garbage(self, start: int, end: int) -> None:
        """Count _buf[start:end] as garbage, except what lies in a dropped frame."""
        n = end - max(start, self._covered)
        if n > 0:
            self.drops["garbage"] += n

    def _parse_plain(self, pos: int) -> list[bytes]:
        """API mode 1: try each delimiter from `pos` by its length and checksum."""
        frames: list[bytes] = []
        buf = self._buf
        sums = self._sums
        n = len(buf)
        while pos < n:
            start = buf.find(START, pos)
            if start < 0:
                self._garbage(pos, n)
                pos = n
                break
            self._garbage(pos, start)
            pos = start
            if n < start + 3:
                break
            length = (buf[start + 1] << 8) | buf[start + 2]
            if not 0 < length <= MAX_FRAME_DATA:
                self.drops["bad_length"] += 1
                self._covered = max(self._covered, start + 3)
                pos = start + 1
                continue
            end = start + 3 + length      # index of the checksum
            if n <= end:
                break
            if 0xFF - ((sums[end] - sums[start + 3]) & 0xFF) == buf[end]:
                frames.append(bytes(buf[start + 3:end]))
                self.frames_ok += 1
                pos = end + 1
                self._covered = max(self._covered, pos)
            else:
                self.drops["checksum"] += 1
                self._covered = max(self._covered, end + 1)
                pos = start + 1
        self._consume(pos)
        return frames

    def _parse_escaped(self) -> list[bytes]:
        """API mode 2: unescape the frame in progress; a raw 0x7E cuts it."""
        frames: list[bytes] = []
        buf = self._buf
        data = self._data
        while buf:
            if buf[0] != START:
                start = buf.find(START)
                if start < 0:
                    self.drops["garbage"] += len(buf)
                    self._consume(len(buf))
                    break
                self.drops["garbage"] += start
                self._consume(start)
                self._restart_frame()
            n = len(buf)
            i = self._raw_i
            outcome = ""
            while i < n:
                if self._escape_next:
                    b = buf[i]
                    if b == START:
                        outcome = "truncated"
                        break
                    self._escape_next = False
                    i += 1
                    b ^= 0x20
                    if b not in _NEEDS_ESCAPE:
                        outcome = "bad_escape"
                        break
                    data.append(b)
                else:
                    have = len(data)
                    need = 2 - have if have < 2 else ((data[0] << 8) | data[1]) + 3 - have
                    stop = min(n, i + need)
                    cut = buf.find(START, i, stop)
                    esc = buf.find(ESCAPE, i, stop if cut < 0 else cut)
                    run_end = esc if esc >= 0 else (cut if cut >= 0 else stop)
                    data += buf[i:run_end]
                    i = run_end
                    if esc >= 0:
                        self._escape_next = True
                        i += 1
                    elif cut >= 0:
                        outcome = "truncated"
                        break
                have = len(data)
                if have == 2 and not 0 < ((data[0] << 8) | data[1]) <= MAX_FRAME_DATA:
                    outcome = "bad_length"
                    break
                if have > 2 and have == ((data[0] << 8) | data[1]) + 3:
                    frame_data = bytes(data[2:-1])
                    if checksum(frame_data) == data[-1]:
                        frames.append(frame_data)
                        self.frames_ok += 1
                        outcome = "ok"
                    else:
                        outcome = "checksum"
                    break
            if not outcome:
                self._raw_i = i       # incomplete: wait for more bytes
                break
            if outcome != "ok":
                self.drops[outcome] += 1
            # After a complete or dropped frame, hunt from where it stopped
            # (a cut frame's raw 0x7E starts the next one).
            self._consume(i)
            self._restart_frame()
        return frames
