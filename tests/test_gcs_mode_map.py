"""params/custom_mode_map.json gives ground stations every mode name, from the firmware's mode table."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from pymavlink import mavutil

from hytaq_fw.modes import ALL_MODES, MODE_NAMES, custom_mode_map, switch_label
from hytaq_fw.rc import PARAMS as RC_PARAMS
from sitl.vehicle_handle import MODES

MAP_FILE = Path(__file__).resolve().parents[1] / "params" / "custom_mode_map.json"


def test_map_lists_every_arducopter_mode_plus_rolling():
    data = json.loads(MAP_FILE.read_text())
    assert list(data) == ["2"]  # MAV_TYPE_QUADROTOR only
    copter = {int(k): v for k, v in data["2"].items()}
    assert copter == {**mavutil.mode_mapping_acm, 40: "ROLLING"}


def test_map_file_is_generated_from_the_mode_table():
    """Regenerate with: python -m hytaq_fw.modes.mode_map > params/custom_mode_map.json"""
    expected = json.dumps(custom_mode_map(mavutil.mode_mapping_acm), indent=2) + "\n"
    assert MAP_FILE.read_text() == expected


def test_switch_labels_and_the_test_handle_derive_from_the_table():
    labels = next(d.values for d in RC_PARAMS if d.name == "FLTMODE1")
    assert labels == tuple((int(cls.number), switch_label(cls.number)) for cls in ALL_MODES)
    assert dict(labels)[2] == "AltHold"
    assert MODES == {name: number for number, name in MODE_NAMES.items()}
    assert MODES["ROLLING"] == 40


def test_pymavlink_picks_it_up_from_home(tmp_path):
    (tmp_path / ".pymavlink").mkdir()
    (tmp_path / ".pymavlink" / "custom_mode_map.json").write_text(MAP_FILE.read_text())
    code = ("from pymavlink import mavutil; m = mavutil.mode_mapping_bynumber(2); "
            "print(m[40], m[9], mavutil.mode_mapping_byname(2)['ROLLING'])")
    out = subprocess.run([sys.executable, "-c", code], env={"HOME": str(tmp_path)},
                         capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.split() == ["ROLLING", "LAND", "40"]
