"""Digi XBee API frames: encoding, and an incremental, resynchronising parser.

A frame is ``7E | length (u16 BE) | frame data | checksum`` with checksum
``0xFF - (sum(frame data) & 0xFF)``. API mode 1 sends it as is; API mode 2
(escaped) sends every byte after the delimiter that is 7E, 7D, 11 or 13 as
``7D, byte ^ 0x20``. Frame data starts with the frame type.
"""

from __future__ import annotations

import struct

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

    Parameters
    ----------
    escaped : bool
        API mode 2 (True) or 1 (False); may be changed between feeds.
    gap_s : float
        Inter-byte silence after which an incomplete frame is dropped.
    """

    def __init__(self, escaped: bool = True, gap_s: float = 0.25) -> None:
        self.escaped = escaped
        self.gap_s = gap_s
        self.drops = dict.fromkeys(DROP_REASONS, 0)
        self.frames_ok = 0
        self._raw = bytearray()     # raw bytes of the frame in progress, from 7E
        self._data = bytearray()    # unescaped length + frame data + checksum
        self._escape_next = False
        self._last_byte_s = 0.0

    @property
    def in_frame(self) -> bool:
        """A frame has started and is not complete yet."""
        return bool(self._raw)

    def reset(self) -> None:
        """Forget any frame in progress without counting it (e.g. new stream)."""
        self._raw.clear()
        self._data.clear()
        self._escape_next = False

    def expire(self, now_s: float) -> list[bytes]:
        """Drop an incomplete frame idle for `gap_s`; returns frames found behind it."""
        if self._raw and now_s - self._last_byte_s >= self.gap_s:
            return self._drop("truncated")
        return []

    def feed(self, data: bytes, now_s: float = 0.0) -> list[bytes]:
        """Parse `data` (received at `now_s`); returns the new frames' data."""
        if data:
            self._last_byte_s = now_s
        return self._scan(data, count_garbage=True)

    def _scan(self, data: bytes, count_garbage: bool) -> list[bytes]:
        """Run the state machine over `data`."""
        frames: list[bytes] = []
        raw = self._raw
        buf = self._data
        i = 0
        n = len(data)
        while i < n:
            if not raw:
                # Hunting for a delimiter.
                j = data.find(b"\x7e", i)
                if j < 0:
                    if count_garbage:
                        self.drops["garbage"] += n - i
                    break
                if count_garbage:
                    self.drops["garbage"] += j - i
                raw.append(START)
                i = j + 1
                continue
            b = data[i]
            i += 1
            if self.escaped:
                if b == START:
                    # A raw delimiter can only start a frame: this one was
                    # cut. Drop it, then read the 7E again as a new start.
                    frames += self._drop("truncated")
                    i -= 1
                    continue
                raw.append(b)
                if self._escape_next:
                    self._escape_next = False
                    b ^= 0x20
                    if b not in _NEEDS_ESCAPE:
                        frames += self._drop("bad_escape")
                        continue
                elif b == ESCAPE:
                    self._escape_next = True
                    continue
            else:
                raw.append(b)
            buf.append(b)
            if len(buf) == 2:
                if not 0 < _U16.unpack(buf)[0] <= MAX_FRAME_DATA:
                    frames += self._drop("bad_length")
                continue
            if len(buf) > 2 and len(buf) == _U16.unpack_from(buf)[0] + 3:
                frame_data = bytes(buf[2:-1])
                if checksum(frame_data) == buf[-1]:
                    self.frames_ok += 1
                    self.reset()
                    frames.append(frame_data)
                else:
                    frames += self._drop("checksum")
        return frames

    def _drop(self, reason: str) -> list[bytes]:
        """Count a dropped frame and rescan what followed its delimiter."""
        self.drops[reason] += 1
        rest = bytes(self._raw[1:])
        self.reset()
        return self._scan(rest, count_garbage=False)
