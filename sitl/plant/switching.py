"""Transitions between the aerial and the terrestrial mode (MODEL.md section 4).

Touchdown (cage centre at or below its resting height while descending) is
a plastic impact on a rough floor: the velocity along the vertical and along
the cage axis is lost, the body roll and roll rate go to zero, and the cage
rolls without slip from then on (forward velocity = R phi'). The impulses act
at the contact point and the hinge, so they do no work on the three ground
coordinates: the generalised momenta p_phi (the angular momentum about the
contact line), p_theta (the body's about the hinge) and p_psi (about the
vertical) are conserved, and the post-impact rates follow from the mass
matrix of (18). If the cage already spins at v / R the forward velocity is
kept; if it spins slower, the friction impulse spins it up at the expense of
the forward velocity (a non-spinning cage landing at v rolls off at about
0.83 v). The kinetic energy can only drop.

Lift-off (N = M g - u_f cos th < 0) keeps the velocity of every point: the
cage centre leaves with R phi' along the heading, the body with its pitch and
heading rates, the cage with its spin. Momentum and kinetic energy are
continuous (up to the paper's neglect of m_B d^2 sin^2 th psi'^2 in (18)).
"""

from __future__ import annotations

import math

from .aerial import AerialDynamics
from .model import PlantModel
from .terrestrial import TerrestrialDynamics


def touchdown(air: AerialDynamics, ground: TerrestrialDynamics, model: PlantModel) -> None:
    """Set ``ground`` from ``air`` at impact (see the module docstring)."""
    body, cage = model.body, model.cage
    m_b, d, radius = body.mass_kg, body.com_offset_m, cage.radius_m
    mass = model.total_mass_kg
    i1b, i2b, i3b = body.inertia_kgm2
    i1c, i2c, i3c = cage.inertia_kgm2
    qw, qx, qy, qz = air.qw, air.qx, air.qy, air.qz
    # Body axes in NED (columns of the rotation body -> NED).
    xb = (1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy + qw * qz), 2.0 * (qx * qz - qw * qy))
    yb = (2.0 * (qx * qy - qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz + qw * qx))
    zb = (2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))
    p, q, r = air.p, air.q, air.r
    omega = tuple(xb[i] * p + yb[i] * q + zb[i] * r for i in range(3))
    h_body = tuple(i1b * p * xb[i] + i2b * q * yb[i] + i3b * r * zb[i] for i in range(3))
    h_cage = tuple(i1c * p * xb[i] + i2c * air.cage_spin_radps * yb[i] + i3c * r * zb[i] for i in range(3))
    k_gb = cage.mass_kg * d / mass
    v_g = (air.vn, air.ve, air.vd)
    v_b = _add(v_g, _cross(omega, _scale(zb, k_gb)))
    # Configuration after the impact: hinge axis horizontal, roll 0.
    psi = math.atan2(-yb[0], yb[1])
    hn, he = math.cos(psi), math.sin(psi)
    th = math.atan2(-(zb[0] * hn + zb[1] * he), zb[2])
    st, ct = math.sin(th), math.cos(th)
    heading = (hn, he, 0.0)
    hinge = (-he, hn, 0.0)
    down = (0.0, 0.0, 1.0)
    z_new = (-hn * st, -he * st, ct)
    # Generalised momenta of the three ground coordinates, from the
    # pre-impact momenta (impulses at the contact and the hinge do no work
    # on them).
    p_phi = radius * mass * _dot(heading, v_g) - _dot(h_cage, hinge)
    p_th = m_b * _dot(v_b, _cross(hinge, _scale(z_new, -d))) - _dot(h_body, hinge)
    p_psi = m_b * _dot(v_b, _cross(down, _scale(z_new, d))) + _dot(h_body, down) + _dot(h_cage, down)
    a_roll = mass * radius * radius + i2c
    j_pitch = i2b + m_b * d * d
    c = m_b * radius * d * ct
    det = a_roll * j_pitch - c * c
    k_go = m_b * d / mass
    ground.pn = air.pn - k_go * zb[0]
    ground.pe = air.pe - k_go * zb[1]
    ground.th = th
    ground.psi = psi
    ground.phid = (j_pitch * p_phi + c * p_th) / det
    ground.thd = (a_roll * p_th + c * p_phi) / det
    ground.psid = p_psi / (i3c + i1b * st * st + i3b * ct * ct)
    ground.phi = air.cage_rel_rad + th


def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _scale(a, k):
    return (a[0] * k, a[1] * k, a[2] * k)


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def liftoff(ground: TerrestrialDynamics, air: AerialDynamics, model: PlantModel) -> None:
    """Set ``air`` from ``ground`` when the normal force would turn negative."""
    radius_m = model.cage.radius_m
    offset_o_m = model.body.mass_kg * model.body.com_offset_m / model.total_mass_kg
    th, psi = ground.th, ground.psi
    ch, sh = math.cos(0.5 * psi), math.sin(0.5 * psi)
    cp, sp = math.cos(-0.5 * th), math.sin(-0.5 * th)
    air.qw, air.qx, air.qy, air.qz = ch * cp, -sh * sp, ch * sp, sh * cp
    st, ct = math.sin(th), math.cos(th)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    air.p = ground.psid * st
    air.q = -ground.thd
    air.r = ground.psid * ct
    air.cage_spin_radps = -ground.phid
    air.cage_rel_rad = ground.phi - th
    # G = O + k z, body z in NED = (-cos psi sin th, -sin psi sin th, cos th).
    k = offset_o_m
    zn, ze, zd = -cpsi * st, -spsi * st, ct
    air.pn = ground.pn + k * zn
    air.pe = ground.pe + k * ze
    air.pd = k * zd
    # v_G = v_O + k dz/dt.
    thd, psid = ground.thd, ground.psid
    v = radius_m * ground.phid
    air.vn = v * cpsi + k * (spsi * st * psid - cpsi * ct * thd)
    air.ve = v * spsi + k * (-cpsi * st * psid - spsi * ct * thd)
    air.vd = -k * st * thd
