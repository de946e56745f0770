"""The paper's analytic range model (eqs. 27-39) on the plant model file.

Range at constant speed (27): D = E v / P, with E the battery's usable energy
(``battery.usable_energy_j``) and P the electrical power of the four
propellers, eq. 26 applied PER PROPELLER: P_i = a1 f_i^2 + a2 f_i + a3.

- Flight (28)-(32): u_f = m_B g / cos(th) (the paper's aerial analysis uses
  the quadrotor's mass, MODEL.md section 8), v = sqrt(2 m_B g tan th /
  (rho C_d A_f)) with A_f of eq. 4, each motor at u_f / 4, so
  P = (a1 / 4) u_f^2 + a2 u_f + 4 a3.
- Rolling (34)-(38): u_f of eq. 34 with M = m_B + m_C and the cage's frontal
  area A_T = 2 R w; the rear pair (on top at th = 90 deg) gives the paper's
  f1 and the front pair f2 of eq. 37, each pair split over its two motors,
  so P = (a1 / 2)(f1^2 + f2^2) + a2 (f1 + f2) + 4 a3.
- Optimum (39): maximise D_T over v and 0 < th <= 90 deg subject to f2 >= 0.

The paper prints whole-vehicle power forms that are not consistent with
one another under any single reading; eq. 26 per propeller is, and it is
what MODEL.md section 8 states and what is implemented.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from scipy.optimize import brentq, minimize, minimize_scalar

from sitl.plant.model import PlantModel

_HALF_PI = 0.5 * math.pi
_THETA_MIN = math.radians(0.5)


@dataclass(frozen=True)
class OperatingPoint:
    """A constant-speed operating point and the range it gives."""

    theta_rad: float
    speed_mps: float
    power_w: float
    range_km: float

    @property
    def time_min(self) -> float:
        """Operation time (min) at this point: D / v."""
        return self.range_km * 1000.0 / self.speed_mps / 60.0

    @property
    def theta_deg(self) -> float:
        """Pitch (deg)."""
        return math.degrees(self.theta_rad)


def _energy_j(model: PlantModel) -> float:
    return model.battery.usable_energy_j


def propeller_power_w(model: PlantModel, thrust_n: float) -> float:
    """Eq. 26 for one propeller producing ``thrust_n`` (N)."""
    return model.propulsion.power_w(thrust_n)


# ---------------------------------------------------------------------- flight
def hover_power_w(model: PlantModel) -> float:
    """Hover power (W) of the aerial analysis: u_f = m_B g over four propellers."""
    return 4.0 * propeller_power_w(model, 0.25 * model.body.mass_kg * model.gravity_mps2)


def flight_point(model: PlantModel, theta_rad: float) -> OperatingPoint:
    """Level flight at pitch ``theta_rad`` (eqs. 29-32)."""
    b = model.body
    g = model.gravity_mps2
    u_f = b.mass_kg * g / math.cos(theta_rad)
    area = b.frontal_area_m2 * math.cos(theta_rad) + b.top_area_m2 * math.sin(theta_rad)
    speed = math.sqrt(2.0 * b.mass_kg * g * math.tan(theta_rad) / (model.air_density_kgpm3 * b.drag_coefficient * area))
    power = 4.0 * propeller_power_w(model, 0.25 * u_f)
    return OperatingPoint(theta_rad, speed, power, _energy_j(model) * speed / power / 1000.0)


def flight_optimum(model: PlantModel) -> OperatingPoint:
    """The pitch that maximises the aerial range (eq. 32)."""
    res = minimize_scalar(lambda th: -flight_point(model, th).range_km,
                          bounds=(_THETA_MIN, math.radians(80.0)), method="bounded",
                          options={"xatol": 1e-7})
    return flight_point(model, float(res.x))


def flight_theta_for_speed(model: PlantModel, speed_mps: float) -> float:
    """The level-flight pitch (rad) that gives ``speed_mps`` (eq. 31 inverted)."""
    return brentq(lambda th: flight_point(model, th).speed_mps - speed_mps, 1e-9, math.radians(89.0), xtol=1e-12)


def flight_range_km(model: PlantModel, speed_mps: float) -> float:
    """Aerial range (km) flying level at ``speed_mps``."""
    return flight_point(model, flight_theta_for_speed(model, speed_mps)).range_km


# ---------------------------------------------------------------------- ground
def ground_thrusts(model: PlantModel, crr: float, speed_mps: float, theta_rad: float) -> tuple[float, float, float]:
    """(u_f, f1, f2) in N for steady rolling (eqs. 34, 35, 37): f1 the rear
    (upper) pair, f2 the front pair."""
    b, c = model.body, model.cage
    g = model.gravity_mps2
    s, co = math.sin(theta_rad), math.cos(theta_rad)
    drag = 0.5 * model.air_density_kgpm3 * b.drag_coefficient * c.frontal_area_m2 * speed_mps * speed_mps
    u_f = (drag + model.total_mass_kg * g * crr) / (s + crr * co)
    pitch_share = b.com_offset_m / b.arm_length_m * b.mass_kg * g * s
    return u_f, 0.5 * (u_f + pitch_share), 0.5 * (u_f - pitch_share)


def ground_power_w(model: PlantModel, crr: float, speed_mps: float, theta_rad: float) -> float:
    """Electrical power (W) of steady rolling: each pair's thrust over its two motors."""
    _, f1, f2 = ground_thrusts(model, crr, speed_mps, theta_rad)
    return 2.0 * (propeller_power_w(model, 0.5 * f1) + propeller_power_w(model, 0.5 * f2))


def ground_range_km(model: PlantModel, crr: float, speed_mps: float, theta_rad: float) -> float:
    """Terrestrial range (km) rolling at ``speed_mps`` and pitch ``theta_rad``
    on a surface of rolling resistance ``crr`` (eq. 38).

    The formula holds where the pitch can be held (f2 >= 0, see
    :func:`ground_feasible`); elsewhere it is the range the power of eq. 38
    would give, not one the vehicle can reach.
    """
    return _energy_j(model) * speed_mps / ground_power_w(model, crr, speed_mps, theta_rad) / 1000.0


def ground_feasible(model: PlantModel, crr: float, speed_mps: float, theta_rad: float) -> bool:
    """Whether the front pair's thrust f2 of eq. 37 is non-negative."""
    return ground_thrusts(model, crr, speed_mps, theta_rad)[2] >= 0.0


def ground_point(model: PlantModel, crr: float, speed_mps: float, theta_rad: float) -> OperatingPoint:
    """Steady rolling at (speed, pitch) as an :class:`OperatingPoint`."""
    power = ground_power_w(model, crr, speed_mps, theta_rad)
    return OperatingPoint(theta_rad, speed_mps, power, _energy_j(model) * speed_mps / power / 1000.0)


def ground_max_theta_rad(model: PlantModel, crr: float, speed_mps: float) -> float:
    """The largest pitch in (0, 90 deg] that can be held at ``speed_mps`` (f2 >= 0)."""
    def f2(th: float) -> float:
        return ground_thrusts(model, crr, speed_mps, th)[2]

    if f2(_HALF_PI) >= 0.0:
        return _HALF_PI
    if f2(_THETA_MIN) < 0.0:
        return _THETA_MIN
    return brentq(f2, _THETA_MIN, _HALF_PI, xtol=1e-12)


def ground_min_speed_mps(model: PlantModel, crr: float, theta_rad: float) -> float:
    """The minimum rolling speed (m/s) at which ``theta_rad`` can be held (f2 = 0)."""
    def f2(v: float) -> float:
        return ground_thrusts(model, crr, v, theta_rad)[2]

    if f2(0.0) >= 0.0:
        return 0.0
    return brentq(f2, 0.0, 100.0, xtol=1e-12)


def ground_best_at_speed(model: PlantModel, crr: float, speed_mps: float) -> OperatingPoint:
    """The pitch that maximises the rolling range at ``speed_mps`` (f2 >= 0)."""
    top = ground_max_theta_rad(model, crr, speed_mps)
    res = minimize_scalar(lambda th: -ground_range_km(model, crr, speed_mps, th),
                          bounds=(_THETA_MIN, top), method="bounded", options={"xatol": 1e-9})
    th = float(res.x)
    if ground_range_km(model, crr, speed_mps, top) >= ground_range_km(model, crr, speed_mps, th):
        th = top
    return ground_point(model, crr, speed_mps, th)


def ground_optimum(model: PlantModel, crr: float) -> OperatingPoint:
    """Eq. 39: maximise D_T over v and 0 < th <= 90 deg subject to f2 >= 0 (SLSQP)."""
    def objective(x: Sequence[float]) -> float:
        return -ground_range_km(model, crr, x[0], x[1])

    def front_thrust_n(x: Sequence[float]) -> float:
        return ground_thrusts(model, crr, x[0], x[1])[2]

    constraint = {"type": "ineq", "fun": front_thrust_n}
    best = None
    for v0, th0 in ((4.0, math.radians(80.0)), (6.0, math.radians(60.0)), (3.0, math.radians(89.0))):
        res = minimize(objective, [v0, th0], method="SLSQP", bounds=[(0.1, 30.0), (_THETA_MIN, _HALF_PI)],
                       constraints=[constraint], options={"ftol": 1e-12, "maxiter": 500})
        if res.success and front_thrust_n(res.x) >= -1e-9 and (best is None or res.fun < best.fun):
            best = res
    if best is None:
        raise RuntimeError(f"range optimisation failed for crr={crr}")
    return ground_point(model, crr, float(best.x[0]), float(best.x[1]))


# ------------------------------------------------------------ the comparisons
def range_ratio(model: PlantModel, crr: float, speed_mps: float) -> float:
    """D_T / D_A at the same speed (paper Fig. 7): rolling at its best
    feasible pitch against level flight."""
    return ground_best_at_speed(model, crr, speed_mps).range_km / flight_range_km(model, speed_mps)


def crossover_speed_mps(model: PlantModel, crr: float) -> float:
    """The speed (m/s) above which flying goes further than rolling."""
    top = flight_optimum(model).speed_mps
    return brentq(lambda v: range_ratio(model, crr, v) - 1.0, 1.0, top, xtol=1e-9)
