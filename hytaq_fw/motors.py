"""The X-frame motor mixer and the thrust curve.

Inputs are physical: total thrust (N) and body moments (N·m, FRD). Motor
order and spin as ArduCopter's X frame: 1 front-right CCW, 2 rear-left CCW,
3 front-left CW, 4 rear-right CW; each motor sits at (+/-L, +/-L) from the
centre. The front pair (1+3) and the rear pair (2+4) share the total thrust
and the pitch moment; the roll and yaw moments only move thrust within a
pair, so they never change either pair's sum.

With the rotor plane pitched nose-down to roll, the rear pair is on top and
carries the pitch-hold moment: it is the paper's f1, the front pair its f2
(see :func:`pair_thrusts_for_rolling`).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

from .param_checks import ordered
from .params import ParamType, param

PARAMS = [
    param("MOT_PWM_MIN", ParamType.INT16, 1000, 800, 2200, "PWM", "PWM output to the ESCs at zero throttle"),
    param("MOT_PWM_MAX", ParamType.INT16, 2000, 800, 2200, "PWM", "PWM output to the ESCs at full throttle"),
    param("MOT_SPIN_ARM", ParamType.REAL32, 0.01, 0.0, 0.2, "", "Throttle fraction the motors idle at when armed (low: rolling needs thrusts of a few tens of mN)"),
    param("MOT_THST_EXPO", ParamType.REAL32, 0.65, -0.5, 1.0, "", "Thrust curve expo (0 linear, 1 quadratic)"),
    param("MOT_THST_MAX", ParamType.REAL32, 4.5, 0.5, 20.0, "N", "Thrust of one motor at full throttle"),
    param("MOT_THST_HOVER", ParamType.REAL32, 0.36, 0.1, 0.8, "", "Hover thrust as a fraction of the frame's total maximum thrust"),
    param("MOT_ARM_LEN", ParamType.REAL32, 0.13, 0.05, 0.5, "m", "Distance of each motor pair's line from the hinge axis (and of each motor from the centreline)"),
    param("MOT_YAW_TORQUE", ParamType.REAL32, 0.016, 0.001, 0.1, "m", "Yaw reaction torque per newton of thrust"),
]
CHECKS = [ordered("MOT_PWM_MIN", "MOT_PWM_MAX")]


class OutputKind(enum.IntEnum):
    """What a :class:`MotorCommand` holds."""

    OFF = 0  # disarmed: every motor at MOT_PWM_MIN
    BODY = 1  # total thrust and body moments (flight)
    PAIRS = 2  # the two pairs' thrusts and splits (rolling)


@dataclass(slots=True)
class MotorCommand:
    """This loop's command to the motors, set by the mode and mixed once by ``motors_output``.

    ``thrust_n`` is the total thrust asked for in every kind (the land
    detector and CTUN read it).
    """

    kind: OutputKind = OutputKind.OFF
    thrust_n: float = 0.0
    roll_nm: float = 0.0
    pitch_nm: float = 0.0
    yaw_nm: float = 0.0
    front_n: float = 0.0
    rear_n: float = 0.0
    front_split_n: float = 0.0
    rear_split_n: float = 0.0

    def off(self) -> None:
        """Motors stopped."""
        self.kind = OutputKind.OFF
        self.thrust_n = 0.0

    def body(self, thrust_n: float, roll_nm: float, pitch_nm: float, yaw_nm: float) -> None:
        """Thrust (N) and body moments (N·m, FRD)."""
        self.kind = OutputKind.BODY
        self.thrust_n = thrust_n
        self.roll_nm = roll_nm
        self.pitch_nm = pitch_nm
        self.yaw_nm = yaw_nm

    def pairs(self, thrust_n: float, front_n: float, rear_n: float, front_split_n: float,
              rear_split_n: float) -> None:
        """The pairs' thrusts and splits (N), as :meth:`Mixer.output_pairs` takes them."""
        self.kind = OutputKind.PAIRS
        self.thrust_n = thrust_n
        self.front_n = front_n
        self.rear_n = rear_n
        self.front_split_n = front_split_n
        self.rear_split_n = rear_split_n


class ThrustCurve:
    """Thrust (N) <-> PWM (us) of one motor, MOT_THST_EXPO shaped like ArduPilot's."""

    def __init__(self, values: dict[str, float | int]) -> None:
        self._values = values

    def pwm_for_thrust(self, thrust_n: float) -> int:
        """The PWM that gives ``thrust_n`` (clamped to the motor's range)."""
        pwm = [0]
        self.fill_pwm((thrust_n,), pwm)
        return pwm[0]

    def fill_pwm(self, thrusts_n: Sequence[float], pwm_us: list[int]) -> None:
        """``pwm_us[i]`` for each ``thrusts_n[i]``: the inverse of the expo curve."""
        v = self._values
        pwm_min, pwm_max = int(v["MOT_PWM_MIN"]), int(v["MOT_PWM_MAX"])
        span = pwm_max - pwm_min
        inv_max = 1.0 / v["MOT_THST_MAX"]
        expo = v["MOT_THST_EXPO"]
        linear = abs(expo) < 1e-6
        lin = 1.0 - expo
        for i, thrust in enumerate(thrusts_n):
            fraction = thrust * inv_max
            if fraction <= 0.0:
                pwm_us[i] = pwm_min
            elif fraction >= 1.0:
                pwm_us[i] = pwm_max
            else:
                throttle = fraction if linear else (math.sqrt(lin * lin + 4.0 * expo * fraction) - lin) / (2.0 * expo)
                pwm_us[i] = int(round(pwm_min + throttle * span))

    def thrust_for_throttle(self, throttle: float) -> float:
        """Thrust (N) at a throttle fraction 0..1."""
        expo = self._values["MOT_THST_EXPO"]
        return self._values["MOT_THST_MAX"] * ((1.0 - expo) * throttle + expo * throttle * throttle)


class Mixer:
    """Turns thrust and moments into four PWM outputs."""

    def __init__(self, values: dict[str, float | int]) -> None:
        self._values = values
        self.curve = ThrustCurve(values)
        self.motor_thrust_n = [0.0, 0.0, 0.0, 0.0]
        self.pwm_us = [1000, 1000, 1000, 1000]
        self.limited = False
        self.pairs_limited = False

    def output_command(self, cmd: MotorCommand) -> list[int]:
        """Mix one loop's command into ``pwm_us`` (the vehicle's single motor-output step)."""
        if cmd.kind is OutputKind.BODY:
            return self.output(cmd.thrust_n, cmd.roll_nm, cmd.pitch_nm, cmd.yaw_nm)
        if cmd.kind is OutputKind.PAIRS:
            return self.output_pairs(cmd.front_n, cmd.rear_n, cmd.front_split_n, cmd.rear_split_n)
        return self.output_disarmed()

    def max_total_thrust_n(self) -> float:
        """All four motors at full throttle (N)."""
        return 4.0 * self._values["MOT_THST_MAX"]

    def hover_thrust_n(self) -> float:
        """The hover thrust the pilot's mid-stick stands for (N)."""
        return self._values["MOT_THST_HOVER"] * self.max_total_thrust_n()

    def output(self, thrust_n: float, roll_nm: float, pitch_nm: float, yaw_nm: float) -> list[int]:
        """Mix body thrust (N) and moments (N·m, FRD) and write ``pwm_us``."""
        v = self._values
        arm = v["MOT_ARM_LEN"]
        roll_share = roll_nm / (4.0 * arm)
        yaw_share = yaw_nm / (4.0 * v["MOT_YAW_TORQUE"])
        return self.output_pairs(
            front_n=0.5 * thrust_n + pitch_nm / (2.0 * arm),
            rear_n=0.5 * thrust_n - pitch_nm / (2.0 * arm),
            front_split_n=yaw_share - roll_share,
            rear_split_n=yaw_share + roll_share,
        )

    def output_pairs(self, front_n: float, rear_n: float, front_split_n: float, rear_split_n: float) -> list[int]:
        """Write ``pwm_us`` from the two pairs' thrusts and their splits (N).

        Motor 1 gets ``front_n/2 + front_split_n``, motor 3 the rest; motor 2
        ``rear_n/2 + rear_split_n``, motor 4 the rest. A split changes the
        roll and yaw moments but not the pair's thrust. Priority as
        ArduPilot's mixer: the pitch moment first, then the total thrust,
        then the splits, each cut to what the motors can give; ``limited``
        says whether anything was cut, ``pairs_limited`` whether the thrust
        or pitch moment was.
        """
        v = self._values
        fmax = v["MOT_THST_MAX"]
        idle = self.curve.thrust_for_throttle(v["MOT_SPIN_ARM"])
        lo, hi = 2.0 * idle, 2.0 * fmax
        self.pairs_limited = front_n < lo or rear_n < lo or front_n > hi or rear_n > hi
        self.limited = self.pairs_limited
        if self.pairs_limited:
            diff = front_n - rear_n
            if abs(diff) > hi - lo:
                diff = math.copysign(hi - lo, diff)
            half = 0.5 * abs(diff)
            mid = min(max(0.5 * (front_n + rear_n), lo + half), hi - half)
            front_n, rear_n = mid + 0.5 * diff, mid - 0.5 * diff
        front_split_n = self._limit_split(0.5 * front_n, front_split_n, idle, fmax)
        rear_split_n = self._limit_split(0.5 * rear_n, rear_split_n, idle, fmax)
        thrusts = self.motor_thrust_n
        thrusts[0] = 0.5 * front_n + front_split_n
        thrusts[2] = 0.5 * front_n - front_split_n
        thrusts[1] = 0.5 * rear_n + rear_split_n
        thrusts[3] = 0.5 * rear_n - rear_split_n
        self.curve.fill_pwm(thrusts, self.pwm_us)
        return self.pwm_us

    def _limit_split(self, base_n: float, split_n: float, idle_n: float, fmax_n: float) -> float:
        room = min(base_n - idle_n, fmax_n - base_n)
        if room < 0.0:
            room = 0.0
        if split_n > room:
            self.limited = True
            return room
        if split_n < -room:
            self.limited = True
            return -room
        return split_n

    def output_disarmed(self) -> list[int]:
        """Motors stopped."""
        pwm_min = int(self._values["MOT_PWM_MIN"])
        for i in range(4):
            self.pwm_us[i] = pwm_min
            self.motor_thrust_n[i] = 0.0
        return self.pwm_us

    @property
    def front_pair_n(self) -> float:
        """Thrust of motors 1+3 (N)."""
        return self.motor_thrust_n[0] + self.motor_thrust_n[2]

    @property
    def rear_pair_n(self) -> float:
        """Thrust of motors 2+4 (N)."""
        return self.motor_thrust_n[1] + self.motor_thrust_n[3]


def pair_thrusts_for_rolling(thrust_n: float, theta_moment_nm: float, arm_m: float) -> tuple[float, float]:
    """The paper's split (eq. 36): f1 = (u_f + u_theta/L)/2, f2 = (u_f - u_theta/L)/2.

    u_theta is the moment that raises theta (nose-down); f1 is the rear
    (upper) pair, f2 the front (lower) pair.
    """
    return 0.5 * (thrust_n + theta_moment_nm / arm_m), 0.5 * (thrust_n - theta_moment_nm / arm_m)
