"""Touchdown and lift-off: what they conserve, what they dissipate."""

from __future__ import annotations

import dataclasses
import math

import pytest

from sitl.plant import Plant, PlantModel

DT = 1.0 / 400.0


@pytest.fixture(scope="module")
def model():
    return PlantModel.load()


def aerial_energy(model, plant):
    """Kinetic energy of the flying vehicle: G's translation, the rigid body's
    rotation and the free cage spin, plus gravity (height of G)."""
    air = plant.air
    ixx, iyy, izz = air.inertia_kgm2
    return (0.5 * model.total_mass_kg * (air.vn ** 2 + air.ve ** 2 + air.vd ** 2)
            + 0.5 * (ixx * air.p ** 2 + iyy * air.q ** 2 + izz * air.r ** 2)
            + 0.5 * model.cage.inertia_kgm2[1] * air.cage_spin_radps ** 2
            - model.total_mass_kg * model.gravity_mps2 * air.pd)


def ground_energy(model, plant):
    """K (18) + V (19), with gravity measured from the same datum as in the air."""
    gr = plant.ground
    b, c, g = model.body, model.cage, model.gravity_mps2
    R, d = c.radius_m, b.com_offset_m
    J = b.inertia_kgm2[1] + b.mass_kg * d * d
    s, co = math.sin(gr.th), math.cos(gr.th)
    i_psi = c.inertia_kgm2[2] + b.inertia_kgm2[0] * s * s + b.inertia_kgm2[2] * co * co
    kinetic = (0.5 * (model.total_mass_kg * R * R + c.inertia_kgm2[1]) * gr.phid ** 2
               - b.mass_kg * R * d * co * gr.phid * gr.thd + 0.5 * J * gr.thd ** 2 + 0.5 * i_psi * gr.psid ** 2)
    # Height of G above O's resting height: -(m_B d / M) cos th.
    return kinetic - b.mass_kg * g * d * co


def set_attitude(air, roll, pitch, yaw):
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    air.qw, air.qx = cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy
    air.qy, air.qz = cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy


def land(plant):
    """Step with the motors off until touchdown; (state, energy) just before."""
    plant.state.thrust_n[:] = [0.0] * 4
    while True:
        before = plant.state.snapshot()
        e_before = aerial_energy(plant.model, plant)
        plant.step([1000] * 4, DT)
        if plant.state.on_ground:
            return before, e_before


def ground_momenta(model, st):
    """p_phi and p_theta of (18) from the sensed ground state."""
    b, c = model.body, model.cage
    R, d = c.radius_m, b.com_offset_m
    phid, thd, th = st.ground_speed_mps / R, -st.q_radps, st.theta_rad
    coupling = b.mass_kg * R * d * math.cos(th)
    a_roll = model.total_mass_kg * R * R + c.inertia_kgm2[1]
    j_pitch = b.inertia_kgm2[1] + b.mass_kg * d * d
    return a_roll * phid - coupling * thd, j_pitch * thd - coupling * phid


def test_touchdown_is_plastic_no_slip_and_dissipative(model):
    plant = Plant(model)
    plant.reset_airborne(0.3)
    air = plant.air
    # Moving north-east-down, pitched nose down 20 deg, rolled 10 deg, rotating, cage spinning.
    set_attitude(air, math.radians(10.0), math.radians(-20.0), math.radians(30.0))
    air.vn, air.ve, air.vd = 2.0, 1.0, 1.5
    air.p, air.q, air.r = 0.3, -0.5, 0.2
    air.cage_spin_radps = -4.0
    before, e_before = land(plant)
    st = plant.state
    # Heading after the impact: the hinge axis (body y) made horizontal.
    qw, qx, qy, qz = before.qw, before.qx, before.qy, before.qz
    heading = math.atan2(-2 * (qx * qy - qw * qz), 1 - 2 * (qx * qx + qz * qz))
    assert st.yaw_rad == pytest.approx(heading, abs=0.01)
    assert st.vd_mps == 0.0 and st.pd_m == 0.0 and st.roll_rad == 0.0
    assert -st.vn_mps * math.sin(st.yaw_rad) + st.ve_mps * math.cos(st.yaw_rad) == pytest.approx(0.0, abs=1e-12)
    assert st.ground_speed_mps > 0.5
    lost = e_before - ground_energy(model, plant)
    assert lost > 0.5 * model.total_mass_kg * before.vd_mps ** 2 * 0.9


def test_landing_of_a_still_cage_conserves_angular_momentum_about_the_contact(model):
    """Level, not rotating, cage not spinning, forward speed v: the angular
    momentum about the contact line M v (R - k) (G is k = m_B d / M below O)
    and the body's about the hinge -m_B d v are what the rolling state holds."""
    plant = Plant(model)
    plant.reset_airborne(0.2)
    plant.air.vn, plant.air.vd = 2.0, 1.0
    before, e_before = land(plant)
    st = plant.state
    b, M, R = model.body, model.total_mass_kg, model.cage.radius_m
    v = before.vn_mps
    k = b.mass_kg * b.com_offset_m / M
    p_phi, p_th = ground_momenta(model, st)
    assert p_phi + p_th == pytest.approx(M * v * (R - k), rel=1e-3)
    assert p_th == pytest.approx(-b.mass_kg * b.com_offset_m * v, rel=1e-3)
    assert 0.75 * v < st.ground_speed_mps < 0.9 * v  # the cage was spun up by the floor
    assert ground_energy(model, plant) < e_before - 0.5 * M * before.vd_mps ** 2


def test_landing_with_matching_cage_spin_keeps_the_forward_velocity(model):
    """(In still air without drag, so the spin still matches at the impact.)"""
    model = dataclasses.replace(model, body=dataclasses.replace(model.body, frontal_area_m2=0.0, top_area_m2=0.0))
    plant = Plant(model)
    plant.reset_airborne(0.2)
    v = 2.5
    plant.air.vn, plant.air.vd = v, 1.0
    plant.air.cage_spin_radps = -v / model.cage.radius_m
    before, e_before = land(plant)
    st = plant.state
    assert st.ground_speed_mps == pytest.approx(before.vn_mps, rel=1e-9)
    assert st.q_radps == pytest.approx(0.0, abs=1e-9)
    # Exactly the vertical kinetic energy at the impact, which happens within the last step.
    lost = e_before - ground_energy(model, plant)
    half_m = 0.5 * model.total_mass_kg
    assert half_m * before.vd_mps ** 2 < lost < half_m * (before.vd_mps + model.gravity_mps2 * DT) ** 2


@pytest.mark.parametrize("theta_deg, thd, psid", [(30.0, 0.0, 0.0), (60.0, 0.8, 0.0), (20.0, -0.5, 0.6)])
def test_lift_off_keeps_velocity_momentum_and_energy(model, theta_deg, thd, psid):
    theta = math.radians(theta_deg)
    plant = Plant(model)
    plant.reset_rolling(2.0, theta, yaw_rad=0.4)
    plant.ground.thd, plant.ground.psid = thd, psid
    plant._publish_ground(0.0)
    before = plant.state.snapshot()
    e_before = ground_energy(model, plant)
    # Enough thrust to unload the ground: u_f cos th > M g.
    f = 1.2 * model.total_mass_kg * model.gravity_mps2 / math.cos(theta) / 4
    plant.state.thrust_n[:] = [f] * 4
    plant.step([model.propulsion.pwm_for_thrust(f)] * 4, 1e-9)
    st = plant.state
    assert not st.on_ground
    for key in ("pn_m", "pe_m", "pd_m", "vn_mps", "ve_mps", "vd_mps", "pitch_rad", "q_radps",
                "p_radps", "r_radps", "cage_rel_angle_rad"):
        assert getattr(st, key) == pytest.approx(getattr(before, key), abs=1e-6), key
    # Energy: equal up to the m_B d^2 sin^2 th psi'^2 / 2 the paper's (18) leaves out.
    neglected = 0.5 * model.body.mass_kg * model.body.com_offset_m ** 2 * math.sin(theta) ** 2 * psid ** 2
    assert aerial_energy(model, plant) == pytest.approx(e_before + neglected, abs=1e-6)


def test_hop_lands_without_sinking_or_gaining_energy(model):
    """Lift off while rolling, cut the motors, come back down: the floor holds
    the cage and the landing only dissipates."""
    plant = Plant(model)
    plant.reset_rolling(2.0, math.radians(40.0))
    f_hop = 1.3 * model.total_mass_kg * model.gravity_mps2 / math.cos(math.radians(40.0)) / 4
    hop = [model.propulsion.pwm_for_thrust(f_hop)] * 4
    modes = []
    e_air = None
    landed = False
    for i in range(int(2.0 / DT)):
        st = plant.step(hop if i < 60 else [1000] * 4, DT)
        modes.append(st.on_ground)
        assert st.pd_m <= 1e-12
        if not st.on_ground:
            e_air = aerial_energy(model, plant)
        elif e_air is not None and not landed:
            landed = True
            assert ground_energy(model, plant) < e_air
    assert modes[0] is True and False in modes and modes[-1] is True and landed
