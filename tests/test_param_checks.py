"""Rules between parameters: a change that contradicts another parameter is refused."""

from __future__ import annotations

import pytest
from closed_loop import ROOT
from gcs_harness import MODES, Bench
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.param_checks import one_of
from hytaq_fw.params import ParamError, ParamFileError, ParamStore, ParamTable
from hytaq_fw.vehicle import all_param_checks, all_param_defs
from sitl import main as sitl_main
from sitl.sim_params import SIM_PARAMS

M = mavlink


@pytest.fixture
def table() -> ParamTable:
    t = ParamTable(all_param_defs(SIM_PARAMS))
    t.add_checks(all_param_checks())
    return t


def test_motor_pwm_range_cannot_be_turned_upside_down(table):
    table.set("MOT_PWM_MIN", 1900, source="GCS")  # still below MOT_PWM_MAX 2000: fine
    with pytest.raises(ParamError, match=r"^MOT_PWM_MIN 1900 must be below MOT_PWM_MAX 1000 \(from GCS\)$"):
        table.set("MOT_PWM_MAX", 1000, source="GCS")
    with pytest.raises(ParamError, match="MOT_PWM_MIN 1900 must be below MOT_PWM_MAX 1900"):
        table.set("MOT_PWM_MAX", 1900)
    assert table.get("MOT_PWM_MAX") == 2000
    table.set("MOT_PWM_MIN", 1100)
    table.set("MOT_PWM_MAX", 1200)


@pytest.mark.parametrize("n", range(1, 9))
def test_rc_trim_stays_between_min_and_max(table, n):
    with pytest.raises(ParamError, match=f"RC{n}_TRIM 1950 must be at most RC{n}_MAX 1900"):
        table.set(f"RC{n}_TRIM", 1950)
    with pytest.raises(ParamError, match=f"RC{n}_MIN 1600 must be at most RC{n}_TRIM 1500"):
        table.set(f"RC{n}_MIN", 1600)
    with pytest.raises(ParamError, match=f"RC{n}_TRIM 1500 must be at most RC{n}_MAX 1400"):
        table.set(f"RC{n}_MAX", 1400)
    table.set(f"RC{n}_TRIM", 1100)  # a throttle's trim at its minimum, as ArduPilot allows
    with pytest.raises(ParamError, match=f"RC{n}_MIN 1100 must be below RC{n}_MAX 1100"):
        table.set(f"RC{n}_MAX", 1100)
    assert table.get(f"RC{n}_MAX") == 1900


def test_critical_battery_levels_come_after_the_low_ones(table):
    with pytest.raises(ParamError, match="BATT_CRT_VOLT 11 must be below BATT_LOW_VOLT 10.8"):
        table.set("BATT_CRT_VOLT", 11.0)
    with pytest.raises(ParamError, match="BATT_CRT_VOLT 10.5 must be below BATT_LOW_VOLT 10.5"):
        table.set("BATT_LOW_VOLT", 10.5)
    table.set("BATT_LOW_VOLT", 0.0)  # low failsafe off: any critical level
    table.set("BATT_CRT_VOLT", 11.0)
    table.set("BATT_CRT_MAH", 300)  # BATT_LOW_MAH 0: off
    with pytest.raises(ParamError, match="BATT_CRT_MAH 300 must be below BATT_LOW_MAH 200"):
        table.set("BATT_LOW_MAH", 200)
    table.set("BATT_LOW_MAH", 400)


@pytest.mark.parametrize("n", range(1, 7))
def test_flight_modes_must_exist(table, n):
    with pytest.raises(ParamError, match=f"FLTMODE{n} 5: no such mode \\(valid: 0, 2, 9, 17, 40\\)"):
        table.set(f"FLTMODE{n}", 5)
    table.set(f"FLTMODE{n}", 17)


def test_param_set_breaking_a_rule_is_refused_with_the_old_value_and_a_statustext():
    bench = Bench()
    try:
        bench.vehicle.params.add_checks([one_of("FLTMODE1", MODES, "mode")])
        conn = bench.tcp_client()
        conn.mav.param_set_send(1, 1, b"FLTMODE1", 5.0, M.MAV_PARAM_TYPE_INT8)
        msgs = bench.collect(conn, 0.1)
        [value] = [m for m in msgs if m.get_type() == "PARAM_VALUE"]
        assert value.param_id == "FLTMODE1" and value.param_value == 0.0
        texts = "".join(m.text for m in msgs if m.get_type() == "STATUSTEXT")
        assert texts == "FLTMODE1 5: no such mode (valid: 0, 2, 9, 17, 40) (from GCS)"
        assert bench.vehicle.params.get("FLTMODE1") == 0
    finally:
        bench.close()


def test_a_defaults_file_that_contradicts_itself_names_the_line(table, tmp_path):
    parm = tmp_path / "bad.parm"
    parm.write_text("# motors\nMOT_PWM_MIN 1900\nGRND_SPD_MAX 5\nMOT_PWM_MAX 1000\nLAND_SPEED 60\n")
    with pytest.raises(ParamFileError) as caught:
        table.load_defaults(parm)
    assert str(caught.value) == f"{parm}:4: MOT_PWM_MIN 1900 must be below MOT_PWM_MAX 1000"
    assert table.get("MOT_PWM_MIN") == 1000 and table.get("GRND_SPD_MAX") == 6.0  # nothing applied
    # The whole file is judged, not each line: a consistent file in any order loads.
    parm.write_text("MOT_PWM_MAX 1000\nMOT_PWM_MIN 900\nFLTMODE2 17\n")
    assert table.load_defaults(parm) == []
    assert (table.get("MOT_PWM_MIN"), table.get("MOT_PWM_MAX")) == (900, 1000)


def test_a_later_defaults_file_is_judged_against_the_earlier_ones(table, tmp_path):
    first, second = tmp_path / "a.parm", tmp_path / "b.parm"
    first.write_text("FLTMODE_CH 5\nRC5_MIN 1200\n")
    second.write_text("RC5_TRIM 1150\n")
    table.load_defaults(first)
    with pytest.raises(ParamFileError, match=r"b\.parm:1: RC5_MIN 1200 must be at most RC5_TRIM 1150"):
        table.load_defaults(second)


def test_the_emulator_refuses_a_contradicting_defaults_file_with_exit_2(tmp_path, capsys):
    parm = tmp_path / "modes.parm"
    parm.write_text("FLTMODE1 0\nFLTMODE3 3\n")
    argv = ["--no-out", "--xbee", "none", "--no-log", "--state-dir", str(tmp_path / "s"),
            "--defaults", str(ROOT / "params" / "hytaq.parm"), "--defaults", str(parm)]
    assert sitl_main.main(argv) == 2
    err = capsys.readouterr().err
    assert err == f"hytaq-sitl: error: {parm}:2: FLTMODE3 3: no such mode (valid: 0, 2, 9, 17, 40)\n"
    assert not (tmp_path / "s" / "eeprom.parm").exists()


def test_stored_values_that_only_make_sense_together_load_whatever_their_order(table, tmp_path):
    # Saved in name order: MOT_PWM_MAX 900 alone contradicts the default MOT_PWM_MIN 1000.
    (tmp_path / "eeprom.parm").write_text("MOT_PWM_MAX 900\nMOT_PWM_MIN 850\nRC1_MAX 1300\nRC1_MIN 1000\n"
                                          "RC1_TRIM 1200\n")
    assert ParamStore(table, tmp_path / "eeprom.parm").load() == []
    assert [table.get(n) for n in ("MOT_PWM_MIN", "MOT_PWM_MAX", "RC1_MIN", "RC1_TRIM", "RC1_MAX")] == \
        [850, 900, 1000, 1200, 1300]


def test_a_stored_contradiction_is_skipped_with_a_warning(table, tmp_path):
    (tmp_path / "eeprom.parm").write_text("FLTMODE2 40\nMOT_PWM_MAX 1000\nMOT_PWM_MIN 1900\n")
    warnings = ParamStore(table, tmp_path / "eeprom.parm").load()
    assert warnings == ["MOT_PWM_MIN 1900 must be below MOT_PWM_MAX 1000 (from eeprom.parm:2); skipped"]
    assert (table.get("MOT_PWM_MIN"), table.get("MOT_PWM_MAX"), table.get("FLTMODE2")) == (1900, 2000, 40)
