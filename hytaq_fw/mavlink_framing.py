"""MAVLink 1/2 framing: start markers, frame lengths and the frame checksum.

Shared by the firmware's channels (which decode frames) and the simulator's
endpoints (which only need to know where frames end, and whether a source
ever sent a real one). Nothing here decodes a payload: that is pymavlink's
generated ``ardupilotmega`` code. Every function costs time proportional to
the bytes it looks at, so a parser built on them stays linear in its input.

The checksum is MAVLink's X.25 CRC (CRC-16/MCRF4XX: polynomial 0x1021,
reflected, initial value 0xFFFF) over the frame after its start marker, then
the message's CRC_EXTRA byte. `binascii.crc_hqx` computes the unreflected
form of that CRC in C; feeding it bit-reversed bytes and bit-reversing its
16-bit result gives the reflected one, at C speed (pymavlink's own CRC is
pure Python unless the optional ``fastcrc`` package is installed).
"""

from __future__ import annotations

import re
from binascii import crc_hqx

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # type: ignore[import-untyped]

STX_V1 = mavlink.PROTOCOL_MARKER_V1
STX_V2 = mavlink.PROTOCOL_MARKER_V2
IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
HEADER_V1_BYTES = 6
HEADER_V2_BYTES = 10
CHECKSUM_BYTES = 2
SIGNATURE_BYTES = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
#: The longest frame there is: a signed MAVLink 2 frame with 255 payload bytes.
MAX_FRAME_BYTES = HEADER_V2_BYTES + 255 + CHECKSUM_BYTES + SIGNATURE_BYTES

#: Why a complete frame is not a message (the parser's drop reasons).
BAD_CRC = "bad_crc"
UNKNOWN_ID = "unknown_id"

#: CRC_EXTRA of every message id of the dialect.
CRC_EXTRA: dict[int, int] = {msg_id: cls.crc_extra for msg_id, cls in mavlink.mavlink_map.items()}
#: The longest payload of every message id (all fields, extensions included).
MAX_PAYLOAD_BYTES: dict[int, int] = {msg_id: cls.unpacker.size for msg_id, cls in mavlink.mavlink_map.items()}

_MARKER = re.compile(b"[\xfd\xfe]")
_REVERSED_BITS = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))
#: Per message id: its CRC_EXTRA as the one bit-reversed byte crc_hqx is
#: fed, and its longest payload.
_CHECKS: dict[int, tuple[bytes, int]] = {
    i: (bytes([_REVERSED_BITS[x]]), MAX_PAYLOAD_BYTES[i]) for i, x in CRC_EXTRA.items()}


def frame_length(buf: bytes | bytearray, start: int) -> int:
    """Length in bytes of the MAVLink frame whose start marker is at `start`.

    Returns 0 while too few bytes are there to know. The caller guarantees
    that ``buf[start]`` is a v1 (0xFE) or v2 (0xFD) start marker.
    """
    have = len(buf) - start
    if buf[start] == STX_V1:
        return buf[start + 1] + HEADER_V1_BYTES + CHECKSUM_BYTES if have >= 2 else 0
    if have < 3:
        return 0
    signature = SIGNATURE_BYTES if buf[start + 2] & IFLAG_SIGNED else 0
    return buf[start + 1] + HEADER_V2_BYTES + CHECKSUM_BYTES + signature


def next_marker(buf: bytes | bytearray, start: int) -> int:
    """Index of the first start marker at or after `start`, or len(buf).

    One scan that stops at the first marker of either version (looking for
    each version separately would scan to the end for the one that is absent).
    """
    found = _MARKER.search(buf, start)
    return len(buf) if found is None else found.start()


def _reflect16(value: int) -> int:
    return (_REVERSED_BITS[value & 0xFF] << 8) | _REVERSED_BITS[value >> 8]


def x25_crc(data: bytes | bytearray, crc: int = 0xFFFF) -> int:
    """MAVLink's X.25 checksum of `data`, continuing from `crc`."""
    return _reflect16(crc_hqx(data.translate(_REVERSED_BITS), _reflect16(crc)))


def frame_problem(buf: bytes | bytearray, start: int, length: int) -> str | None:
    """Why the complete frame of `length` bytes at `start` is not a message of
    the dialect (`BAD_CRC`, `UNKNOWN_ID`), or None if it is one.

    Besides a wrong checksum, `BAD_CRC` stands for what no sender produces
    and nobody can read: a MAVLink 2 incompatibility flag other than
    "signed", or a payload longer than the message has (MAVLink 2 only
    shortens payloads). Checked before the checksum, these make most
    garbage cheap to reject. The signature itself is not checked.
    """
    payload = buf[start + 1]
    if buf[start] == STX_V1:
        msg_id = buf[start + 5]
        end = start + HEADER_V1_BYTES + payload
    else:
        if buf[start + 2] & ~IFLAG_SIGNED:
            return BAD_CRC
        msg_id = buf[start + 7] | buf[start + 8] << 8 | buf[start + 9] << 16
        end = start + HEADER_V2_BYTES + payload
    check = _CHECKS.get(msg_id)
    if check is None:
        return UNKNOWN_ID
    extra, max_payload = check
    if payload > max_payload:
        return BAD_CRC
    # Compared in crc_hqx's unreflected form: the register against the
    # received checksum with its bits reversed.
    register = crc_hqx(extra, crc_hqx(buf[start + 1:end].translate(_REVERSED_BITS), 0xFFFF))
    rev = _REVERSED_BITS
    return None if register == (rev[buf[end]] << 8 | rev[buf[end + 1]]) else BAD_CRC


def contains_message(buf: bytes | bytearray) -> bool:
    """Whether a complete, checksum-valid message of the dialect starts anywhere in `buf`."""
    n = len(buf)
    i = next_marker(buf, 0)
    while i < n:
        length = frame_length(buf, i)
        if length and length <= n - i and frame_problem(buf, i, length) is None:
            return True
        i = next_marker(buf, i + 1)
    return False
