"""Aerial mode (eqs. 1-9): quadrotor and cage fly as one rigid body.

Internal convention: the combined centre of mass G in NED from home (the
down origin is the cage centre's resting height), its velocity, the body
attitude as a quaternion body FRD -> NED and the body rates (FRD). The cage
adds its mass and its inertia about body x and z; about its own axis (body
y) it spins freely on frictionless bearings, so its spin rate
``cage_spin_radps`` is constant in the air and enters only as a gyroscopic
term, and the body's pitch inertia about G is I2B + mu d^2 (mu = m_B m_C / M).

Forces: gravity, thrust u_f along body -z and drag u_d = 1/2 rho C_d A_f
v_a^2 against the air-relative velocity, A_f = a_f cos(t) + a_t sin(t) (eq.
4) with t the angle between the airflow and the rotor plane (the paper's
pitch in level flight). Blade flapping (eqs. 5-6) and the forward-flight
thrust ratio (eqs. 7-9) are evaluated once per step from the state at its
start when the model file enables them.
"""

from __future__ import annotations

import math

from .model import PlantModel


def _make_derivative(model: PlantModel):
    """The right-hand side of eqs. 1-2 with the model's constants bound."""
    body, cage = model.body, model.cage
    mass = model.total_mass_kg
    mu = body.mass_kg * cage.mass_kg / mass
    d2 = body.com_offset_m ** 2
    ixx = body.inertia_kgm2[0] + cage.inertia_kgm2[0] + mu * d2
    iyy = body.inertia_kgm2[1] + mu * d2
    izz = body.inertia_kgm2[2] + cage.inertia_kgm2[2]
    inv_ixx, inv_iyy, inv_izz = 1.0 / ixx, 1.0 / iyy, 1.0 / izz
    c_yz, c_zx, c_xy = izz - iyy, ixx - izz, iyy - ixx
    g = model.gravity_mps2
    k_drag = 0.5 * model.air_density_kgpm3 * body.drag_coefficient / mass
    a_front, a_top = body.frontal_area_m2, body.top_area_m2
    sqrt = math.sqrt

    def derivative(vn, ve, vd, qw, qx, qy, qz, p, q, r, thrust_per_kg, mx, my, mz, h_cage, wind_n, wind_e):
        """Accelerations (NED), quaternion rate and body angular acceleration."""
        zx = 2.0 * (qx * qz + qw * qy)
        zy = 2.0 * (qy * qz - qw * qx)
        zz = 1.0 - 2.0 * (qx * qx + qy * qy)
        an = -thrust_per_kg * zx
        ae = -thrust_per_kg * zy
        ad = g - thrust_per_kg * zz
        un = vn - wind_n
        ue = ve - wind_e
        va2 = un * un + ue * ue + vd * vd
        if va2 > 1e-12:
            va = sqrt(va2)
            s = abs(un * zx + ue * zy + vd * zz) / va
            if s > 1.0:
                s = 1.0
            k = k_drag * (a_front * sqrt(1.0 - s * s) + a_top * s) * va
            an -= k * un
            ae -= k * ue
            ad -= k * vd
        return (an, ae, ad,
                -0.5 * (qx * p + qy * q + qz * r),
                0.5 * (qw * p + qy * r - qz * q),
                0.5 * (qw * q - qx * r + qz * p),
                0.5 * (qw * r + qx * q - qy * p),
                (mx - c_yz * q * r + h_cage * r) * inv_ixx,
                (my - c_zx * r * p) * inv_iyy,
                (mz - c_xy * p * q - h_cage * p) * inv_izz)

    return derivative, (ixx, iyy, izz)


class AerialDynamics:
    """State and fixed-step RK4 integration of the aerial mode."""

    __slots__ = ("pn", "pe", "pd", "vn", "ve", "vd", "qw", "qx", "qy", "qz", "p", "q", "r",
                 "cage_spin_radps", "cage_rel_rad", "inertia_kgm2", "_deriv", "_inv_mass",
                 "_i2c", "_flap", "_ratio", "_rho", "_max_rate")

    def __init__(self, model: PlantModel):
        self._deriv, self.inertia_kgm2 = _make_derivative(model)
        self._inv_mass = 1.0 / model.total_mass_kg
        self._i2c = model.cage.inertia_kgm2[1]
        self._flap = model.blade_flapping if model.blade_flapping.enabled else None
        self._ratio = model.thrust_ratio if model.thrust_ratio.enabled else None
        self._rho = model.air_density_kgpm3
        self._max_rate = math.radians(model.max_body_rate_dps)
        self.pn = self.pe = self.pd = 0.0
        self.vn = self.ve = self.vd = 0.0
        self.qw, self.qx, self.qy, self.qz = 1.0, 0.0, 0.0, 0.0
        self.p = self.q = self.r = 0.0
        self.cage_spin_radps = 0.0
        self.cage_rel_rad = 0.0

    def air_velocity_body(self, wind_n: float, wind_e: float) -> tuple[float, float, float]:
        """The vehicle's velocity relative to the air in body FRD (m/s)."""
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        un, ue, ud = self.vn - wind_n, self.ve - wind_e, self.vd
        return ((1.0 - 2.0 * (qy * qy + qz * qz)) * un + 2.0 * (qx * qy + qw * qz) * ue
                + 2.0 * (qx * qz - qw * qy) * ud,
                2.0 * (qx * qy - qw * qz) * un + (1.0 - 2.0 * (qx * qx + qz * qz)) * ue
                + 2.0 * (qy * qz + qw * qx) * ud,
                2.0 * (qx * qz + qw * qy) * un + 2.0 * (qy * qz - qw * qx) * ue
                + (1.0 - 2.0 * (qx * qx + qy * qy)) * ud)

    def step(self, dt: float, thrust_n: float, mx: float, my: float, mz: float,
             wind_n: float, wind_e: float) -> None:
        """Advance ``dt`` seconds with thrust (N) and body moments (N m, FRD) held."""
        if self._flap is not None or self._ratio is not None:
            thrust_n, mx, my, mz = self._aero_effects(thrust_n, mx, my, mz, wind_n, wind_e)
        f = self._deriv
        tpk = thrust_n * self._inv_mass
        omega_c = self.cage_spin_radps
        hc = self._i2c * omega_c
        h = 0.5 * dt
        vn, ve, vd = self.vn, self.ve, self.vd
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        p, q, r = self.p, self.q, self.r

        a1n, a1e, a1d, w1, x1, y1, z1, p1, q1, r1 = f(
            vn, ve, vd, qw, qx, qy, qz, p, q, r, tpk, mx, my, mz, hc, wind_n, wind_e)
        vn2, ve2, vd2 = vn + h * a1n, ve + h * a1e, vd + h * a1d
        pr2, qr2, rr2 = p + h * p1, q + h * q1, r + h * r1
        a2n, a2e, a2d, w2, x2, y2, z2, p2, q2, r2 = f(
            vn2, ve2, vd2, qw + h * w1, qx + h * x1, qy + h * y1, qz + h * z1,
            pr2, qr2, rr2, tpk, mx, my, mz, hc, wind_n, wind_e)
        vn3, ve3, vd3 = vn + h * a2n, ve + h * a2e, vd + h * a2d
        pr3, qr3, rr3 = p + h * p2, q + h * q2, r + h * r2
        a3n, a3e, a3d, w3, x3, y3, z3, p3, q3, r3 = f(
            vn3, ve3, vd3, qw + h * w2, qx + h * x2, qy + h * y2, qz + h * z2,
            pr3, qr3, rr3, tpk, mx, my, mz, hc, wind_n, wind_e)
        vn4, ve4, vd4 = vn + dt * a3n, ve + dt * a3e, vd + dt * a3d
        pr4, qr4, rr4 = p + dt * p3, q + dt * q3, r + dt * r3
        a4n, a4e, a4d, w4, x4, y4, z4, p4, q4, r4 = f(
            vn4, ve4, vd4, qw + dt * w3, qx + dt * x3, qy + dt * y3, qz + dt * z3,
            pr4, qr4, rr4, tpk, mx, my, mz, hc, wind_n, wind_e)

        s = dt / 6.0
        self.pn += s * (vn + 2.0 * (vn2 + vn3) + vn4)
        self.pe += s * (ve + 2.0 * (ve2 + ve3) + ve4)
        self.pd += s * (vd + 2.0 * (vd2 + vd3) + vd4)
        self.cage_rel_rad += s * (q + 2.0 * (qr2 + qr3) + qr4) - dt * omega_c
        self.vn = vn + s * (a1n + 2.0 * (a2n + a3n) + a4n)
        self.ve = ve + s * (a1e + 2.0 * (a2e + a3e) + a4e)
        self.vd = vd + s * (a1d + 2.0 * (a2d + a3d) + a4d)
        lim = self._max_rate
        p += s * (p1 + 2.0 * (p2 + p3) + p4)
        q += s * (q1 + 2.0 * (q2 + q3) + q4)
        r += s * (r1 + 2.0 * (r2 + r3) + r4)
        self.p = lim if p > lim else (-lim if p < -lim else p)
        self.q = lim if q > lim else (-lim if q < -lim else q)
        self.r = lim if r > lim else (-lim if r < -lim else r)
        qw += s * (w1 + 2.0 * (w2 + w3) + w4)
        qx += s * (x1 + 2.0 * (x2 + x3) + x4)
        qy += s * (y1 + 2.0 * (y2 + y3) + y4)
        qz += s * (z1 + 2.0 * (z2 + z3) + z4)
        n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self.qw, self.qx, self.qy, self.qz = qw * n, qx * n, qy * n, qz * n

    def _aero_effects(self, thrust_n, mx, my, mz, wind_n, wind_e):
        """Thrust ratio (eqs. 7-9) and flapping moments (eqs. 5-6) from the
        air-relative velocity at the start of the step."""
        vx, vy, vz = self.air_velocity_body(wind_n, wind_e)
        v_plane = math.sqrt(vx * vx + vy * vy)
        if self._ratio is not None and thrust_n > 0.0:
            ratio = thrust_ratio(thrust_n, v_plane, vz, self._rho, self._ratio.rotor_radius_m)
            thrust_n *= ratio
            mx *= ratio
            my *= ratio
            mz *= ratio
        if self._flap is not None and v_plane > 1e-6:
            flap = self._flap
            beta = flap.flap_gain_rad_per_mps * v_plane
            moment = flap.blade_stiffness_nm_per_rad * beta + thrust_n * flap.rotor_height_m * math.sin(beta)
            mx -= moment * vy / v_plane
            my += moment * vx / v_plane
        return thrust_n, mx, my, mz


def thrust_ratio(hover_thrust_n: float, v_plane_mps: float, v_axial_mps: float,
                 rho_kgpm3: float, rotor_radius_m: float) -> float:
    """u_f / u_f@hover of eqs. 7-9 for four rotors sharing ``hover_thrust_n``.

    ``v_plane_mps`` is the airspeed in the rotor plane (v_a cos alpha) and
    ``v_axial_mps`` the vehicle's air-relative velocity along body +z, i.e.
    against the thrust (v_a sin alpha: negative when the vehicle moves along
    its thrust, in a climb or a forward-tilted cruise, which lowers the
    thrust; positive in a descent). The induced
    velocity v_i of eq. 9 is solved by Newton's method. The ratio is kept
    within 0..2, outside which momentum theory does not hold (windmill
    states).
    """
    area = math.pi * rotor_radius_m * rotor_radius_m
    vh2 = hover_thrust_n / (8.0 * rho_kgpm3 * area)
    vh = math.sqrt(vh2)
    v = vh + max(v_axial_mps, 0.0)
    for _ in range(12):
        u = v - v_axial_mps
        root = math.sqrt(v_plane_mps * v_plane_mps + u * u)
        g = v * root - vh2
        dg = root + v * u / root if root > 0.0 else 1.0
        v_new = v - g / dg
        if v_new <= 0.0:
            v_new = 0.5 * v
        if abs(v_new - v) < 1e-9:
            v = v_new
            break
        v = v_new
    denom = v - v_axial_mps
    if denom <= 0.5 * vh:
        return 2.0
    return min(2.0, max(0.0, vh / denom))
