"""Package data: in this checkout the importlib.resources lookup finds the repository's own files."""

from __future__ import annotations

from pathlib import Path

import pytest

from sitl.main import DEFAULT_PARAMS
from sitl.plant.model import DEFAULT_MODEL_PATH
from sitl.resources import EXAMPLES, PARAMS, data_path

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(("package", "directory", "name"), [
    (PARAMS, "params", "hytaq.parm"),
    (PARAMS, "params", "hytaq_model.json"),
    (PARAMS, "params", "custom_mode_map.json"),
    (EXAMPLES, "examples", "demo_mission.csv"),
])
def test_lookup_finds_the_one_copy_in_the_repository(package, directory, name):
    assert data_path(package, name).samefile(ROOT / directory / name)


def test_defaults_and_model_are_the_packaged_files():
    assert DEFAULT_PARAMS.samefile(ROOT / "params" / "hytaq.parm")
    assert DEFAULT_MODEL_PATH.samefile(ROOT / "params" / "hytaq_model.json")


def test_a_missing_data_file_is_named():
    with pytest.raises(FileNotFoundError, match=r"nowhere\.parm: no such file in the package data sitl\.params"):
        data_path(PARAMS, "nowhere.parm")
