"""Aerial mode: hover, moments, level flight at a fixed pitch (eq. 31), wind,
flapping and thrust ratio, ground contact."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sitl.plant import Plant, PlantModel
from sitl.plant.aerial import thrust_ratio

DT = 1.0 / 400.0


@pytest.fixture(scope="module")
def model():
    return PlantModel.load()


def motor_pwm(model, thrust_n, roll_nm=0.0, pitch_nm=0.0, yaw_nm=0.0):
    """Independent X-frame mixer for the tests (FRD moments)."""
    L, kq = model.body.arm_length_m, model.propulsion.yaw_torque_coeff_m
    t, r, p, y = thrust_n / 4, roll_nm / (4 * L), pitch_nm / (4 * L), yaw_nm / (4 * kq)
    forces = (t - r + p + y, t + r - p + y, t + r + p - y, t - r - p - y)
    return [model.propulsion.pwm_for_thrust(f) for f in forces]


def euler_of(st):
    return st.roll_rad, st.pitch_rad, st.yaw_rad


def test_hover_needs_total_weight(model):
    plant = Plant(model)
    plant.reset_airborne(3.0)
    weight = model.total_mass_kg * model.gravity_mps2
    cmd = motor_pwm(model, weight)
    for _ in range(800):
        st = plant.step(cmd, DT)
    assert not st.on_ground
    assert st.pd_m == pytest.approx(-3.0, abs=1e-6) and abs(st.vd_mps) < 1e-6
    assert st.az_mps2 == pytest.approx(-model.gravity_mps2, abs=1e-6)
    f = weight / 4
    assert st.electrical_power_w == pytest.approx(4 * (4.93 * f * f + 15.74 * f + 0.97), rel=1e-9)
    # 2 % less thrust sinks at 2 % of g.
    plant.reset_airborne(3.0)
    cmd = motor_pwm(model, 0.98 * weight)
    for _ in range(400):
        st = plant.step(cmd, DT)
    assert st.vd_mps / 1.0 == pytest.approx(0.02 * model.gravity_mps2, rel=0.05)


def test_free_fall_reads_zero_specific_force_and_lands_on_the_floor(model):
    plant = Plant(model)
    plant.reset_airborne(1.0)
    landed = None
    for i in range(800):
        st = plant.step([1000] * 4, DT)
        if i == 100:
            # Only the drag on the top area is felt: 1/2 rho a_t v^2 / M upwards.
            drag = 0.5 * model.air_density_kgpm3 * model.body.top_area_m2 * st.vd_mps ** 2 / model.total_mass_kg
            assert st.az_mps2 == pytest.approx(-drag, rel=0.02) and not st.on_ground
        if st.on_ground and landed is None:
            landed = st.time_s
        assert st.pd_m <= 1e-12
    assert landed == pytest.approx(math.sqrt(2 * 1.0 / model.gravity_mps2) + 0.03, abs=0.04)
    assert st.on_ground and st.pd_m == 0.0 and st.vd_mps == 0.0
    assert st.az_mps2 == pytest.approx(-model.gravity_mps2, abs=1e-6)


@pytest.mark.parametrize("roll, pitch, yaw, rate_index", [
    (0.05, 0.0, 0.0, 0), (0.0, 0.05, 0.0, 1), (0.0, 0.0, 0.02, 2)])
def test_motor_geometry_signs(model, roll, pitch, yaw, rate_index):
    """Left pair (2, 3) up rolls right, front pair (1, 3) up pitches nose up,
    CCW pair (1, 2) up yaws right, each about the right axis only."""
    plant = Plant(model)
    plant.reset_airborne(10.0)
    weight = model.total_mass_kg * model.gravity_mps2
    L, kq = model.body.arm_length_m, model.propulsion.yaw_torque_coeff_m
    t, dr, dp, dy = weight / 4, roll / (4 * L), pitch / (4 * L), yaw / (4 * kq)
    # Motors 1 FR, 2 RL, 3 FL, 4 RR written out by position, not by formula.
    forces = {1: t - dr + dp + dy, 2: t + dr - dp + dy, 3: t + dr + dp - dy, 4: t - dr - dp - dy}
    cmd = [model.propulsion.pwm_for_thrust(forces[i]) for i in (1, 2, 3, 4)]
    for _ in range(40):
        st = plant.step(cmd, DT)
    rates = (st.p_radps, st.q_radps, st.r_radps)
    assert rates[rate_index] > 0.05
    for i in range(3):
        if i != rate_index:
            assert abs(rates[i]) < 1e-3 * abs(rates[rate_index]) + 1e-9


def fly_at_pitch(model, theta_rad, seconds, wind=(0.0, 0.0)):
    """Closed loop: hold pitch -theta, zero roll and yaw, and altitude."""
    plant = Plant(model, wind_speed_mps=wind[0], wind_from_deg=wind[1])
    plant.reset_airborne(20.0)
    weight = model.total_mass_kg * model.gravity_mps2
    st = plant.state
    for _ in range(int(seconds / DT)):
        roll, pitch, yaw = euler_of(st)
        thrust = weight / (math.cos(pitch) * math.cos(roll)) + 1.5 * st.vd_mps + 1.0 * (st.pd_m + 20.0)
        cmd = motor_pwm(model, thrust,
                        roll_nm=0.3 * (0.0 - roll) - 0.03 * st.p_radps,
                        pitch_nm=0.2 * (-theta_rad - pitch) - 0.02 * st.q_radps,
                        yaw_nm=0.05 * (0.0 - yaw) - 0.02 * st.r_radps)
        st = plant.step(cmd, DT)
    return plant


@pytest.mark.parametrize("theta_deg", [10.0, 23.9])
def test_level_flight_at_fixed_pitch_settles_at_eq31_speed(model, theta_deg):
    theta = math.radians(theta_deg)
    st = fly_at_pitch(model, theta, 30.0).state
    b = model.body
    area = b.frontal_area_m2 * math.cos(theta) + b.top_area_m2 * math.sin(theta)
    expected = math.sqrt(2 * model.total_mass_kg * model.gravity_mps2 * math.tan(theta)
                         / (model.air_density_kgpm3 * b.drag_coefficient * area))
    assert st.theta_rad == pytest.approx(theta, abs=1e-3)
    assert abs(st.vd_mps) < 1e-3 and abs(st.ve_mps) < 1e-3
    assert st.vn_mps == pytest.approx(expected, rel=0.005)


def test_wind_sets_the_air_relative_speed(model):
    """In a 3 m/s wind from the north the same pitch gives 3 m/s less ground speed."""
    theta = math.radians(15.0)
    calm = fly_at_pitch(model, theta, 30.0).state.vn_mps
    windy = fly_at_pitch(model, theta, 30.0, wind=(3.0, 0.0)).state.vn_mps
    assert windy == pytest.approx(calm - 3.0, abs=0.02)


def test_thrust_ratio_eqs_7_to_9():
    args = dict(rho_kgpm3=1.2, rotor_radius_m=0.0635)
    assert thrust_ratio(6.5, 0.0, 0.0, **args) == pytest.approx(1.0)
    assert thrust_ratio(6.5, 8.0, 0.0, **args) > 1.0  # translational lift
    assert thrust_ratio(6.5, 0.0, -2.0, **args) < 1.0  # climbing
    # Eq. 9 holds at the returned ratio.
    vh = math.sqrt(6.5 / (8 * 1.2 * math.pi * 0.0635 ** 2))
    ratio = thrust_ratio(6.5, 5.0, -1.0, **args)
    vi = vh / ratio - 1.0
    assert vi == pytest.approx(vh * vh / math.hypot(5.0, vi + 1.0), rel=1e-6)


def test_flapping_and_thrust_ratio_switch_on_from_the_model_file(model):
    def pitch_rate_after_push(m):
        plant = Plant(m)
        plant.reset_airborne(10.0)
        plant.air.vn = 8.0
        cmd = motor_pwm(m, m.total_mass_kg * m.gravity_mps2)
        for _ in range(20):
            st = plant.step(cmd, DT)
        return st.q_radps, -st.vd_mps

    q_off, climb_off = pitch_rate_after_push(model)
    flap_on = dataclasses.replace(model, blade_flapping=dataclasses.replace(model.blade_flapping, enabled=True))
    ratio_on = dataclasses.replace(model, thrust_ratio=dataclasses.replace(model.thrust_ratio, enabled=True))
    q_flap, _ = pitch_rate_after_push(flap_on)
    _, climb_ratio = pitch_rate_after_push(ratio_on)
    assert abs(q_off) < 1e-9
    assert q_flap > 0.01  # flapping back pitches the nose up, away from the airflow
    assert climb_ratio > climb_off + 1e-3  # translational lift
