"""Vertical control: altitude target -> climb-rate target -> thrust.

As ArduPilot's AC_PosControl (z axis): a P controller on altitude error
gives a climb-rate target, a PID on climb rate gives a vertical acceleration
target, and the thrust is the hover thrust scaled by (g + a) / g and by the
angle boost. The integrator of the climb-rate loop learns how far the real
hover thrust is from MOT_THST_HOVER.
"""

from __future__ import annotations

from .constants import GRAVITY_MPS2
from .params import ParamDef, ParamType, param
from .pid import Pid, PidTerm, pid_params

PARAMS: list[ParamDef] = [
    param("PSC_POSZ_P", ParamType.REAL32, 1.0, 0.1, 5.0, "1/s", "Altitude error to climb rate target"),
    *pid_params("PSC_VELZ_", "Climb rate loop",
                p=PidTerm(4.0, 0.1, 20.0, "1/s", "Climb rate error to vertical acceleration"),
                i=PidTerm(2.0, 0.0, 20.0, "1/s^2"), d=PidTerm(0.0, 0.0, 5.0, ""),
                imax=PidTerm(4.0, 0.0, 9.8, "m/s^2"),
                flte=PidTerm(5.0, 0.0, 100.0, "Hz", "Climb rate error filter")),
    param("PSC_ACC_MAX", ParamType.REAL32, 5.0, 1.0, 9.8, "m/s^2", "Largest vertical acceleration target"),
    param("PILOT_SPEED_UP", ParamType.INT16, 250, 50, 500, "cm/s", "Climb rate at full throttle in ALT_HOLD"),
    param("PILOT_SPEED_DN", ParamType.INT16, 150, 0, 500, "cm/s", "Descent rate at zero throttle in ALT_HOLD (0: PILOT_SPEED_UP)"),
    param("THR_DZ", ParamType.INT16, 100, 0, 300, "PWM", "Throttle deadzone around mid-stick in ALT_HOLD"),
]


class AltitudeController:
    """Holds an altitude (m, up from the boot point) or a climb rate."""

    def __init__(self, values: dict[str, float | int]):
        self._values = values
        self.vel_pid = Pid(values, "PSC_VELZ_")
        self.target_alt_m = 0.0
        self.target_climb_mps = 0.0
        self.thrust_n = 0.0

    def reset(self, alt_m: float) -> None:
        """Start holding ``alt_m``, integrator cleared."""
        self.target_alt_m = alt_m
        self.target_climb_mps = 0.0
        self.vel_pid.reset()

    def relax(self, alt_m: float) -> None:
        """On the ground: follow the present altitude, forget the integrator."""
        self.target_alt_m = alt_m
        self.vel_pid.integrator = 0.0

    def update(self, climb_rate_cmd_mps: float | None, alt_m: float, climb_mps: float,
               hover_thrust_n: float, angle_boost: float, dt_s: float, limited: bool = False) -> float:
        """Thrust (N) that holds the target altitude, moved by ``climb_rate_cmd_mps``.

        ``None`` holds the present target altitude.
        """
        v = self._values
        if climb_rate_cmd_mps is not None:
            self.target_alt_m += climb_rate_cmd_mps * dt_s
            # Do not let the target run far from what the vehicle can follow.
            lead = self.target_alt_m - alt_m
            if lead > 2.0:
                self.target_alt_m = alt_m + 2.0
            elif lead < -2.0:
                self.target_alt_m = alt_m - 2.0
        climb_t = v["PSC_POSZ_P"] * (self.target_alt_m - alt_m)
        if climb_rate_cmd_mps is not None:
            climb_t = climb_t + climb_rate_cmd_mps
        up_max = v["PILOT_SPEED_UP"] * 0.01
        dn_max = (v["PILOT_SPEED_DN"] or v["PILOT_SPEED_UP"]) * 0.01
        climb_t = max(-dn_max, min(up_max, climb_t))
        self.target_climb_mps = climb_t
        a_max = v["PSC_ACC_MAX"]
        accel = self.vel_pid.update(climb_t, climb_mps, dt_s, limit=limited, ff_input=0.0)
        accel = max(-a_max, min(a_max, accel))
        self.thrust_n = hover_thrust_n * (GRAVITY_MPS2 + accel) / GRAVITY_MPS2 * angle_boost
        return self.thrust_n
