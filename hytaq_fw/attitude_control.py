"""Flight attitude control: angle targets -> body rate targets -> moments.

As ArduPilot's AC_AttitudeControl: the attitude error is taken between
quaternions (no Euler singularity), a square-root-free P controller turns it
into body-rate targets, and one PID per axis turns rate errors into body
moments (N·m) for the mixer. The yaw target is a heading that the pilot's
yaw rate moves.
"""

from __future__ import annotations

import math

from .ahrs import Ahrs
from .params import ParamDef, ParamType, param
from .pid import Pid, PidTerm, pid_params


def _rate_pid_params(axis: str, p: float, i: float, d: float, imax: float) -> list[ParamDef]:
    return pid_params(f"ATC_RAT_{axis}_", f"{axis} rate loop",
                      p=PidTerm(p, 0.0, 2.0, "N.m/(rad/s)"), i=PidTerm(i, 0.0, 2.0, "N.m/rad"),
                      d=PidTerm(d, 0.0, 0.5, "N.m/(rad/s^2)"), imax=PidTerm(imax, 0.0, 2.0, "N.m"),
                      fltd=PidTerm(20.0, 0.0, 200.0, "Hz"))


PARAMS: list[ParamDef] = [
    param("ATC_ANG_RLL_P", ParamType.REAL32, 6.0, 0.5, 20.0, "1/s", "Roll angle error to roll rate target"),
    param("ATC_ANG_PIT_P", ParamType.REAL32, 6.0, 0.5, 20.0, "1/s", "Pitch angle error to pitch rate target"),
    param("ATC_ANG_YAW_P", ParamType.REAL32, 4.0, 0.5, 20.0, "1/s", "Yaw angle error to yaw rate target"),
    param("ATC_RATE_MAX", ParamType.REAL32, 180.0, 10.0, 1080.0, "deg/s", "Body rate target limit of roll and pitch"),
    param("ANGLE_MAX", ParamType.INT16, 3000, 1000, 8000, "cdeg", "Largest lean angle in flight"),
    param("PILOT_Y_RATE", ParamType.REAL32, 120.0, 10.0, 360.0, "deg/s", "Yaw rate at full yaw stick in flight"),
    *_rate_pid_params("RLL", 0.09, 0.09, 0.002, 0.2),
    *_rate_pid_params("PIT", 0.05, 0.05, 0.001, 0.2),
    *_rate_pid_params("YAW", 0.12, 0.02, 0.0, 0.1),
]


class AttitudeController:
    """Holds a roll/pitch target and a heading; returns body moments (N·m)."""

    def __init__(self, values: dict[str, float | int], ahrs: Ahrs):
        self._values = values
        self._ahrs = ahrs
        self.roll_pid = Pid(values, "ATC_RAT_RLL_")
        self.pitch_pid = Pid(values, "ATC_RAT_PIT_")
        self.yaw_pid = Pid(values, "ATC_RAT_YAW_")
        self.target_roll_rad = 0.0
        self.target_pitch_rad = 0.0
        self.target_yaw_rad = 0.0

    def reset(self) -> None:
        """Targets to the present attitude, integrators cleared (on the ground, at arming)."""
        self.roll_pid.reset()
        self.pitch_pid.reset()
        self.yaw_pid.reset()
        self.target_yaw_rad = self._ahrs.yaw_rad
        self.target_roll_rad = self.target_pitch_rad = 0.0

    def relax_integrators(self) -> None:
        """Clear the integrators (landed: the ground holds the attitude)."""
        self.roll_pid.integrator = self.pitch_pid.integrator = self.yaw_pid.integrator = 0.0

    def update(self, roll_rad: float, pitch_rad: float, yaw_rate_radps: float, dt_s: float,
               limited: bool = False) -> tuple[float, float, float]:
        """Angle targets (aviation, rad) and a yaw rate (rad/s) -> moments (N·m)."""
        v = self._values
        ahrs = self._ahrs
        self.target_roll_rad, self.target_pitch_rad = roll_rad, pitch_rad
        yaw_t = self.target_yaw_rad + yaw_rate_radps * dt_s
        # Do not let the heading target run away from the vehicle.
        lag = _wrap_pi(yaw_t - ahrs.yaw_rad)
        if abs(lag) > math.radians(30.0):
            yaw_t = ahrs.yaw_rad + math.copysign(math.radians(30.0), lag)
        self.target_yaw_rad = _wrap_pi(yaw_t)
        ex, ey, ez = _attitude_error(ahrs, roll_rad, pitch_rad, self.target_yaw_rad)
        rate_max = math.radians(v["ATC_RATE_MAX"])
        rx = _clamp(v["ATC_ANG_RLL_P"] * ex, rate_max)
        ry = _clamp(v["ATC_ANG_PIT_P"] * ey, rate_max)
        rz = _clamp(v["ATC_ANG_YAW_P"] * ez, rate_max) + yaw_rate_radps * ahrs.r[8]
        mx = self.roll_pid.update(rx, ahrs.rate_x, dt_s, limit=limited, ff_input=0.0)
        my = self.pitch_pid.update(ry, ahrs.rate_y, dt_s, limit=limited, ff_input=0.0)
        mz = self.yaw_pid.update(rz, ahrs.rate_z, dt_s, limit=limited, ff_input=0.0)
        return mx, my, mz

    def angle_boost(self) -> float:
        """1/cos(tilt), capped: keeps the vertical thrust while leaning."""
        c = self._ahrs.r[8]
        return 1.0 / max(c, 0.5)


def _attitude_error(ahrs: Ahrs, roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """Rotation vector (body axes, rad) from the estimate to the target attitude."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    tw = cr * cp * cy + sr * sp * sy
    tx = sr * cp * cy - cr * sp * sy
    ty = cr * sp * cy + sr * cp * sy
    tz = cr * cp * sy - sr * sp * cy
    # q_err = conj(q) * q_target
    w, x, y, z = ahrs.qw, -ahrs.qx, -ahrs.qy, -ahrs.qz
    ew = w * tw - x * tx - y * ty - z * tz
    ex = w * tx + x * tw + y * tz - z * ty
    ey = w * ty - x * tz + y * tw + z * tx
    ez = w * tz + x * ty - y * tx + z * tw
    if ew < 0.0:
        ew, ex, ey, ez = -ew, -ex, -ey, -ez
    s = math.sqrt(ex * ex + ey * ey + ez * ez)
    if s < 1e-9:
        return 0.0, 0.0, 0.0
    angle = 2.0 * math.atan2(s, ew)
    k = angle / s
    return ex * k, ey * k, ez * k


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _clamp(value: float, limit: float) -> float:
    return limit if value > limit else -limit if value < -limit else value
