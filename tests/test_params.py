"""Parameter declarations, table, files and the persistent store."""

from __future__ import annotations

import enum
import math
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.enums import Severity
from hytaq_fw.params import (
    ParamDef,
    ParamError,
    ParamFileError,
    ParamStore,
    ParamTable,
    ParamType,
    param,
    parse_param_file,
    render_param_reference,
)

I8, I16, I32, U8, F = (ParamType.INT8, ParamType.INT16, ParamType.INT32, ParamType.UINT8,
                       ParamType.REAL32)


def make_defs() -> list[ParamDef]:
    return [
        param("SIM_CRR", F, 0.015, 0.0, 0.3, "", "Rolling resistance coefficient"),
        param("SCHED_LOOP_RATE", I16, 100, 50, 400, "Hz", "Main loop rate"),
        param("FLTMODE1", I8, 0, 0, 17, "", "Flight mode 1",
              [(0, "Stabilize"), (2, "AltHold"), (17, "Ground")]),
        param("FS_THR_ENABLE", I8, 1, 0, 1, "", "Throttle failsafe",
              [(0, "Disabled"), (1, "Enabled")]),
        param("BIG_COUNT", I32, 0, -2**31, 2**31 - 1, "", "A large counter"),
        param("GRND_SPD_P", F, 0.2, 0.0, 5.0, "", "Ground speed P gain"),
    ]


@pytest.fixture
def table() -> ParamTable:
    return ParamTable(make_defs())


RESERVE = ".eeprom.parm.reserve"


def files(directory: Path) -> list[str]:
    """Names in `directory` apart from the store's reserve."""
    return sorted(p.name for p in directory.iterdir() if p.name != RESERVE)


def write(path: Path, text: str | bytes) -> Path:
    if isinstance(text, str):
        text = text.encode()
    path.write_bytes(text)
    return path


# --- declarations ----------------------------------------------------------

def test_param_type_values_are_mav_param_type():
    assert ParamType.UINT8 == mavlink.MAV_PARAM_TYPE_UINT8
    assert ParamType.INT8 == mavlink.MAV_PARAM_TYPE_INT8
    assert ParamType.UINT16 == mavlink.MAV_PARAM_TYPE_UINT16
    assert ParamType.INT16 == mavlink.MAV_PARAM_TYPE_INT16
    assert ParamType.UINT32 == mavlink.MAV_PARAM_TYPE_UINT32
    assert ParamType.INT32 == mavlink.MAV_PARAM_TYPE_INT32
    assert ParamType.REAL32 == mavlink.MAV_PARAM_TYPE_REAL32


def test_param_builds_a_frozen_definition():
    d = param("BATT_CAPACITY", ParamType.INT32, 2200, 0, 100000, "mAh", "Battery capacity")
    assert (d.name, d.ptype, d.default, d.minimum, d.maximum, d.units) == (
        "BATT_CAPACITY", ParamType.INT32, 2200, 0, 100000, "mAh")
    with pytest.raises(AttributeError):
        d.default = 3  # type: ignore[misc]
    r = param("LAND_SPEED", F, 1, 0.1, 5, "m/s", "Landing speed")
    assert isinstance(r.default, float) and r.default == 1.0


@pytest.mark.parametrize("args, fragment", [
    (("A" * 17, I8, 0, 0, 1), "1-16 characters"),
    (("sim_crr", F, 0.0, 0, 1), "1-16 characters"),
    (("SIM-CRR", F, 0.0, 0, 1), "1-16 characters"),
    (("SIM_CRR", F, 2.0, 0, 1), "outside range"),
    (("FLTMODE1", I8, 1.0, 0, 17), "must be an int"),
    (("FLTMODE1", I8, True, 0, 17), "must be an int"),
    (("FLTMODE1", I8, 0, 0, 200), "exceeds INT8"),
    (("FLTMODE1", U8, 0, -1, 10), "exceeds UINT8"),
    (("SIM_CRR", F, 0.0, 1, 0), "empty range"),
    (("SIM_CRR", F, 0.0, 0, math.inf), "finite"),
    (("SIM_CRR", F, math.nan, 0, 1), "finite"),
])
def test_param_refuses_bad_declarations(args, fragment):
    with pytest.raises(ParamError, match=fragment):
        param(*args, "", "Something")


def test_param_refuses_bad_enum_labels_and_descriptions():
    with pytest.raises(ParamError, match="enum value 5"):
        param("FS_THR_ENABLE", I8, 0, 0, 1, "", "Failsafe", [(0, "Off"), (5, "On")])
    with pytest.raises(ParamError, match="enum value 0"):
        param("FS_THR_ENABLE", I8, 0, 0, 1, "", "Failsafe", [(0, "Off"), (0, "On")])
    with pytest.raises(ParamError, match="one non-empty line"):
        param("FS_THR_ENABLE", I8, 0, 0, 1, "", "two\nlines")


def test_name_of_exactly_16_characters_is_fine():
    assert param("SR0_RAW_SENS_ABC", I8, 0, 0, 1, "", "x").name == "SR0_RAW_SENS_ABC"


# --- table -----------------------------------------------------------------

def test_table_rejects_duplicates():
    defs = make_defs()
    with pytest.raises(ParamError, match="SIM_CRR: declared twice"):
        ParamTable(defs + [defs[0]])


def test_indices_follow_name_order(table):
    assert len(table) == 6
    assert table.names == tuple(sorted(d.name for d in make_defs()))
    assert table.names[0] == "BIG_COUNT"
    for i, name in enumerate(table.names):
        assert table.index_of(name) == i
        assert table.name_at(i) == name
    # Declaration order does not matter.
    assert ParamTable(reversed(make_defs())).names == table.names
    assert table.definition("SIM_CRR").units == ""
    assert table.definition("SCHED_LOOP_RATE").ptype is ParamType.INT16


def test_unknown_names_and_indices(table):
    for call in (table.get, table.index_of, table.definition):
        with pytest.raises(ParamError, match="NOPE"):
            call("NOPE")
    with pytest.raises(ParamError, match="index 6"):
        table.name_at(6)
    with pytest.raises(ParamError, match="index -1"):
        table.name_at(-1)
    with pytest.raises(ParamError, match="NOPE: unknown parameter, value 3"):
        table.set("NOPE", 3)
    assert "SIM_CRR" in table and "NOPE" not in table


def test_values_start_at_defaults(table):
    assert table.values["SCHED_LOOP_RATE"] == 100
    assert table.get("SIM_CRR") == 0.015
    assert table.changed_from_default() == {}


def test_integer_coercion(table):
    assert table.set("SCHED_LOOP_RATE", 200.0) == 200
    assert type(table.values["SCHED_LOOP_RATE"]) is int
    assert table.set("SCHED_LOOP_RATE", np.float32(250.0)) == 250
    with pytest.raises(ParamError) as err:
        table.set("SCHED_LOOP_RATE", 3.5e2 + 0.5)
    assert str(err.value) == (
        "SCHED_LOOP_RATE: 350.5 is not an integer (INT16) (range 50 .. 400)")
    assert table.get("SCHED_LOOP_RATE") == 250


class _Mode(enum.IntEnum):
    ALT_HOLD = 2


def test_integer_values_are_plain_ints(table, tmp_path):
    """An int subclass (an IntEnum member) is stored as its int, so the store
    and the messages show the number."""
    assert type(table.set("FLTMODE1", _Mode.ALT_HOLD)) is int
    assert type(table.values["FLTMODE1"]) is int
    assert type(table.set("BIG_COUNT", np.int64(-7))) is int
    defined = param("FLTMODE2", I8, _Mode.ALT_HOLD, 0, 17, "", "Flight mode 2")
    assert type(defined.default) is int
    store = ParamStore(table, tmp_path / "eeprom.parm")
    assert store.render().splitlines()[1:] == ["BIG_COUNT -7", "FLTMODE1 2"]


def test_typed_accessors(table):
    table.set("SCHED_LOOP_RATE", 200.0)
    assert table.get_int("SCHED_LOOP_RATE") == 200
    assert type(table.get_int("SCHED_LOOP_RATE")) is int
    assert table.get_float("SIM_CRR") == 0.015
    table.set("SIM_CRR", 0)
    assert type(table.get_float("SIM_CRR")) is float
    with pytest.raises(ParamError, match=r"^SIM_CRR: a REAL32 parameter, read with get_float$"):
        table.get_int("SIM_CRR")
    with pytest.raises(ParamError, match=r"^FLTMODE1: an INT8 parameter, read with get_int$"):
        table.get_float("FLTMODE1")
    with pytest.raises(ParamError, match="NOPE: unknown parameter"):
        table.get_int("NOPE")


def test_every_value_has_its_declared_python_type(table, tmp_path):
    """Integer types hold ints and REAL32 floats, whatever numbers came in."""
    defaults = write(tmp_path / "d.parm", "SCHED_LOOP_RATE 150\nSIM_CRR 0\nFLTMODE1 2.0\n")
    table.load_defaults(defaults)
    table.set("GRND_SPD_P", 1)
    table.set("BIG_COUNT", np.float32(2048.0))
    for name in table.names:
        integer = table.definition(name).ptype is not ParamType.REAL32
        assert type(table.values[name]) is (int if integer else float), name
        assert type(table.default(name)) is (int if integer else float), name


def test_real_coercion(table):
    assert table.set("SIM_CRR", 0) == 0.0
    assert type(table.values["SIM_CRR"]) is float
    assert table.set("SIM_CRR", 0.09) == 0.09


@pytest.mark.parametrize("name, value, message", [
    ("SIM_CRR", math.nan, "SIM_CRR: nan is not a finite number (range 0 .. 0.3)"),
    ("SIM_CRR", math.inf, "SIM_CRR: inf is not a finite number (range 0 .. 0.3)"),
    ("SIM_CRR", -math.inf, "SIM_CRR: -inf is not a finite number (range 0 .. 0.3)"),
    ("SIM_CRR", 0.31, "SIM_CRR: 0.31 is out of range (range 0 .. 0.3)"),
    ("SIM_CRR", -1e-3, "SIM_CRR: -0.001 is out of range (range 0 .. 0.3)"),
    ("SIM_CRR", 1e300, "SIM_CRR: 1e+300 is out of range (range 0 .. 0.3)"),
    ("SCHED_LOOP_RATE", 401, "SCHED_LOOP_RATE: 401 is out of range (range 50 .. 400)"),
    ("SCHED_LOOP_RATE", math.nan, "SCHED_LOOP_RATE: nan is not a finite number (range 50 .. 400)"),
    ("SCHED_LOOP_RATE", 10**400, "is not a finite number"),
    ("SCHED_LOOP_RATE", "100", "SCHED_LOOP_RATE: '100' is not a number (range 50 .. 400)"),
    ("FS_THR_ENABLE", True, "FS_THR_ENABLE: True is not a number (range 0 .. 1)"),
    ("FS_THR_ENABLE", None, "FS_THR_ENABLE: None is not a number (range 0 .. 1)"),
])
def test_refusals_keep_the_value_and_do_not_notify(table, name, value, message):
    heard = []
    table.add_listener(lambda n, v: heard.append((n, v)))
    before = table.get(name)
    with pytest.raises(ParamError) as err:
        table.set(name, value)
    assert message in str(err.value)
    assert isinstance(err.value, ValueError)
    assert table.get(name) == before
    assert heard == []


def test_error_names_the_source(table):
    with pytest.raises(ParamError, match=r"\(from eeprom.parm:4\)"):
        table.set("SIM_CRR", 9, source="eeprom.parm:4")


def test_listeners_hear_changes_with_the_stored_value(table):
    heard = []
    table.add_listener(lambda n, v: heard.append((n, v)))
    table.add_listener(lambda n, v: heard.append(("second", v)))
    assert table.set("FLTMODE1", 2.0) == 2
    assert heard == [("FLTMODE1", 2), ("second", 2)]
    assert type(heard[0][1]) is int
    table.set("FLTMODE1", 2)  # no change, nothing to hear
    assert len(heard) == 2
    # Listeners run after the change: the table already holds the new value.
    table.add_listener(lambda n, v: heard.append(("seen", table.values[n])))
    table.set("FLTMODE1", 17)
    assert heard[-1] == ("seen", 17)


def test_float32_cast_as_sent_in_param_value():
    f = ParamTable.as_float(ParamType.REAL32, 0.1)
    assert f == float(np.float32(0.1)) == 0.10000000149011612
    assert f != 0.1
    assert ParamTable.as_float(ParamType.INT32, 16777217) == 16777216.0
    assert ParamTable.as_float(ParamType.INT32, 2**31 - 1) == 2147483648.0
    assert ParamTable.as_float(ParamType.INT32, -(2**31)) == -2147483648.0
    assert ParamTable.as_float(ParamType.INT8, -5) == -5.0
    # What pymavlink puts on the wire and reads back is exactly that float.
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = mavlink.MAVLink_param_value_message(
        b"BIG_COUNT", ParamTable.as_float(ParamType.INT32, 123456789), ParamType.INT32, 6, 4)
    decoded = mav.decode(bytearray(msg.pack(mav)))
    assert decoded.param_value == ParamTable.as_float(ParamType.INT32, 123456789) == 123456792.0
    msg = mavlink.MAVLink_param_value_message(b"SIM_CRR", 0.1, ParamType.REAL32, 6, 5)
    assert mav.decode(bytearray(msg.pack(mav))).param_value == f


def test_float32_echo_from_a_ground_station_is_not_a_change(table):
    """A float32 PARAM_SET of the shown value keeps the decimal value."""
    wire = ParamTable.as_float(ParamType.REAL32, 0.2)
    assert wire != 0.2
    heard = []
    table.add_listener(lambda n, v: heard.append(v))
    assert table.set("GRND_SPD_P", wire) == 0.2
    assert heard == [] and table.changed_from_default() == {}
    # 0.3 as float32 is above 0.3 as a double: still inside the range 0 .. 0.3.
    assert ParamTable.as_float(ParamType.REAL32, 0.3) > 0.3
    assert table.set("SIM_CRR", ParamTable.as_float(ParamType.REAL32, 0.3)) == 0.3
    assert table.set("SIM_CRR", 0.123456789) == 0.12345679
    assert ParamTable.as_float(F, 0.12345679) == ParamTable.as_float(F, 0.123456789)


def test_large_int32_values_are_exact_in_the_table(table):
    assert table.set("BIG_COUNT", 2**31 - 1) == 2147483647
    assert table.set("BIG_COUNT", -(2**31)) == -2147483648
    with pytest.raises(ParamError, match="out of range"):
        table.set("BIG_COUNT", 2**31)


def test_set_default_moves_untouched_values_only(table):
    heard = []
    table.add_listener(lambda n, v: heard.append((n, v)))
    table.set_default("SCHED_LOOP_RATE", 200.0)
    assert table.get("SCHED_LOOP_RATE") == 200 and table.default("SCHED_LOOP_RATE") == 200
    assert heard == [("SCHED_LOOP_RATE", 200)]
    assert table.definition("SCHED_LOOP_RATE").default == 100  # the declaration stays
    table.set("SIM_CRR", 0.09)
    table.set_default("SIM_CRR", 0.03)
    assert table.get("SIM_CRR") == 0.09 and table.default("SIM_CRR") == 0.03
    assert table.changed_from_default() == {"SIM_CRR": 0.09}
    with pytest.raises(ParamError, match="out of range"):
        table.set_default("SIM_CRR", 1.0)
    # A run-time set to the default is not a difference.
    table.set("SIM_CRR", 0.03)
    assert table.changed_from_default() == {}


# --- files -----------------------------------------------------------------

def test_parse_all_line_forms(tmp_path):
    path = write(tmp_path / "a.parm", (
        "# vehicle defaults\n"
        "\n"
        "SIM_CRR 0.03\n"
        "SCHED_LOOP_RATE,200\n"
        "FLTMODE1=2\n"
        "  GRND_SPD_P \t =  1.5e-1   # trailing comment\n"
        "FS_THR_ENABLE , 0\n"
        "BIG_COUNT\t-42\n"
        "   # indented comment\n"
        "SIM_CRR .04\n"
    ))
    assert parse_param_file(path) == [
        ("SIM_CRR", 0.03, 3), ("SCHED_LOOP_RATE", 200.0, 4), ("FLTMODE1", 2.0, 5),
        ("GRND_SPD_P", 0.15, 6), ("FS_THR_ENABLE", 0.0, 7), ("BIG_COUNT", -42.0, 8),
        ("SIM_CRR", 0.04, 10),
    ]


def test_parse_mission_planner_param_file(tmp_path):
    path = write(tmp_path / "saved.param", (
        "\ufeff#NOTE: 14/03/2024 10:12:41 Frame : Quad\r\n"
        "BIG_COUNT,16777216\r\n"
        "FLTMODE1,17\r\n"
        "SIM_CRR,0.09\r\n"
    ).encode("utf-8"))
    assert parse_param_file(path) == [
        ("BIG_COUNT", 16777216.0, 2), ("FLTMODE1", 17.0, 3), ("SIM_CRR", 0.09, 4)]


@pytest.mark.parametrize("line, message", [
    ("SIM_CRR", "SIM_CRR: missing value"),
    ("SIM_CRR,", "SIM_CRR: missing value"),
    ("SIM_CRR abc", "SIM_CRR: value 'abc' is not a finite number"),
    ("SIM_CRR nan", "SIM_CRR: value 'nan' is not a finite number"),
    ("SIM_CRR inf", "SIM_CRR: value 'inf' is not a finite number"),
    ("SIM_CRR 1_0", "SIM_CRR: value '1_0' is not a finite number"),
    ("SIM_CRR 0.1 0.2", "SIM_CRR: unexpected text after the value: '0.2'"),
    ("sim_crr 0.1", "bad parameter name 'sim_crr'"),
    ("ABCDEFGHIJKLMNOPQ 1", "bad parameter name 'ABCDEFGHIJKLMNOPQ'"),
    ("1 1 SIM_CRR 0.1 9", "bad parameter name '1'"),
])
def test_parse_errors_name_file_and_line(tmp_path, line, message):
    path = write(tmp_path / "bad.parm", f"# header\nSCHED_LOOP_RATE 100\n\n{line}\nFLTMODE1 2\n")
    with pytest.raises(ParamFileError) as err:
        parse_param_file(path)
    assert (err.value.path, err.value.line, err.value.message) == (path, 4, message)
    assert str(err.value) == f"{path}:4: {message}"
    assert isinstance(err.value, ValueError)


def test_parse_binary_garbage_and_missing_file(tmp_path):
    path = write(tmp_path / "bin.parm", b"SIM_CRR 0.1\n\xff\xfe\x00junk\n")
    with pytest.raises(ParamFileError, match=r"bin.parm:2: not a text line"):
        parse_param_file(path)
    missing = tmp_path / "none.parm"
    with pytest.raises(ParamFileError) as err:
        parse_param_file(missing)
    assert err.value.line == 0 and str(err.value).startswith(f"{missing}:0: cannot read")


def test_load_defaults(table, tmp_path):
    path = write(tmp_path / "d.parm", "SIM_CRR 0.03\nOTHER_VEHICLE 5\nSCHED_LOOP_RATE 200\n")
    warnings = table.load_defaults(path)
    assert warnings == [f"{path}:2: unknown parameter OTHER_VEHICLE ignored"]
    assert table.get("SIM_CRR") == 0.03 and table.default("SIM_CRR") == 0.03
    assert table.get("SCHED_LOOP_RATE") == 200
    assert table.changed_from_default() == {}


@pytest.mark.parametrize("line, message", [
    ("SCHED_LOOP_RATE 1000", "SCHED_LOOP_RATE: 1000 is out of range (range 50 .. 400)"),
    ("FLTMODE1 2.5", "FLTMODE1: 2.5 is not an integer (INT8) (range 0 .. 17)"),
    ("SIM_CRR", "SIM_CRR: missing value"),
])
def test_load_defaults_is_all_or_nothing(table, tmp_path, line, message):
    path = write(tmp_path / "d.parm", f"SIM_CRR 0.03\n{line}\n")
    with pytest.raises(ParamFileError) as err:
        table.load_defaults(path)
    assert str(err.value) == f"{path}:2: {message}"
    assert table.get("SIM_CRR") == 0.015  # line 1 not applied either


# --- store -----------------------------------------------------------------

def test_flush_writes_only_changes_sorted_with_exact_values(table, tmp_path):
    store = ParamStore(table, tmp_path / "eeprom.parm")
    assert store.load() == []
    assert not store.dirty and store.flush() is False
    assert not (tmp_path / "eeprom.parm").exists()  # nothing changed, nothing written
    table.set("SIM_CRR", 0.09)
    table.set("BIG_COUNT", 2**31 - 1)
    table.set("FLTMODE1", 17)
    table.set("GRND_SPD_P", 1 / 3)
    assert store.dirty
    assert store.flush() is True and not store.dirty
    text = (tmp_path / "eeprom.parm").read_text()
    body = [line for line in text.splitlines() if not line.startswith("#")]
    assert body == ["BIG_COUNT 2147483647", "FLTMODE1 17", "GRND_SPD_P 0.33333334",
                    "SIM_CRR 0.09"]
    assert store.flush() is False
    # A fresh vehicle reads back the same values.
    again = ParamTable(make_defs())
    assert ParamStore(again, tmp_path / "eeprom.parm").load() == []
    assert again.values == table.values
    assert again.as_float(F, again.get("GRND_SPD_P")) == table.as_float(F, 1 / 3)


def test_defaults_moving_values_write_nothing(table, tmp_path):
    store = ParamStore(table, tmp_path / "eeprom.parm")
    store.load()
    table.set_default("SIM_CRR", 0.03)  # the value follows: the table hears of it
    assert store.dirty
    assert store.flush() is False and not store.dirty
    assert files(tmp_path) == []


def test_store_keeps_only_differences_so_new_defaults_apply(table, tmp_path):
    store = ParamStore(table, tmp_path / "eeprom.parm")
    store.load()
    table.set("SIM_CRR", 0.09)
    table.set("SCHED_LOOP_RATE", 100)  # set, but equal to its default
    store.flush()
    fresh = ParamTable(make_defs())
    fresh.load_defaults(write(tmp_path / "d.parm", "SCHED_LOOP_RATE 200\nSIM_CRR 0.03\n"))
    fresh_store = ParamStore(fresh, tmp_path / "eeprom.parm")
    assert fresh_store.load() == []
    assert fresh.get("SCHED_LOOP_RATE") == 200  # new default, untouched in the store
    assert fresh.get("SIM_CRR") == 0.09  # user's value wins over the new default
    assert not fresh_store.dirty


def test_setting_back_to_default_removes_the_entry(table, tmp_path):
    store = ParamStore(table, tmp_path / "eeprom.parm")
    table.set("SIM_CRR", 0.09)
    store.flush()
    table.set("SIM_CRR", 0.015)
    assert store.flush() is True
    assert "SIM_CRR" not in (tmp_path / "eeprom.parm").read_text()


def test_load_skips_unknown_and_refused_entries(table, tmp_path):
    path = write(tmp_path / "eeprom.parm",
                 "SIM_CRR 0.09\nRETIRED_PARAM 3\nSCHED_LOOP_RATE 5000\nFLTMODE1 2.5\nFLTMODE1 2\n")
    warnings = ParamStore(table, path).load()
    assert warnings == [
        "eeprom.parm:2: unknown parameter RETIRED_PARAM ignored",
        "SCHED_LOOP_RATE: 5000 is out of range (range 50 .. 400) (from eeprom.parm:3); skipped",
        "FLTMODE1: 2.5 is not an integer (INT8) (range 0 .. 17) (from eeprom.parm:4); skipped",
    ]
    assert table.get("SIM_CRR") == 0.09 and table.get("FLTMODE1") == 2
    assert table.get("SCHED_LOOP_RATE") == 100


@pytest.mark.parametrize("content", [
    b"SIM_CRR 0.09\nSCHED_LOOP_RATE 2\x00\x00\x00\n",
    b"SIM_CRR 0.09\nSCHED_LOOP_RA",
    b"\x89PNG\r\n\x1a\n\x00\x00",
])
def test_corrupt_store_is_moved_aside_and_defaults_kept(tmp_path, content):
    path = write(tmp_path / "eeprom.parm", content)
    for n in (1, 2):
        table = ParamTable(make_defs())
        store = ParamStore(table, path)
        [warning] = store.load()
        assert f"moved to eeprom.parm.corrupt-{n}" in warning and "using defaults" in warning
        assert table.changed_from_default() == {}  # not even the good first line
        assert not path.exists()
        assert (tmp_path / f"eeprom.parm.corrupt-{n}").read_bytes() == content
        write(path, content)
    # The vehicle goes on and saves normally; the corrupt copies stay.
    table.set("SIM_CRR", 0.05)
    path.unlink()
    store.load()
    assert store.flush()
    assert files(tmp_path) == ["eeprom.parm", "eeprom.parm.corrupt-1", "eeprom.parm.corrupt-2"]


def test_crash_during_write_leaves_old_store_intact(table, tmp_path, monkeypatch):
    path = tmp_path / "eeprom.parm"
    store = ParamStore(table, path)
    table.set("SIM_CRR", 0.09)
    store.flush()
    old = path.read_bytes()

    def crash(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", crash)
    table.set("SIM_CRR", 0.05)
    assert store.flush() is False
    assert path.read_bytes() == old
    assert files(tmp_path) == ["eeprom.parm"]
    assert store.dirty and store.error == "No space left on device"
    assert table.get("SIM_CRR") == 0.05  # live, not stored
    # poll reports the failure, keeps retrying, repeats the report every 30 s.
    failed = (Severity.ERROR, "Param store: could not save: No space left on device; values live, not stored")
    assert store.poll(10.0) == failed
    assert [store.poll(10.0 + k * 0.5) for k in range(1, 60)] == [None] * 59
    assert store.poll(40.0) == failed
    monkeypatch.undo()
    assert store.poll(40.5) == (Severity.INFO, "Param store: saved")
    assert not store.dirty and store.error is None
    assert "SIM_CRR 0.05" in path.read_text()
    assert files(tmp_path) == ["eeprom.parm"]


def test_write_goes_through_a_temp_file_in_the_same_directory(table, tmp_path, monkeypatch):
    seen = []
    real_replace = os.replace

    def spy(src, dst):
        seen.append((Path(src), Path(dst), Path(src).read_text()))
        real_replace(src, dst)

    real_fsync = os.fsync

    def fsync_spy(fd):
        seen.append(("fsync", "dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file"))
        real_fsync(fd)

    monkeypatch.setattr(os, "replace", spy)
    monkeypatch.setattr(os, "fsync", fsync_spy)
    store = ParamStore(table, tmp_path / "sub" / "eeprom.parm")
    table.set("FLTMODE1", 2)
    assert store.flush()
    # File data is on disk before the rename, the rename before returning.
    assert seen[0] == ("fsync", "file") and seen[2] == ("fsync", "dir") and len(seen) == 3
    (src, dst, text) = seen[1]
    assert src.parent == dst.parent == tmp_path / "sub" and src != dst
    assert "FLTMODE1 2\n" in text
    assert not src.exists()


def test_flood_reaches_disk_within_one_second(table, tmp_path, monkeypatch):
    path = tmp_path / "eeprom.parm"
    store = ParamStore(table, path)
    store.load()
    replaced = []
    real_replace = os.replace
    monkeypatch.setattr(os, "replace", lambda s, d: (replaced.append(d), real_replace(s, d)))
    set_time_of: dict[float, float] = {}  # stored value -> simulated time it was set
    for step in range(600):  # 6 s at 100 Hz; a new value at every step for 5 s
        now_s = step * 0.01
        if step < 500:
            set_time_of[table.set("SIM_CRR", (step + 1) * 0.0005)] = now_s
        store.poll(now_s)
        if now_s < 1.0:
            continue
        [line] = [x for x in path.read_text().splitlines() if x.startswith("SIM_CRR ")]
        written_at = set_time_of[float(line.split()[1])]
        newest_due = max(t for t in set_time_of.values() if t <= now_s - 1.0)
        assert written_at >= newest_due, now_s
    assert float(line.split()[1]) == table.get("SIM_CRR") == 0.25
    assert not store.dirty
    assert len(set_time_of) == 500
    assert 10 <= len(replaced) <= 11  # at most one write per 0.5 s


def test_poll_writes_a_single_change_at_once(table, tmp_path):
    store = ParamStore(table, tmp_path / "eeprom.parm")
    store.load()
    store.poll(100.0)
    assert not (tmp_path / "eeprom.parm").exists()
    table.set("FLTMODE1", 2)
    store.poll(100.01)
    assert "FLTMODE1 2" in (tmp_path / "eeprom.parm").read_text()
    table.set("FLTMODE1", 17)
    store.poll(100.2)
    assert store.dirty
    store.poll(100.51)
    assert not store.dirty and "FLTMODE1 17" in (tmp_path / "eeprom.parm").read_text()
    store.mark_dirty()
    assert store.dirty


def test_wipe(table, tmp_path):
    path = tmp_path / "eeprom.parm"
    write(tmp_path / "eeprom.parm.corrupt-1", "x")
    store = ParamStore(table, path)
    table.set("SIM_CRR", 0.09)
    store.flush()
    store.wipe()
    assert not path.exists() and (tmp_path / "eeprom.parm.corrupt-1").exists()
    fresh = ParamTable(make_defs())
    assert ParamStore(fresh, path).load() == []
    assert fresh.changed_from_default() == {}
    store.wipe()  # nothing to erase is fine


# --- reference -------------------------------------------------------------

def test_render_param_reference():
    defs = [
        param("RC2_MAX", ParamType.INT16, 1900, 800, 2200, "PWM", "RC channel 2 maximum"),
        param("RC1_MIN", ParamType.INT16, 1100, 800, 2200, "PWM", "RC channel 1 minimum"),
        param("RC_OVERRIDE_TIME", F, 3.0, -1, 120, "s", "RC override timeout"),
        param("FLTMODE_CH", I8, 5, 1, 8, "", "Flight mode channel"),
        param("FLTMODE1", I8, 0, 0, 17, "", "Flight mode 1", [(0, "Stabilize"), (17, "Ground")]),
        param("SIM_CRR", F, 0.015, 0, 1, "", "Rolling resistance | Crr"),
    ]
    text = render_param_reference(defs)
    assert text == render_param_reference(list(reversed(defs)))
    assert text.startswith("# Parameter reference\n") and text.endswith("|\n")
    sections = [line[3:] for line in text.splitlines() if line.startswith("## ")]
    assert sections == ["FLTMODE", "RC", "SIM"]
    header = "| Name | Type | Default | Range | Units | Description | Values |"
    assert text.count(header) == 3
    lines = text.splitlines()
    assert "| `FLTMODE1` | INT8 | 0 | 0 .. 17 |  | Flight mode 1 | 0: Stabilize, 17: Ground |" in lines
    assert "| `RC_OVERRIDE_TIME` | REAL32 | 3 | -1 .. 120 | s | RC override timeout |  |" in lines
    assert "| `SIM_CRR` | REAL32 | 0.015 | 0 .. 1 |  | Rolling resistance \\| Crr |  |" in lines
    rc = lines.index("## RC")
    assert [line.split("`")[1] for line in lines[rc + 4:rc + 7]] == [
        "RC1_MIN", "RC2_MAX", "RC_OVERRIDE_TIME"]
    with pytest.raises(ParamError, match="declared twice"):
        render_param_reference(defs + defs[:1])


def test_params_module_does_not_import_sitl():
    code = ("import sys, hytaq_fw.params; "
            "print([m for m in sys.modules if m == 'sitl' or m.startswith('sitl.')])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "[]"
