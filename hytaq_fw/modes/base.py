"""What every mode is (ArduCopter's mode.h): a number, a name, a domain, what it can do, and a `run` step.

A mode reads the pilot and the estimates, asks the transition for its
domain, and sets this loop's motor command through the primitives below
(:meth:`Mode.motors_off`, :meth:`Mode.fly`, :meth:`Mode.roll_on_ground`...);
the vehicle mixes the command once per loop (``motors_output``). The mode
numbers and names are written once, in :class:`ModeNumber`.
"""

from __future__ import annotations

import enum
import math
from typing import TYPE_CHECKING

from ..arming import ArmingMethod
from ..transition import Domain

if TYPE_CHECKING:
    from ..vehicle import Copter


class ModeNumber(enum.IntEnum):
    """HEARTBEAT custom_mode numbers and names (ArduCopter's, and ROLLING): the one mode table."""

    STABILIZE = 0
    ALT_HOLD = 2
    LAND = 9
    BRAKE = 17
    ROLLING = 40


class Mode:
    """Base of the modes; one instance of each lives in the vehicle."""

    number: ModeNumber
    #: Where the mode works (SPEC's domain column).
    domain = Domain.FLIGHT
    #: HEARTBEAT sets MAV_MODE_FLAG_GUIDED_ENABLED in this mode (ArduCopter's list).
    guided_flag = False

    def __init__(self, copter: Copter) -> None:
        self.copter = copter

    @property
    def name(self) -> str:
        """The mode's name as ground stations show it."""
        return self.number.name

    # ------------------------------------------------------- capabilities
    def requires_position(self) -> bool:
        """Needs a position estimate (GPS) to be entered."""
        return False

    def has_manual_throttle(self) -> bool:
        """The throttle stick sets the thrust directly."""
        return False

    def allows_arming(self, method: ArmingMethod) -> bool:
        """Arming is allowed in this mode (by ``method``)."""
        return True

    def is_landing(self) -> bool:
        """Descending to land while airborne (EXTENDED_SYS_STATE's LANDING)."""
        return False

    def throttle_low_for_arming(self, throttle: float) -> bool:
        """Whether the throttle stick is low enough to arm in this mode."""
        return throttle <= 0.05

    # ---------------------------------------------------------- lifecycle
    def enter(self) -> None:
        """Called when the mode is selected: ask the transition for the mode's domain."""
        self.copter.transition.request(self.domain)

    def exit(self) -> None:
        """Called when another mode is selected."""

    def run(self, dt_s: float) -> None:
        """One main-loop step."""
        raise NotImplementedError

    def flight_ready(self, dt_s: float) -> bool:
        """Whether a flight mode may fly this loop.

        Not while the vehicle still rolls (it stops and levels first, this
        loop included) nor disarmed (the motors are stopped).
        """
        c = self.copter
        if c.transition.rolling:
            c.transition.request(Domain.FLIGHT)
            self.roll_on_ground(0.0, 0.0, 0.0, dt_s)
            return False
        if not c.armed:
            self.motors_off()
            return False
        return True

    # ------------------------------------------------------- pilot input
    def pilot_lean_targets(self) -> tuple[float, float]:
        """Roll and pitch targets (rad, aviation) from the sticks, up to ANGLE_MAX."""
        c = self.copter
        if c.failsafes.rc:
            return 0.0, 0.0
        angle_max = math.radians(c.params.values["ANGLE_MAX"] * 0.01)
        return c.rc.roll * angle_max, -c.rc.pitch * angle_max

    def pilot_yaw_rate(self) -> float:
        """Yaw rate target (rad/s) from the yaw stick."""
        c = self.copter
        if c.failsafes.rc:
            return 0.0
        return c.rc.yaw * math.radians(c.params.values["PILOT_Y_RATE"])

    def pilot_thrust(self) -> float:
        """STABILIZE thrust (N): mid-stick is the hover thrust."""
        c = self.copter
        t = c.rc.throttle
        hover = c.mixer.hover_thrust_n()
        if t <= 0.5:
            return 2.0 * t * hover
        return hover + (t - 0.5) * 2.0 * (c.mixer.max_total_thrust_n() - hover)

    def pilot_climb_rate(self) -> float:
        """ALT_HOLD climb rate (m/s) from the throttle, with a deadzone around mid-stick."""
        c = self.copter
        if c.failsafes.rc:
            return 0.0
        v = c.params.values
        t = c.rc.throttle
        dz = v["THR_DZ"] / 1000.0
        if t > 0.5 + dz:
            return float(v["PILOT_SPEED_UP"] * 0.01 * (t - 0.5 - dz) / (0.5 - dz))
        if t < 0.5 - dz:
            down = v["PILOT_SPEED_DN"] or v["PILOT_SPEED_UP"]
            return float(-down * 0.01 * (0.5 - dz - t) / (0.5 - dz))
        return 0.0

    # -------------------------------------------------- motor primitives
    def motors_off(self) -> None:
        """Disarmed: every motor at MOT_PWM_MIN."""
        c = self.copter
        c.motor_cmd.off()
        c.transition.idling()

    def motors_idle(self) -> None:
        """Armed on the ground with the throttle down: spin at MOT_SPIN_ARM."""
        c = self.copter
        c.attitude.reset()
        c.motor_cmd.body(0.0, 0.0, 0.0, 0.0)
        c.transition.idling()

    def fly(self, roll_rad: float, pitch_rad: float, yaw_rate_radps: float, thrust_n: float, dt_s: float) -> None:
        """Attitude control at a thrust (N)."""
        c = self.copter
        c.transition.pushing()
        mx, my, mz = c.attitude.update(roll_rad, pitch_rad, yaw_rate_radps, dt_s, c.mixer.limited)
        if c.transition.on_ground:
            c.attitude.relax_integrators()
        c.motor_cmd.body(thrust_n, mx, my, mz)

    def hold_altitude(self, climb_mps: float | None, roll_rad: float, pitch_rad: float,
                      yaw_rate_radps: float, dt_s: float) -> None:
        """Altitude control (``climb_mps`` moves the target; None holds it) with attitude control."""
        c = self.copter
        thrust = c.altitude_ctrl.update(
            climb_mps, c.altitude.alt_m, c.altitude.climb_mps, c.mixer.hover_thrust_n(),
            c.attitude.angle_boost(), dt_s, c.mixer.limited)
        if c.transition.on_ground:
            c.altitude_ctrl.relax(c.altitude.alt_m)
        self.fly(roll_rad, pitch_rad, yaw_rate_radps, thrust, dt_s)

    def roll_on_ground(self, speed_mps: float, turn_radps: float, pitch_ceiling_rad: float, dt_s: float) -> None:
        """Rolling control towards a speed, a turn rate and (at most) a pitch."""
        c = self.copter
        ahrs = c.ahrs
        odo = c.odometry
        ctrl = c.rolling_ctrl
        if c.transition.rolling_started:
            c.transition.rolling_started = False
            ctrl.reset(odo.speed_mps, ahrs.theta_rad)
        out = ctrl.update(speed_mps, turn_radps, pitch_ceiling_rad, odo.speed_mps, odo.accel_mps2,
                          ahrs.theta_rad, ahrs.theta_rate_radps, ahrs.yaw_rate_world_radps, dt_s,
                          c.mixer.pairs_limited)
        # The rear pair (motors 2+4) is f1, the front pair (1+3) f2.
        c.motor_cmd.pairs(out.thrust_n, out.f2_n, out.f1_n, 0.0, out.rear_split_n)
