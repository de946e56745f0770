"""Terrestrial mode: steady rolling (eqs. 34-35), coasting, friction, turning."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sitl.plant import Plant, PlantModel

DT = 1.0 / 400.0


@pytest.fixture(scope="module")
def model():
    return PlantModel.load()


def eq34_35(model, crr, speed, theta):
    """u_f of eq. 34 and u_theta of eq. 35, written from MODEL.md section 3."""
    b, g = model.body, model.gravity_mps2
    a_t = 2 * model.cage.radius_m * model.cage.width_m
    u_f = ((0.5 * model.air_density_kgpm3 * b.drag_coefficient * a_t * speed ** 2
            + model.total_mass_kg * g * crr) / (math.sin(theta) + crr * math.cos(theta)))
    return u_f, b.mass_kg * b.com_offset_m * g * math.sin(theta)


def pair_pwm(model, u_f, u_theta, left_right=0.0):
    """Rear pair (2, 4) carries + u_theta / L; ``left_right`` (N) moves thrust
    from the rear right motor 4 to the rear left motor 2."""
    L = model.body.arm_length_m
    rear = 0.5 * (u_f + u_theta / L)
    front = 0.5 * (u_f - u_theta / L)
    forces = (0.5 * front, 0.5 * rear + left_right, 0.5 * front, 0.5 * rear - left_right)
    return [model.propulsion.pwm_for_thrust(f) for f in forces]


def energy(model, st):
    """K (18) + V (19) of the rolling vehicle from what the sensors see."""
    b, c, g = model.body, model.cage, model.gravity_mps2
    R, d = c.radius_m, b.com_offset_m
    phid = st.ground_speed_mps / R
    th, thd = st.theta_rad, -st.q_radps
    psid = st.r_radps * math.cos(th) + st.p_radps * math.sin(th)
    J = b.inertia_kgm2[1] + b.mass_kg * d * d
    i_psi = c.inertia_kgm2[2] + b.inertia_kgm2[0] * math.sin(th) ** 2 + b.inertia_kgm2[2] * math.cos(th) ** 2
    kinetic = (0.5 * model.total_mass_kg * st.ground_speed_mps ** 2 - b.mass_kg * R * d * math.cos(th) * phid * thd
               + 0.5 * J * thd ** 2 + 0.5 * c.inertia_kgm2[1] * phid ** 2 + 0.5 * i_psi * psid ** 2)
    return kinetic + b.mass_kg * g * d * (1 - math.cos(th))


@pytest.mark.parametrize("crr, speed, theta_deg", [(0.015, 3.0, 90.0), (0.030, 4.0, 80.0), (0.090, 3.5, 85.0)])
def test_eq34_35_inputs_hold_steady_rolling(model, crr, speed, theta_deg):
    theta = math.radians(theta_deg)
    u_f, u_th = eq34_35(model, crr, speed, theta)
    plant = Plant(model, crr=crr)
    plant.reset_rolling(speed, theta)
    cmd = pair_pwm(model, u_f, u_th)
    for _ in range(1200):
        st = plant.step(cmd, DT)
    assert st.on_ground
    assert st.ground_speed_mps == pytest.approx(speed, rel=1e-4)
    assert st.theta_rad == pytest.approx(theta, abs=1e-4)
    assert st.pn_m == pytest.approx(speed * 3.0, rel=1e-4) and abs(st.pe_m) < 1e-9
    # 2 % more drive is not steady: it accelerates.
    plant.reset_rolling(speed, theta)
    cmd = pair_pwm(model, 1.02 * u_f, u_th)
    for _ in range(1200):
        st = plant.step(cmd, DT)
    assert st.ground_speed_mps > speed * 1.005


@pytest.mark.parametrize("crr, speed, theta_deg", [(0.015, 3.5, 90.0), (0.030, 4.0, 80.0)])
def test_closed_loop_rolling_needs_eq34_thrust_and_eq35_moment(model, crr, speed, theta_deg):
    """A PI speed loop and a PID pitch loop, started off the target, settle
    on the u_f of eq. 34 and the u_theta of eq. 35 within 1 %."""
    theta = math.radians(theta_deg)
    plant = Plant(model, crr=crr)
    plant.reset_rolling(speed - 0.5, theta - math.radians(8.0))
    st = plant.state
    u_f_i, u_th_i = 0.0, 0.0
    samples = []
    steps = int(20.0 / DT)
    for i in range(steps):
        ev = speed - st.ground_speed_mps
        eth = theta - st.theta_rad
        u_f_i += 1.0 * ev * DT
        u_th_i += 0.3 * eth * DT
        u_f = max(0.0, 0.8 + u_f_i + 1.0 * ev)
        u_th = u_th_i + 0.2 * eth + 0.03 * st.q_radps  # q = -theta'
        st = plant.step(pair_pwm(model, u_f, u_th), DT)
        if i >= steps - int(2.0 / DT):
            samples.append((u_f, u_th))
    u_f_ref, u_th_ref = eq34_35(model, crr, speed, theta)
    u_f_mean = sum(s[0] for s in samples) / len(samples)
    u_th_mean = sum(s[1] for s in samples) / len(samples)
    assert st.ground_speed_mps == pytest.approx(speed, rel=1e-3)
    assert u_f_mean == pytest.approx(u_f_ref, rel=0.01)
    assert u_th_mean == pytest.approx(u_th_ref, rel=0.01)


def test_coasting_decelerates_as_rolling_resistance_and_drag_predict(model):
    crr, v0 = 0.030, 4.0
    plant = Plant(model, crr=crr)
    plant.reset_rolling(v0, 0.0)
    plant.state.thrust_n[:] = [0.0] * 4
    b, c, g = model.body, model.cage, model.gravity_mps2
    R, d, M = c.radius_m, b.com_offset_m, model.total_mass_kg
    J = b.inertia_kgm2[1] + b.mass_kg * d * d
    drag_k = 0.5 * model.air_density_kgpm3 * b.drag_coefficient * 2 * R * c.width_m
    # Initial deceleration: resistance over the effective mass (cage spin, body swing).
    m_eff = M + c.inertia_kgm2[1] / R ** 2 - (b.mass_kg * d) ** 2 / J
    decel = (crr * M * g + drag_k * v0 ** 2) / m_eff
    st = plant.step([1000] * 4, DT)
    assert (v0 - st.ground_speed_mps) / DT == pytest.approx(decel, rel=0.01)
    # Energy bookkeeping over the whole coast: E lost = work of resistance + drag.
    e0 = energy(model, st)
    work = 0.0
    last_v = st.ground_speed_mps
    speeds = []
    while st.time_s < 12.0:
        v = st.ground_speed_mps
        st = plant.step([1000] * 4, DT)
        v_mid = 0.5 * (v + st.ground_speed_mps)
        work += (crr * st.normal_force_n + drag_k * v_mid ** 2) * v_mid * DT
        speeds.append(st.ground_speed_mps)
        assert st.ground_speed_mps <= last_v + 1e-12
        last_v = st.ground_speed_mps
    assert st.ground_speed_mps == 0.0
    assert all(v >= 0.0 for v in speeds)
    assert e0 - energy(model, st) == pytest.approx(work, rel=0.01)


@pytest.mark.parametrize("crr", [0.015, 0.090])
def test_resistance_never_reverses_rolling_or_turning(model, crr):
    plant = Plant(model, crr=crr)
    plant.reset_rolling(0.6, 0.0)
    plant.state.thrust_n[:] = [0.0] * 4
    plant.ground.psid = 2.0
    stopped_at = None
    for _i in range(int(6.0 / DT)):
        st = plant.step([1000] * 4, DT)
        psi_rate = st.r_radps * math.cos(st.theta_rad) + st.p_radps * math.sin(st.theta_rad)
        assert st.ground_speed_mps >= 0.0 and psi_rate >= 0.0
        if st.ground_speed_mps == 0.0 and psi_rate == 0.0 and stopped_at is None:
            stopped_at = st.pn_m, st.yaw_rad
    assert stopped_at is not None
    assert (st.pn_m, st.yaw_rad) == stopped_at  # and it stays put (static friction)


def test_static_friction_holds_a_pitched_vehicle_below_breakaway(model):
    """At rest at pitch theta the cage stays while u_f <= eq. 34 at v = 0."""
    crr, theta = 0.030, math.radians(20.0)
    breakaway, u_th = eq34_35(model, crr, 0.0, theta)
    for factor, moves in ((0.9, False), (1.1, True)):
        plant = Plant(model, crr=crr)
        plant.reset_rolling(0.0, theta)
        cmd = pair_pwm(model, factor * breakaway, u_th)
        plant.state.thrust_n[:] = [model.propulsion.thrust_for_pwm(p) for p in cmd]
        for _ in range(800):
            st = plant.step(cmd, DT)
        assert (st.pn_m > 0.01) is moves
        assert st.theta_rad == pytest.approx(theta, abs=0.01)


def test_left_right_differential_turns_at_90_deg(model):
    """At theta = 90 deg left motors stronger turn the vehicle right
    (clockwise from above), the yaw pair differential does not."""
    crr, speed, theta = 0.015, 3.5, math.pi / 2
    u_f, u_th = eq34_35(model, crr, speed, theta)
    plant = Plant(model, crr=crr)
    plant.reset_rolling(speed, theta)
    cmd = pair_pwm(model, u_f, u_th, left_right=0.2)
    for _ in range(800):
        st = plant.step(cmd, DT)
    assert st.yaw_rad > 0.3 and st.ve_mps > 0.5 and st.pe_m > 0.2
    assert st.roll_rad == 0.0 and st.on_ground
    # A pure yaw-torque differential (CCW pair 1, 2 against CW pair 3, 4) has no
    # vertical component at 90 deg.
    plant.reset_rolling(speed, theta)
    L = model.body.arm_length_m
    rear, front = 0.5 * (u_f + u_th / L), 0.5 * (u_f - u_th / L)
    dy = 0.01
    forces = (0.5 * front + dy, 0.5 * rear + dy, 0.5 * front - dy, 0.5 * rear - dy)
    cmd = [model.propulsion.pwm_for_thrust(f) for f in forces]
    for _ in range(800):
        st = plant.step(cmd, DT)
    assert abs(st.yaw_rad) < 1e-9


def test_yaw_torque_turns_a_level_vehicle_above_turning_resistance(model):
    """At theta = 0 only the yaw moment is vertical; it must beat mu w N."""
    c, g = model.cage, model.gravity_mps2
    kq = model.propulsion.yaw_torque_coeff_m
    for thrust_each, dy, turns in ((1.2, 0.6, True), (0.2, 0.05, False)):
        plant = Plant(model)
        forces = (thrust_each + dy, thrust_each + dy, thrust_each - dy, thrust_each - dy)
        cmd = [model.propulsion.pwm_for_thrust(f) for f in forces]
        tau = 4 * kq * dy
        resistance = c.turn_friction_coeff * c.width_m * (model.total_mass_kg * g - 4 * thrust_each)
        assert (tau > resistance) is turns
        for _ in range(400):
            st = plant.step(cmd, DT)
        assert (st.yaw_rad > 0.01) is turns
        assert st.pn_m == 0.0 and st.on_ground


def test_pitch_moment_acts_the_same_way_on_the_ground_as_in_the_air(model):
    """Front pair stronger is nose up (theta decreasing) in both modes."""
    results = []
    for airborne in (False, True):
        plant = Plant(model)
        if airborne:
            plant.reset_airborne(5.0)
        else:
            plant.reset_rolling(0.0, math.radians(10.0))
        base = plant.state.thrust_n[0]
        cmd = [model.propulsion.pwm_for_thrust(f) for f in (base + 0.2, base, base + 0.2, base)]
        theta0 = plant.state.theta_rad
        for _ in range(20):
            st = plant.step(cmd, DT)
        results.append(st.theta_rad - theta0)
    assert results[0] < -1e-4 and results[1] < -1e-4


def test_wind_from_the_north_rolls_a_north_facing_cage_backwards(model):
    """SIM_WIND_DIR is where the wind comes from: 5 m/s from 0 deg pushes south."""
    plant = Plant(model, crr=0.015, wind_speed_mps=5.0, wind_from_deg=0.0)
    for _ in range(400):
        st = plant.step([1000] * 4, DT)
    assert st.vn_mps < -0.5 and abs(st.pe_m) < 1e-12
    plant = Plant(model, crr=0.015, wind_speed_mps=5.0, wind_from_deg=180.0)
    for _ in range(400):
        st = plant.step([1000] * 4, DT)
    assert st.vn_mps > 0.5


def test_free_rolling_pitching_turning_conserves_the_energy_of_eq18(model):
    """Without resistance, drag or thrust, K (18) + V (19) is a constant of
    the terrestrial equations: this pins the signs of the psi'^2 and
    theta' psi' coupling terms."""
    frictionless = dataclasses.replace(
        model, body=dataclasses.replace(model.body, drag_coefficient=0.0),
        cage=dataclasses.replace(model.cage, turn_friction_coeff=0.0))
    plant = Plant(frictionless, crr=0.0)
    plant.reset_rolling(2.0, math.radians(30.0))
    plant.state.thrust_n[:] = [0.0] * 4
    plant.ground.thd, plant.ground.psid = 1.5, 2.0
    st = plant.step([1000] * 4, DT)
    e0 = energy(model, st)
    swing = []
    for _ in range(int(3.0 / DT)):
        st = plant.step([1000] * 4, DT)
        swing.append(st.theta_rad)
    assert max(swing) - min(swing) > 0.5  # the body really swings and the heading turns
    assert abs(st.r_radps * math.cos(st.theta_rad) + st.p_radps * math.sin(st.theta_rad)) > 0.5
    assert energy(model, st) == pytest.approx(e0, rel=1e-7)
