"""The rolling controller: speed from the cage encoder, pitch hold, turning.

The quadrotor rolls its cage by pitching the rotor plane towards vertical
(the paper's theta, 0 level, 90 deg thrust forward). Three loops:

- speed: PID on the encoder speed plus the steady-rolling thrust of eq. 34,
  u_f = (k_d v^2 + M g C_rr) / (sin(theta) + C_rr cos(theta)), gives the
  total thrust u_f;
- pitch: PID on theta plus the centre-of-mass moment of eq. 35,
  u_theta = m_B g d sin(theta), gives the pitch moment;
- turn: PID on the turn rate gives a vertical moment, made by a left/right
  thrust split of the upper pair (tau_z = M_z cos(theta) + M_x sin(theta)).

The pairs then take f1 = (u_f + u_theta/L)/2 and f2 = (u_f - u_theta/L)/2
(eq. 36). The lower pair cannot push backwards (f2 >= 0), so a pitch can be
held only above a minimum speed: the pitch target is lowered to what the
current speed allows, and if f2 would still be negative the total thrust is
raised rather than the pitch moment cut (attitude first, as ArduPilot's
mixer does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .constants import GRAVITY_MPS2
from .motors import pair_thrusts_for_rolling
from .params import ParamDef, ParamType, param
from .pid import Pid, PidTerm, pid_params

#: Largest share of the weight the rolling thrust may carry (the cage stays down).
_LIFT_MARGIN = 0.6
#: Deceleration asked for per m/s of speed above the target when planning the pitch (1/s).
_BRAKE_GAIN = 1.0
#: Overspeed tolerated before the pitch planner brakes, as a fraction of the target.
_BRAKE_DEADBAND = 0.05
#: How far the speed target may lead the speed while accelerating (m/s).
_SPEED_LEAD_MPS = 0.5
#: An acceleration towards the target at least this large counts as closing (m/s^2).
_CLOSING_ACCEL_MPS2 = 0.1
#: Below this target speed the feed-forward fades out (m/s).
_FF_FADE_SPEED_MPS = 0.5

PARAMS: list[ParamDef] = [
    *pid_params("GRND_SPD_", "Rolling speed loop",
                p=PidTerm(0.6, 0.0, 10.0, "N/(m/s)"), i=PidTerm(0.4, 0.0, 10.0, "N/m"),
                d=PidTerm(0.0, 0.0, 5.0, "N/(m/s^2)"),
                ff=PidTerm(1.0, 0.0, 2.0, "", "Scale of the steady-rolling thrust feed-forward (eq. 34)"),
                imax=PidTerm(1.0, 0.0, 10.0, "N")),
    param("GRND_SPD_MAX", ParamType.REAL32, 6.0, 0.5, 15.0, "m/s", "Rolling speed at full throttle"),
    param("GRND_ACCEL_MAX", ParamType.REAL32, 1.0, 0.1, 10.0, "m/s^2", "Rolling speed target slew limit"),
    param("GRND_PITCH", ParamType.REAL32, 90.0, 0.0, 95.0, "deg", "Rolling pitch (paper's theta: 0 level, 90 rotor plane vertical)"),
    *pid_params("GRND_PIT_", "Rolling pitch loop",
                p=PidTerm(0.12, 0.0, 5.0, "N.m/rad"), i=PidTerm(0.05, 0.0, 5.0, "N.m/(rad.s)"),
                d=PidTerm(0.02, 0.0, 1.0, "N.m/(rad/s)", "Rolling pitch loop D gain (on the gyro rate)"),
                imax=PidTerm(0.05, 0.0, 1.0, "N.m")),
    param("GRND_PIT_RATE", ParamType.REAL32, 60.0, 5.0, 360.0, "deg/s", "Slew limit of the rolling pitch target"),
    param("GRND_F2_MIN", ParamType.REAL32, 0.02, 0.0, 1.0, "N", "Thrust the lower pair keeps in reserve when the pitch target is planned"),
    param("GRND_TURN_MAX", ParamType.REAL32, 90.0, 5.0, 360.0, "deg/s", "Turn rate at full yaw stick while rolling"),
    *pid_params("GRND_TRN_", "Rolling turn-rate loop",
                p=PidTerm(0.02, 0.0, 2.0, "N.m/(rad/s)"), i=PidTerm(0.04, 0.0, 2.0, "N.m/rad"),
                d=PidTerm(0.0, 0.0, 1.0, "N.m/(rad/s^2)"),
                ff=PidTerm(0.01, 0.0, 2.0, "N.m/(rad/s)", "Rolling turn-rate feed-forward"),
                imax=PidTerm(0.05, 0.0, 1.0, "N.m")),
    param("GRND_MASS", ParamType.REAL32, 0.663, 0.1, 5.0, "kg", "Vehicle mass with the cage (M), for the feed-forwards"),
    param("GRND_BODY_MASS", ParamType.REAL32, 0.53, 0.1, 5.0, "kg", "Quadrotor mass without the cage (m_B)"),
    param("GRND_COM_OFS", ParamType.REAL32, 0.014, 0.0, 0.2, "m", "Distance of the quadrotor's centre of mass below the hinge (d)"),
    param("GRND_CRR", ParamType.REAL32, 0.015, 0.0, 0.5, "", "Rolling resistance coefficient assumed by the feed-forward"),
    param("GRND_DRAG_K", ParamType.REAL32, 0.0633, 0.0, 1.0, "N/(m/s)^2", "Cage drag coefficient 1/2 rho C_d A_T"),
]


@dataclass(slots=True)
class RollingOutput:
    """One step's commands (the GRND log message, PID_TUNING and the motor command).

    ``f1_n`` is the rear (upper) pair, ``f2_n`` the front (lower) pair, as
    commanded; ``rear_split_n`` is the upper pair's left/right split that turns.
    """

    target_speed_mps: float = 0.0
    speed_mps: float = 0.0
    target_theta_rad: float = 0.0
    theta_rad: float = 0.0
    thrust_n: float = 0.0
    theta_moment_nm: float = 0.0
    f1_n: float = 0.0
    f2_n: float = 0.0
    rear_split_n: float = 0.0
    target_turn_radps: float = 0.0


class RollingController:
    """Computes the pair thrusts that roll at a speed and pitch."""

    def __init__(self, values: dict[str, float | int]) -> None:
        self._values = values
        self.speed_pid = Pid(values, "GRND_SPD_")
        self.pitch_pid = Pid(values, "GRND_PIT_")
        self.turn_pid = Pid(values, "GRND_TRN_")
        self.out = RollingOutput()
        self._speed_target = 0.0
        self._theta_target = 0.0
        self._thrust_raised = False

    def reset(self, speed_mps: float, theta_rad: float) -> None:
        """Start from the present state (no jump in the targets)."""
        self.speed_pid.reset()
        self.pitch_pid.reset()
        self.turn_pid.reset()
        self._speed_target = max(0.0, speed_mps)
        self._theta_target = theta_rad

    def _resistance_n(self, speed_mps: float, accel_mps2: float = 0.0) -> float:
        """Eq. 34's numerator: drag plus rolling resistance (plus M a when accelerating)."""
        v = self._values
        return (v["GRND_DRAG_K"] * speed_mps * abs(speed_mps)
                + v["GRND_MASS"] * (GRAVITY_MPS2 * v["GRND_CRR"] + accel_mps2))

    def steady_thrust_n(self, speed_mps: float, theta_rad: float) -> float:
        """Eq. 34: the total thrust that rolls steadily at (v, theta)."""
        crr = self._values["GRND_CRR"]
        return self._resistance_n(speed_mps) / max(math.sin(theta_rad) + crr * math.cos(theta_rad), 0.05)

    def hold_moment_nm(self, theta_rad: float) -> float:
        """Eq. 35: the moment that balances the centre-of-mass offset at theta."""
        v = self._values
        return v["GRND_BODY_MASS"] * GRAVITY_MPS2 * v["GRND_COM_OFS"] * math.sin(theta_rad)

    def max_holdable_theta_rad(self, speed_mps: float, ceiling_rad: float, accel_mps2: float = 0.0) -> float:
        """The largest pitch up to ``ceiling_rad`` that f2 >= GRND_F2_MIN allows at this speed.

        The margin is eq. 34's thrust minus what eq. 35's moment takes from
        the upper pair; a negative ``accel_mps2`` (braking) asks for less
        forward thrust, so less pitch. Solved by bisection (0.1 deg).
        """
        v = self._values
        crr = v["GRND_CRR"]
        resist = self._resistance_n(speed_mps, accel_mps2)
        hold = v["GRND_BODY_MASS"] * GRAVITY_MPS2 * v["GRND_COM_OFS"] / v["MOT_ARM_LEN"]
        reserve = 2.0 * v["GRND_F2_MIN"]
        sin, cos = math.sin, math.cos

        def margin(theta: float) -> float:
            s = sin(theta)
            return resist / max(s + crr * cos(theta), 0.05) - hold * s - reserve

        if ceiling_rad <= 0.0 or margin(ceiling_rad) >= 0.0:
            return ceiling_rad
        if margin(0.0) < 0.0:
            return 0.0
        lo, hi = 0.0, ceiling_rad
        for _ in range(10):
            mid = 0.5 * (lo + hi)
            if margin(mid) >= 0.0:
                lo = mid
            else:
                hi = mid
        return lo

    def update(self, target_speed_mps: float, target_turn_radps: float, pitch_ceiling_rad: float,
               speed_mps: float, accel_mps2: float, theta_rad: float, theta_rate_radps: float,
               turn_rate_radps: float, dt_s: float, pairs_limited: bool) -> RollingOutput:
        """One control step; the pair thrusts for the motor command.

        ``accel_mps2`` is the measured rolling acceleration: while the
        vehicle already closes on the target speed, the integrator waits.
        ``pairs_limited`` says whether the mixer cut the last pair command.
        """
        v = self._values
        # Speed target slewed like ArduRover's acceleration limit.
        step = v["GRND_ACCEL_MAX"] * dt_s
        delta = target_speed_mps - self._speed_target
        self._speed_target += step if delta > step else -step if delta < -step else delta
        if delta > 0.0 and self._speed_target > speed_mps + _SPEED_LEAD_MPS:
            # Accelerating slower than the slew (the pitch is still rising):
            # keep the target within reach instead of winding up.
            self._speed_target = max(speed_mps + _SPEED_LEAD_MPS, 0.0)
        speed_target = self._speed_target
        # Pitch target: slewed towards what the target speed can hold (so that
        # slowing down lowers the pitch), never above what the present speed
        # allows (physics does not wait for the slew).
        ceiling = max(pitch_ceiling_rad, self._theta_target)
        overspeed = speed_mps - speed_target - _BRAKE_DEADBAND * speed_target
        brake = -min(v["GRND_ACCEL_MAX"], _BRAKE_GAIN * overspeed) if overspeed > 0.0 else 0.0
        feasible = self.max_holdable_theta_rad(max(speed_mps, 0.0), ceiling, brake)
        desired = min(pitch_ceiling_rad, self.max_holdable_theta_rad(speed_target, ceiling))
        theta_step = math.radians(v["GRND_PIT_RATE"]) * dt_s
        dtheta = desired - self._theta_target
        if dtheta > theta_step:
            dtheta = theta_step
        elif dtheta < -theta_step:
            dtheta = -theta_step
        self._theta_target = min(self._theta_target + dtheta, feasible)
        theta_target = self._theta_target

        arm = v["MOT_ARM_LEN"]
        # Eq. 34 feed-forward; none while braking or asked to stand still (at
        # low pitch it would only unload the cage, which rolls it further).
        if brake < 0.0 or speed_target <= 0.0:
            feed_forward = 0.0
        else:
            feed_forward = v["GRND_SPD_FF"] * self.steady_thrust_n(speed_target, theta_target) \
                * min(1.0, speed_target / _FF_FADE_SPEED_MPS)
        # The integrator waits while the thrust is held up by the f2 >= 0 rule,
        # and while the speed already closes on its target (no windup during
        # an acceleration that the pitch, not the thrust, is limiting).
        error = speed_target - speed_mps
        closing = (error > 0.0 and accel_mps2 > _CLOSING_ACCEL_MPS2) or (error < 0.0 and accel_mps2 < -_CLOSING_ACCEL_MPS2)
        limited = pairs_limited or self._thrust_raised or closing
        thrust = self.speed_pid.update(speed_target, speed_mps, dt_s, ff_input=0.0, limit=limited) + feed_forward
        if thrust < 0.0:
            thrust = 0.0
        moment = self.pitch_pid.update(theta_target, theta_rad, dt_s, ff_input=0.0,
                                       actual_rate=theta_rate_radps) + self.hold_moment_nm(theta_rad)
        # Never lift the cage off the ground while rolling.
        thrust_max = _LIFT_MARGIN * v["GRND_MASS"] * GRAVITY_MPS2 / max(math.cos(theta_rad), 0.2)
        moment_max = thrust_max * arm
        moment = max(-moment_max, min(moment_max, moment))
        thrust = min(thrust, thrust_max)
        f1, f2 = pair_thrusts_for_rolling(thrust, moment, arm)
        self._thrust_raised = f1 < 0.0 or f2 < 0.0
        if f2 < 0.0:
            # Keep the pitch moment, raise the thrust: f2 = 0.
            thrust = moment / arm
            f1, f2 = thrust, 0.0
        elif f1 < 0.0:
            thrust = -moment / arm
            f1, f2 = 0.0, thrust
        # Turning: a vertical moment from a split of the upper (rear) pair.
        turn = self.turn_pid.update(target_turn_radps, turn_rate_radps, dt_s)
        s, c = math.sin(theta_rad), math.cos(theta_rad)
        k_q = v["MOT_YAW_TORQUE"]
        lever = 2.0 * (arm * s + k_q * c)
        rear_split = turn / lever if lever > 1e-6 else 0.0
        out = self.out
        out.target_speed_mps = speed_target
        out.speed_mps = speed_mps
        out.target_theta_rad = theta_target
        out.theta_rad = theta_rad
        out.thrust_n = thrust
        out.theta_moment_nm = moment
        out.f1_n = f1
        out.f2_n = f2
        out.rear_split_n = rear_split
        out.target_turn_radps = target_turn_radps
        return out
