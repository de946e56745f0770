"""Plant model file, thrust curve, motor lag, power and battery."""

from __future__ import annotations

import json
import math

import pytest

from sitl.plant import Plant, PlantModel
from sitl.plant.battery import Battery
from sitl.plant.model import DEFAULT_MODEL_PATH

DT = 1.0 / 400.0


@pytest.fixture(scope="module")
def model():
    return PlantModel.load()


def test_model_file_holds_model_md_defaults(model):
    assert model.body.mass_kg == 0.53 and model.cage.mass_kg == 0.133
    assert model.body.arm_length_m == 0.13 and model.body.com_offset_m == 0.014
    assert model.cage.frontal_area_m2 == pytest.approx(0.1055, rel=0.01)
    assert (model.propulsion.power_a1_w_per_n2, model.propulsion.power_a2_w_per_n,
            model.propulsion.power_a3_w) == (4.93, 15.74, 0.97)
    assert dict(model.surfaces_crr) == {"linoleum": 0.015, "carpet": 0.030, "turf": 0.090}
    assert not model.blade_flapping.enabled and not model.thrust_ratio.enabled
    assert model.crr_for("carpet") == 0.030 and model.crr_for("0.05") == 0.05
    with pytest.raises(ValueError):
        model.crr_for("ice")


def test_every_model_value_names_its_unit():
    data = json.loads(DEFAULT_MODEL_PATH.read_text())
    unitless = {"comment", "enabled", "cells", "soc", "thrust_expo", "drag_coefficient",
                "turn_friction_coeff", "I1", "I2", "I3", "linoleum", "carpet", "turf"}
    units = ("_kg", "_m", "_m2", "_mps2", "_kgpm3", "_kgm2", "_n", "_us", "_s", "_w", "_v", "_j",
             "_ohm", "_mah", "_dps", "_per_n2", "_per_n", "_per_mps", "_per_rad")

    def walk(d):
        for key, value in d.items():
            if isinstance(value, dict) and key != "inertia_kgm2":
                walk(value)
            else:
                assert key in unitless or key.endswith(units), key

    walk(data)


def test_bad_model_file_is_reported(tmp_path):
    bad = tmp_path / "bad.json"
    data = json.loads(DEFAULT_MODEL_PATH.read_text())
    del data["cage"]["radius_m"]
    bad.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="bad.json"):
        PlantModel.load(bad)


def test_thrust_curve_ends_and_expo(model):
    prop = model.propulsion
    assert prop.thrust_for_pwm(1000) == 0.0 and prop.thrust_for_pwm(900) == 0.0
    assert prop.thrust_for_pwm(2000) == pytest.approx(4.5) and prop.thrust_for_pwm(2100) == pytest.approx(4.5)
    # Half throttle gives less than half thrust with a positive expo.
    e = prop.expo
    assert prop.thrust_for_pwm(1500) == pytest.approx(4.5 * (0.5 * (1 - e) + 0.25 * e))
    for thrust in (0.01, 0.3, 1.6259, 3.0, 4.49):
        assert prop.thrust_for_pwm(prop.pwm_for_thrust(thrust)) == pytest.approx(thrust, rel=1e-12)
    for pwm in (1001.0, 1200.5, 1523.0, 1999.0):
        assert prop.pwm_for_thrust(prop.thrust_for_pwm(pwm)) == pytest.approx(pwm, rel=1e-12)


def test_motor_lag_is_first_order_and_exact_for_any_step(model):
    prop = model.propulsion
    pwm = prop.pwm_for_thrust(3.0)
    tau = prop.time_constant_s
    for dt in (1.0 / 400.0, 1.0 / 50.0):
        plant = Plant(model)
        plant.reset_airborne(10.0)
        plant.state.thrust_n[:] = [0.0] * 4
        t = 0.0
        while t < tau * 3 - 1e-12:
            plant.step([pwm] * 4, dt)
            t += dt
        assert plant.state.thrust_n[0] == pytest.approx(3.0 * (1.0 - math.exp(-t / tau)), rel=1e-9)


def test_power_is_eq26_per_propeller_and_current_is_power_over_voltage(model):
    plant = Plant(model)
    plant.reset_airborne(5.0)
    prop = model.propulsion
    f = model.total_mass_kg * model.gravity_mps2 / 4.0
    st = plant.step([prop.pwm_for_thrust(f)] * 4, DT)
    expected = 4.0 * (4.93 * f * f + 15.74 * f + 0.97)
    assert st.electrical_power_w == pytest.approx(expected, rel=1e-9)
    assert st.battery_current_a * st.battery_voltage_v == pytest.approx(expected, rel=1e-9)
    # Voltage sag through the internal resistance.
    assert st.battery_voltage_v == pytest.approx(12.6 - 0.05 * st.battery_current_a, abs=1e-3)
    # Stopped motors draw nothing.
    plant.reset_on_ground()
    assert plant.step([1000] * 4, DT).electrical_power_w == 0.0


@pytest.mark.parametrize("power_w", [14.0, 60.0, 133.0])
def test_battery_usable_energy_to_critical_voltage(model, power_w):
    """~44.5 kJ at constant power down to the critical voltage (less at high
    power: the I^2 R loss and the sag end the discharge earlier)."""
    battery = Battery(model.battery)
    dt = 1.0
    charge_as = 0.0
    while True:
        battery.draw(power_w, dt)
        charge_as += battery.current_a * dt
        if battery.voltage_v <= model.battery.critical_voltage_v:
            break
    assert battery.consumed_energy_j == pytest.approx(model.battery.usable_energy_j, rel=0.04)
    assert battery.consumed_mah == pytest.approx(charge_as / 3.6, rel=1e-9)
    assert 0.1 < battery.soc < 0.25


def test_battery_curve(model):
    bm = model.battery
    assert bm.ocv_v(1.0) == pytest.approx(12.6)
    mean_cell_v = sum(bm.ocv_v(i / 1000.0) for i in range(1001)) / 1001 / bm.cells
    assert 3.6 < mean_cell_v < 3.85
    assert all(bm.ocv_v(a / 100) < bm.ocv_v((a + 1) / 100) for a in range(100))


def test_stopped_motors_draw_nothing_while_spinning_down(model):
    plant = Plant(model)
    plant.reset_airborne(50.0)
    for _ in range(10):
        st = plant.step([1000] * 4, DT)
    assert st.thrust_n[0] > 0.0 and st.electrical_power_w == 0.0 and st.battery_current_a == 0.0
