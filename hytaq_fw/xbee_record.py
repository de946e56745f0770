"""The 38-byte sensor record sent over the XBee radio (layout pinned in XBEE.md).

Little-endian; bytes 36..37 hold the CRC-16/CCITT-FALSE (poly 0x1021, init
0xFFFF, no reflection, no final xor) of bytes 0..35. The keyword names of
:func:`pack_record` are the column names ``tools/xbee_monitor.py`` prints.
Pure: no I/O, no state.
"""

from __future__ import annotations

import binascii
import math
import struct

MAGIC = 0x48  # 'H'
VERSION = 1
RECORD_SIZE = 38

# Bit masks of the `flags` field.
FLAG_ARMED = 0x01
FLAG_ON_GROUND = 0x02
FLAG_FAILSAFE = 0x04

# Everything up to the CRC: magic, version, then the fields in FIELDS order.
_BODY = struct.Struct("<BBHIBBhhHhiHhHHHHh")
_CRC = struct.Struct("<H")

FIELDS = (
    "seq",                # u16, wraps
    "time_boot_ms",       # u32, ms since boot, wraps
    "custom_mode",        # u8, HEARTBEAT custom_mode
    "flags",              # u8, FLAG_* bits
    "roll_cd",            # i16, centidegrees
    "pitch_cd",           # i16, centidegrees
    "yaw_cd",             # u16, centidegrees 0..35999
    "ground_speed_mmps",  # i16, from the cage encoder, mm/s
    "encoder_count",      # i32, cage encoder counts, wraps
    "voltage_mv",         # u16, battery voltage, mV
    "current_ca",         # i16, battery current, cA (10 mA)
    "power_dw",           # u16, electrical power, dW (0.1 W)
    "consumed_mah",       # u16, consumed charge, mAh
    "f1_mn",              # u16, front thrust command, mN
    "f2_mn",              # u16, rear thrust command, mN
    "alt_cm",             # i16, altitude above home, cm
)

assert _BODY.size + _CRC.size == RECORD_SIZE


class RecordError(ValueError):
    """A byte string that is not a valid sensor record (size, magic, CRC)."""


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of `data` (check value of b"123456789": 0x29B1)."""
    return binascii.crc_hqx(data, 0xFFFF)


def _int(value: float) -> int:
    """Nearest integer; NaN counts as 0, infinities as huge values (saturate)."""
    if isinstance(value, int):
        return value
    value = float(value)
    if value != value:
        return 0
    if math.isinf(value):
        return 1 << 62 if value > 0 else -(1 << 62)
    return round(value)


def _clamp(value: float, low: int, high: int) -> int:
    """Saturate a measurement to the range of its field."""
    v = _int(value)
    return low if v < low else high if v > high else v


def _wrap(value: float, modulus: int) -> int:
    """Counter or angle wrapped into 0..modulus-1; NaN and infinities give 0."""
    if isinstance(value, float) and not math.isfinite(value):
        return 0
    return _int(value) % modulus


def pack_record(
    *,
    seq: int = 0,
    time_boot_ms: int = 0,
    custom_mode: int = 0,
    flags: int = 0,
    roll_cd: float = 0,
    pitch_cd: float = 0,
    yaw_cd: float = 0,
    ground_speed_mmps: float = 0,
    encoder_count: int = 0,
    voltage_mv: float = 0,
    current_ca: float = 0,
    power_dw: float = 0,
    consumed_mah: float = 0,
    f1_mn: float = 0,
    f2_mn: float = 0,
    alt_cm: float = 0,
) -> bytes:
    """Pack one record (38 bytes, CRC appended).

    Values may be floats (rounded to the nearest integer). Counters wrap
    (`seq`, `time_boot_ms`, `encoder_count`), `yaw_cd` wraps into 0..35999,
    everything else saturates at its field's range; NaN packs as 0. Never
    raises for a value; an unknown keyword is a TypeError.
    """
    body = _BODY.pack(
        MAGIC,
        VERSION,
        _wrap(seq, 0x10000),
        _wrap(time_boot_ms, 0x100000000),
        _clamp(custom_mode, 0, 0xFF),
        _wrap(flags, 0x100),
        _clamp(roll_cd, -32768, 32767),
        _clamp(pitch_cd, -32768, 32767),
        _wrap(yaw_cd, 36000),
        _clamp(ground_speed_mmps, -32768, 32767),
        (_wrap(encoder_count, 0x100000000) ^ 0x80000000) - 0x80000000,
        _clamp(voltage_mv, 0, 0xFFFF),
        _clamp(current_ca, -32768, 32767),
        _clamp(power_dw, 0, 0xFFFF),
        _clamp(consumed_mah, 0, 0xFFFF),
        _clamp(f1_mn, 0, 0xFFFF),
        _clamp(f2_mn, 0, 0xFFFF),
        _clamp(alt_cm, -32768, 32767),
    )
    return body + _CRC.pack(binascii.crc_hqx(body, 0xFFFF))


def unpack_record(data: bytes) -> dict[str, int]:
    """Decode one record into a dict keyed by :data:`FIELDS`.

    Raises
    ------
    RecordError
        Wrong size, magic or version, or a CRC mismatch.
    """
    if len(data) != RECORD_SIZE:
        raise RecordError(f"record is {len(data)} bytes, expected {RECORD_SIZE}")
    (crc,) = _CRC.unpack_from(data, _BODY.size)
    if binascii.crc_hqx(memoryview(data)[: _BODY.size], 0xFFFF) != crc:
        raise RecordError("record CRC mismatch")
    values = _BODY.unpack_from(data)
    if values[0] != MAGIC or values[1] != VERSION:
        raise RecordError(f"bad magic/version 0x{values[0]:02X}/{values[1]}")
    return dict(zip(FIELDS, values[2:]))
