"""Propulsion: PWM -> thrust curve, first-order motor lag, electrical power.

The thrust curve has the shape ArduPilot linearises with ``MOT_THST_EXPO``:
with the throttle fraction a = (pwm - pwm_min) / (pwm_max - pwm_min),
thrust = max_thrust * ((1 - expo) a + expo a^2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Propulsion:
    """One motor and propeller (all four are identical).

    Attributes
    ----------
    pwm_min_us, pwm_max_us : zero and full throttle PWM (us).
    max_thrust_n : thrust at full throttle (N).
    expo : thrust-curve expo (0 linear, 1 quadratic), as ``MOT_THST_EXPO``.
    time_constant_s : first-order lag of the thrust (s).
    yaw_torque_coeff_m : reaction torque per newton of thrust, k_Q (m).
    power_a1_w_per_n2, power_a2_w_per_n, power_a3_w : eq. 26 per propeller.
    """

    pwm_min_us: float
    pwm_max_us: float
    max_thrust_n: float
    expo: float
    time_constant_s: float
    yaw_torque_coeff_m: float
    power_a1_w_per_n2: float
    power_a2_w_per_n: float
    power_a3_w: float

    def thrust_for_pwm(self, pwm_us: float) -> float:
        """Steady thrust (N) for a PWM command (clamped to the PWM range)."""
        a = (pwm_us - self.pwm_min_us) / (self.pwm_max_us - self.pwm_min_us)
        if a <= 0.0:
            return 0.0
        if a > 1.0:
            a = 1.0
        e = self.expo
        return self.max_thrust_n * ((1.0 - e) * a + e * a * a)

    def pwm_for_thrust(self, thrust_n: float) -> float:
        """PWM (us, not rounded) giving ``thrust_n``: the exact inverse of
        :meth:`thrust_for_pwm` on [0, max_thrust_n] (clamped outside)."""
        t = thrust_n / self.max_thrust_n
        if t <= 0.0:
            return float(self.pwm_min_us)
        if t >= 1.0:
            return float(self.pwm_max_us)
        e = self.expo
        if abs(e) < 1e-9:
            a = t
        else:
            a = ((e - 1.0) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * t)) / (2.0 * e)
        return self.pwm_min_us + a * (self.pwm_max_us - self.pwm_min_us)

    def power_w(self, thrust_n: float) -> float:
        """Electrical power (W) of one propeller driven at ``thrust_n``, eq. 26
        (the plant draws nothing for a motor commanded to stop)."""
        return (self.power_a1_w_per_n2 * thrust_n + self.power_a2_w_per_n) * thrust_n + self.power_a3_w

    def lag_factor(self, dt_s: float) -> float:
        """Fraction of the step to the command covered in ``dt_s``: the exact
        solution of the first-order lag, 1 - exp(-dt / tau)."""
        return 1.0 - math.exp(-dt_s / self.time_constant_s)
