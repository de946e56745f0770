"""The 38-byte XBee sensor record: pinned layout, CRC, clamping."""

import inspect
import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hytaq_fw.xbee_record import FIELDS, RECORD_SIZE, RecordError, crc16_ccitt_false, pack_record, unpack_record

# (offset, struct code, keyword) straight from the table in XBEE.md.
LAYOUT = [
    (2, "H", "seq"), (4, "I", "time_boot_ms"), (8, "B", "custom_mode"), (9, "B", "flags"),
    (10, "h", "roll_cd"), (12, "h", "pitch_cd"), (14, "H", "yaw_cd"),
    (16, "h", "ground_speed_mmps"), (18, "i", "encoder_count"), (22, "H", "voltage_mv"),
    (24, "h", "current_ca"), (26, "H", "power_dw"), (28, "H", "consumed_mah"),
    (30, "H", "f1_mn"), (32, "H", "f2_mn"), (34, "h", "alt_cm"),
]
RANGES = {"B": (0, 255), "H": (0, 65535), "I": (0, 2**32 - 1), "h": (-32768, 32767),
          "i": (-2**31, 2**31 - 1)}


def reference_crc(data: bytes) -> int:
    """Bit-by-bit CRC-16/CCITT-FALSE, written from its definition."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def test_crc_check_value_and_reference():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    for n in range(0, 80, 7):
        data = bytes((i * 31 + n) & 0xFF for i in range(n))
        assert crc16_ccitt_false(data) == reference_crc(data)


def test_keywords_are_the_fields():
    params = inspect.signature(pack_record).parameters
    assert tuple(params) == FIELDS
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in params.values())
    assert [name for _, _, name in LAYOUT] == list(FIELDS)


@settings(max_examples=200, deadline=None)
@given(st.fixed_dictionaries({name: st.integers(*RANGES[code]) for _, code, name in LAYOUT})
       .map(lambda d: {**d, "yaw_cd": d["yaw_cd"] % 36000}))
def test_layout_matches_table(values):
    record = pack_record(**values)
    assert len(record) == RECORD_SIZE == 38
    assert record[0] == 0x48 and record[1] == 1
    for offset, code, name in LAYOUT:
        assert struct.unpack_from("<" + code, record, offset)[0] == values[name], name
    assert struct.unpack_from("<H", record, 36)[0] == reference_crc(record[:36])
    assert unpack_record(record) == values


@pytest.mark.parametrize("field,value,expected", [
    ("seq", 65536 + 5, 5), ("seq", -1, 65535),
    ("time_boot_ms", 2**32 + 7, 7),
    ("yaw_cd", -1, 35999), ("yaw_cd", 36000, 0), ("yaw_cd", 72000.4, 0), ("yaw_cd", 18000.6, 18001),
    ("roll_cd", 1e9, 32767), ("pitch_cd", -1e9, -32768), ("roll_cd", math.nan, 0),
    ("alt_cm", math.inf, 32767), ("alt_cm", -math.inf, -32768),
    ("voltage_mv", -5, 0), ("voltage_mv", 70000, 65535), ("current_ca", -123.4, -123),
    ("encoder_count", 2**31, -2**31), ("encoder_count", -2**31 - 1, 2**31 - 1),
    ("custom_mode", 300, 255), ("flags", 0x105, 0x05), ("f1_mn", 12.6, 13),
    ("yaw_cd", math.nan, 0), ("seq", math.inf, 0),
])
def test_out_of_range_values_clamp_or_wrap(field, value, expected):
    assert unpack_record(pack_record(**{field: value}))[field] == expected


@settings(max_examples=100, deadline=None)
@given(st.dictionaries(st.sampled_from(FIELDS),
                       st.one_of(st.integers(-2**70, 2**70), st.floats(allow_nan=True))))
def test_any_number_packs(values):
    # Never raises, and every field follows the packing rules: NaN is 0, the
    # counters, flags and yaw wrap (an infinity wraps to 0), everything else
    # saturates at its field's range; floats round to the nearest integer.
    record = pack_record(**values)
    assert len(record) == RECORD_SIZE
    assert unpack_record(record) == {name: packed(name, code, values.get(name, 0)) for _, code, name in LAYOUT}


WRAPS = {"seq": 2**16, "time_boot_ms": 2**32, "flags": 2**8, "yaw_cd": 36000, "encoder_count": 2**32}


def packed(name: str, code: str, value: float) -> int:
    """What a field holds for `value`, from the packing rules in pack_record's contract."""
    if value != value:  # NaN
        return 0
    if name in WRAPS:
        if math.isinf(value):
            return 0
        wrapped = round(value) % WRAPS[name]
        return wrapped - 2**32 if code == "i" and wrapped >= 2**31 else wrapped
    low, high = RANGES[code]
    if math.isinf(value):
        return high if value > 0 else low
    return min(high, max(low, round(value)))


def test_unknown_keyword_is_an_error():
    with pytest.raises(TypeError):
        pack_record(speed=1)


def test_unpack_rejects_corruption():
    record = pack_record(seq=7, voltage_mv=11100, roll_cd=-250)
    for bit in range(len(record) * 8):
        bad = bytearray(record)
        bad[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(RecordError):
            unpack_record(bytes(bad))
    with pytest.raises(RecordError):
        unpack_record(record[:-1])
    wrong_magic = b"\x49" + record[1:36]
    with pytest.raises(RecordError):
        unpack_record(wrong_magic + struct.pack("<H", reference_crc(wrong_magic)))
