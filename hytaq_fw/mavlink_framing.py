"""MAVLink 1/2 framing: start markers, frame lengths and the frame checksum.

Shared by the firmware's channels (which decode frames) and the simulator's
endpoints (which only need to know where frames end, and whether a source
ever sent a real one). Nothing here decodes a payload: that is pymavlink's
generated ``ardupilotmega`` code. Every function costs time proportional to
the bytes it looks at, so a parser built on them stays linear in its input.

The checksum is MAVLink's X.25 CRC (CRC-16/MCRF4XX: polynomial 0x1021,
reflected, initial value 0xFFFF) over the frame after its start marker, then
the message's CRC_EXTRA byte. `binascii.crc_hqx` computes the unreflected
form of that CRC in C; fed bit-reversed bytes it gives MAVLink's checksum
with its 16 bits reversed, at C speed (pymavlink's own CRC is pure Python
unless the optional ``fastcrc`` package is installed).
"""

from __future__ import annotations

import re
from binascii import crc_hqx

from pymavlink.dialects.v20 import ardupilotmega as mavlink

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


def header_length(buf: bytes | bytearray, start: int) -> int:
    """Bytes of the header of the frame whose start marker is at `start`."""
    return HEADER_V1_BYTES if buf[start] == STX_V1 else HEADER_V2_BYTES


def _msg_id(buf: bytes | bytearray, start: int) -> int:
    if buf[start] == STX_V1:
        return buf[start + 5]
    return buf[start + 7] | buf[start + 8] << 8 | buf[start + 9] << 16


def header_problem(buf: bytes | bytearray, start: int) -> str | None:
    """Why the complete header at `start` cannot begin a message of the
    dialect (`BAD_CRC`, `UNKNOWN_ID`), or None if it can.

    `BAD_CRC` stands for what no sender produces and nobody can read: a
    MAVLink 2 incompatibility flag other than "signed", or a payload longer
    than the message has (MAVLink 2 only shortens payloads). Checked before
    the checksum, these make most garbage cheap to reject.
    """
    if buf[start] == STX_V2 and buf[start + 2] & ~IFLAG_SIGNED:
        return BAD_CRC
    check = _CHECKS.get(_msg_id(buf, start))
    if check is None:
        return UNKNOWN_ID
    return BAD_CRC if buf[start + 1] > check[1] else None


def checksum_ok(buf: bytes | bytearray, start: int) -> bool:
    """Whether the complete frame at `start`, whose header passed
    `header_problem`, has the right checksum. The signature is not checked."""
    extra = _CHECKS[_msg_id(buf, start)][0]
    end = start + header_length(buf, start) + buf[start + 1]
    # Compared in crc_hqx's unreflected form: the register against the
    # received checksum with its bits reversed.
    register = crc_hqx(extra, crc_hqx(buf[start + 1:end].translate(_REVERSED_BITS), 0xFFFF))
    rev = _REVERSED_BITS
    return register == (rev[buf[end]] << 8 | rev[buf[end + 1]])


def frame_problem(buf: bytes | bytearray, start: int) -> str | None:
    """Why the complete frame at `start` is not a message of the dialect
    (`BAD_CRC`, `UNKNOWN_ID`: see `header_problem`, or a wrong checksum),
    or None if it is one."""
    problem = header_problem(buf, start)
    if problem is not None:
        return problem
    return None if checksum_ok(buf, start) else BAD_CRC


def first_message(buf: bytes | bytearray, start: int = 0) -> int:
    """Index of the first complete, checksum-valid message of the dialect at
    or after `start`, or -1."""
    n = len(buf)
    i = next_marker(buf, start)
    while i < n:
        length = frame_length(buf, i)
        if length and length <= n - i and frame_problem(buf, i) is None:
            return i
        i = next_marker(buf, i + 1)
    return -1
