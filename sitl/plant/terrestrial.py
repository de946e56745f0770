"""Terrestrial mode (eqs. 10-25): the cage rolls without slip or sideslip.

Coordinates (the paper's): cage rotation phi (forward rolling positive),
body pitch theta (0 level, positive nose down), heading psi (here measured
as NED yaw, clockwise from north) and the cage centre's north/east position,
with n' = R phi' cos(psi), e' = R phi' sin(psi) (eq. 17). Body roll is 0.

Lagrange's equations of the kinetic energy (18) and potential (19) with the
generalised forces (20)-(21), M = m_B + m_C, J = I2B + m_B d^2, c = m_B R d:

    (M R^2 + I2C) phi'' - c (cos th th'' - sin th th'^2)
        = u_f R sin th - u_d R - C_rr R N sgn(phi')
    J th'' - c cos th phi'' + (I3B - I1B) sin th cos th psi'^2
        = u_th - m_B g d sin th
    I_psi psi'' + 2 (I1B - I3B) sin th cos th th' psi' = tau_z - mu w N sgn(psi')

with I_psi = I3C + I1B sin^2 th + I3B cos^2 th, N = M g - u_f cos th (eq. 11),
u_d = 1/2 rho C_d A_T v_a |v_a|, A_T = 2 R w (v_a the air-relative speed
along the heading), u_th = -M_y the nose-down pitch moment and tau_z =
M_z cos th + M_x sin th the component of the body moments (FRD) on the
downward vertical (the paper's u_psi cos th - u_phi sin th in its axes): at
90 deg only the left/right thrust difference turns the vehicle. The Coriolis term of the heading equation is
d(I_psi)/dt psi' = 2 (I1B - I3B) sin cos th' psi', which is what conserves the
energy of (18) together with the psi'^2 term of the pitch equation (the
paper prints its sign reversed, I3B - I1B; MODEL.md section 3 has it as derived).

Rolling and turning resistance are friction: they oppose the motion, hold
the vehicle at rest while the drive stays below them (stick test at the start
of each step), and never reverse it (a rate that would cross zero within a
step stops at zero).
"""

from __future__ import annotations

import math

from .model import PlantModel

_TWO_PI = 2.0 * math.pi


def _make_derivative(model: PlantModel):
    """Accelerations of the three coordinates with the model's constants bound."""
    body, cage = model.body, model.cage
    m_b, d, radius = body.mass_kg, body.com_offset_m, cage.radius_m
    i1b, _, i3b = body.inertia_kgm2
    i3c = cage.inertia_kgm2[2]
    a_roll = model.total_mass_kg * radius * radius + cage.inertia_kgm2[1]
    j_pitch = body.inertia_kgm2[1] + m_b * d * d
    inv_j = 1.0 / j_pitch
    c = m_b * radius * d
    aj = a_roll * j_pitch
    c2 = c * c
    mgd = m_b * model.gravity_mps2 * d
    weight = model.total_mass_kg * model.gravity_mps2
    k_drag = 0.5 * model.air_density_kgpm3 * body.drag_coefficient * cage.frontal_area_m2
    d31 = i3b - i1b
    two_d13 = 2.0 * (i1b - i3b)
    mu_w = cage.turn_friction_coeff * cage.width_m
    sin, cos = math.sin, math.cos

    def derivative(phid, th, thd, psid, thrust, u_th, mx, mz, wind_along, roll_friction, turn_friction):
        """(phi'', th'', psi'') for the frozen friction signs and magnitudes.

        ``roll_friction`` is C_rr R times the friction direction (+1 opposes
        forward rolling), or None when the cage sticks; ``turn_friction`` is
        mu w times its direction, or None when the heading sticks.
        """
        s = sin(th)
        co = cos(th)
        normal = weight - thrust * co
        if normal < 0.0:
            normal = 0.0
        q2 = u_th - mgd * s - d31 * s * co * psid * psid
        if roll_friction is None:
            phidd = 0.0
            thdd = q2 * inv_j
        else:
            va = radius * phid - wind_along
            q1 = radius * (thrust * s - k_drag * va * abs(va)) - roll_friction * normal - c * s * thd * thd
            cc = c * co
            inv_det = 1.0 / (aj - c2 * co * co)
            phidd = (q1 * j_pitch + cc * q2) * inv_det
            thdd = (a_roll * q2 + cc * q1) * inv_det
        if turn_friction is None:
            psidd = 0.0
        else:
            psidd = ((mz * co + mx * s - turn_friction * normal - two_d13 * s * co * thd * psid)
                     / (i3c + i1b * s * s + i3b * co * co))
        return phidd, thdd, psidd

    def stick_tests(phid, th, thd, psid, thrust, u_th, mx, mz, wind_along, crr):
        """Friction terms for the next step: (roll_friction, turn_friction)."""
        s = sin(th)
        co = cos(th)
        normal = weight - thrust * co
        if normal < 0.0:
            normal = 0.0
        crr_r = crr * radius
        if phid > 0.0:
            roll = crr_r
        elif phid < 0.0:
            roll = -crr_r
        else:
            # Friction torque that would keep phi'' = 0 (with th'' from the pitch equation).
            q2 = u_th - mgd * s - d31 * s * co * psid * psid
            va = -wind_along
            drive = radius * (thrust * s - k_drag * va * abs(va)) - c * s * thd * thd + c * co * q2 * inv_j
            if abs(drive) <= crr_r * normal:
                roll = None
            else:
                roll = crr_r if drive > 0.0 else -crr_r
        if psid > 0.0:
            turn = mu_w
        elif psid < 0.0:
            turn = -mu_w
        else:
            tau_z = mz * co + mx * s
            if abs(tau_z) <= mu_w * normal:
                turn = None
            else:
                turn = mu_w if tau_z > 0.0 else -mu_w
        return roll, turn

    return derivative, stick_tests


class TerrestrialDynamics:
    """State and fixed-step RK4 integration of the rolling mode."""

    __slots__ = ("pn", "pe", "phi", "phid", "th", "thd", "psi", "psid", "_deriv", "_stick", "_radius", "_max_rate")

    def __init__(self, model: PlantModel):
        self._deriv, self._stick = _make_derivative(model)
        self._radius = model.cage.radius_m
        self._max_rate = math.radians(model.max_body_rate_dps)
        self.pn = self.pe = 0.0
        self.phi = self.phid = 0.0
        self.th = self.thd = 0.0
        self.psi = self.psid = 0.0

    def step(self, dt: float, thrust_n: float, mx: float, my: float, mz: float,
             wind_n: float, wind_e: float, crr: float) -> None:
        """Advance ``dt`` seconds with thrust (N) and body moments (N m, FRD) held."""
        f = self._deriv
        radius = self._radius
        u_th = -my
        phid, th, thd, psi, psid = self.phid, self.th, self.thd, self.psi, self.psid
        cpsi, spsi = math.cos(psi), math.sin(psi)
        wind_along = wind_n * cpsi + wind_e * spsi
        roll_f, turn_f = self._stick(phid, th, thd, psid, thrust_n, u_th, mx, mz, wind_along, crr)
        h = 0.5 * dt

        f1, t1, s1 = f(phid, th, thd, psid, thrust_n, u_th, mx, mz, wind_along, roll_f, turn_f)
        phid2, th2, thd2, psi2, psid2 = phid + h * f1, th + h * thd, thd + h * t1, psi + h * psid, psid + h * s1
        f2, t2, s2 = f(phid2, th2, thd2, psid2, thrust_n, u_th, mx, mz, wind_along, roll_f, turn_f)
        phid3, th3, thd3, psi3, psid3 = phid + h * f2, th + h * thd2, thd + h * t2, psi + h * psid2, psid + h * s2
        f3, t3, s3 = f(phid3, th3, thd3, psid3, thrust_n, u_th, mx, mz, wind_along, roll_f, turn_f)
        phid4, th4, thd4, psi4, psid4 = phid + dt * f3, th + dt * thd3, thd + dt * t3, psi + dt * psid3, psid + dt * s3
        f4, t4, s4 = f(phid4, th4, thd4, psid4, thrust_n, u_th, mx, mz, wind_along, roll_f, turn_f)

        s = dt / 6.0
        cos, sin = math.cos, math.sin
        v1, v2, v3, v4 = radius * phid, radius * phid2, radius * phid3, radius * phid4
        c2, c3, c4 = cos(psi2), cos(psi3), cos(psi4)
        s2_, s3_, s4_ = sin(psi2), sin(psi3), sin(psi4)
        self.pn += s * (v1 * cpsi + 2.0 * (v2 * c2 + v3 * c3) + v4 * c4)
        self.pe += s * (v1 * spsi + 2.0 * (v2 * s2_ + v3 * s3_) + v4 * s4_)
        self.phi += s * (phid + 2.0 * (phid2 + phid3) + phid4)
        th += s * (thd + 2.0 * (thd2 + thd3) + thd4)
        psi += s * (psid + 2.0 * (psid2 + psid3) + psid4)
        new_phid = phid + s * (f1 + 2.0 * (f2 + f3) + f4)
        new_psid = psid + s * (s1 + 2.0 * (s2 + s3) + s4)
        thd += s * (t1 + 2.0 * (t2 + t3) + t4)
        lim = self._max_rate
        self.thd = lim if thd > lim else (-lim if thd < -lim else thd)
        if new_psid > lim:
            new_psid = lim
        elif new_psid < -lim:
            new_psid = -lim
        # Friction stops a rate at zero; the next step's stick test decides.
        if roll_f is None or new_phid * roll_f < 0.0:
            new_phid = 0.0
        if turn_f is None or new_psid * turn_f < 0.0:
            new_psid = 0.0
        self.phid = new_phid
        self.psid = new_psid
        if th > math.pi:
            th -= _TWO_PI
        elif th <= -math.pi:
            th += _TWO_PI
        if psi > math.pi:
            psi -= _TWO_PI
        elif psi <= -math.pi:
            psi += _TWO_PI
        self.th = th
        self.psi = psi
