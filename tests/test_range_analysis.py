"""The range model (eqs. 27-39) and tools/range_analysis.py against Table I."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from sitl import range_model as rm
from sitl.plant import PlantModel
from sitl.plant.model import DEFAULT_MODEL_PATH

pytestmark = pytest.mark.slow  # each run of the tool takes seconds

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "range_analysis.py"


def run_tool(*args):
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=120,
                          cwd=ROOT)


@pytest.fixture(scope="module")
def result():
    proc = run_tool("--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def model():
    return PlantModel.load()


def test_json_shape(result):
    assert set(result) == {"rows", "hover_power_w", "ratio_at_3mps", "crossover_mps"}
    assert [r["name"] for r in result["rows"]] == ["flight", "linoleum", "carpet", "turf"]
    keys = {"name", "crr", "theta_deg", "speed_mps", "range_km", "time_min"}
    for row in result["rows"]:
        assert set(row) == keys | {"paper"} and set(row["paper"]) == keys
    assert [r["crr"] for r in result["rows"]] == [None, 0.015, 0.030, 0.090]
    assert set(result["ratio_at_3mps"]) == set(result["crossover_mps"]) == {"linoleum", "carpet", "turf"}


def test_flight_row_matches_the_paper(result):
    row = result["rows"][0]
    paper = row["paper"]
    assert abs(row["theta_deg"] - paper["theta_deg"]) <= 1.5
    assert row["speed_mps"] == pytest.approx(paper["speed_mps"], rel=0.03)
    assert row["range_km"] == pytest.approx(paper["range_km"], rel=0.05)


@pytest.mark.parametrize("index", [1, 2, 3])
def test_ground_rows_match_the_paper(result, index):
    row = result["rows"][index]
    paper = row["paper"]
    assert row["range_km"] == pytest.approx(paper["range_km"], rel=0.10)
    assert abs(row["theta_deg"] - paper["theta_deg"]) <= 3.0
    assert row["time_min"] == pytest.approx(row["range_km"] * 1000 / row["speed_mps"] / 60, rel=1e-9)


def test_paper_claims(result):
    assert 0.85 * 110 <= result["hover_power_w"] <= 1.15 * 110
    assert result["ratio_at_3mps"]["linoleum"] > 4 and result["ratio_at_3mps"]["turf"] > 3
    for speed in result["crossover_mps"].values():
        assert 7.0 <= speed <= 10.5
    # The optimal pitch falls and the ratio drops as C_rr rises.
    thetas = [r["theta_deg"] for r in result["rows"][1:]]
    assert thetas == sorted(thetas, reverse=True)


def test_optimum_is_the_best_feasible_point(model):
    """No feasible (v, theta) on a grid beats the SLSQP optimum of eq. 39,
    and the optimum sits on or inside f2 >= 0."""
    crr = 0.030
    best = rm.ground_optimum(model, crr)
    assert rm.ground_thrusts(model, crr, best.speed_mps, best.theta_rad)[2] > -1e-9
    for v in [1.5 + 0.25 * i for i in range(20)]:
        for th_deg in range(50, 91, 2):
            th = math.radians(th_deg)
            if rm.ground_feasible(model, crr, v, th):
                assert rm.ground_range_km(model, crr, v, th) <= best.range_km * (1 + 1e-6)


def test_ground_range_is_eq38_per_propeller(model):
    """E v / P with each pair's thrust (eq. 37) split over its two motors."""
    crr, v, th = 0.015, 3.0, math.pi / 2
    g, b = model.gravity_mps2, model.body
    u_f = (0.5 * 1.2 * 2 * 0.162 * 0.325 * v * v + model.total_mass_kg * g * crr) / 1.0
    share = b.com_offset_m / b.arm_length_m * b.mass_kg * g
    f1, f2 = (u_f + share) / 2, (u_f - share) / 2
    power = 4.93 / 2 * (f1 ** 2 + f2 ** 2) + 15.74 * (f1 + f2) + 4 * 0.97
    assert rm.ground_range_km(model, crr, v, th) == pytest.approx(44.5e3 * v / power / 1000, rel=1e-12)
    assert rm.ground_min_speed_mps(model, crr, th) == pytest.approx(2.7, abs=0.05)


def test_table_prints_model_paper_and_errors():
    proc = run_tool()
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    for name in ("flight", "linoleum", "carpet", "turf", "hover power"):
        assert name in out
    assert "%" in out and "deg" in out


def test_plot_writes_the_three_figures(tmp_path):
    proc = run_tool("--plot", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    pngs = sorted(tmp_path.glob("*.png"))
    assert [p.name for p in pngs] == ["fig13_power.png", "fig7_range_ratio.png", "fig8_optimum_vs_crr.png"]
    for png in pngs:
        data = png.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_model_option_uses_another_file(tmp_path, result):
    data = json.loads(DEFAULT_MODEL_PATH.read_text())
    data["battery"]["usable_energy_j"] *= 2
    other = tmp_path / "model.json"
    other.write_text(json.dumps(data))
    proc = run_tool("--json", "--model", str(other))
    assert proc.returncode == 0, proc.stderr
    doubled = json.loads(proc.stdout)
    for a, b in zip(doubled["rows"], result["rows"]):
        assert a["range_km"] == pytest.approx(2 * b["range_km"], rel=1e-6)
    assert run_tool("--model", str(tmp_path / "missing.json")).returncode == 2
