"""Arming: pre-arm checks, the arm/disarm requests, rudder arming, auto-disarm (AP_Arming)."""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING

from .enums import Severity
from .params import ParamDef, ParamType, param

if TYPE_CHECKING:
    from .vehicle import Copter

from .transition import Domain

PARAMS: list[ParamDef] = [
    param("ARMING_CHECK", ParamType.INT8, 1, 0, 1, "", "Pre-arm checks", ((0, "Disabled"), (1, "All"))),
    param("DISARM_DELAY", ParamType.INT8, 10, 0, 127, "s", "Disarm after this long landed with zero throttle in a flight mode (0 never)"),
]

#: Rudder arming: throttle down and yaw full right (arm) or left (disarm) this long.
STICK_HOLD_S = 2.0


class ArmingMethod(enum.IntEnum):
    """How the arming state changed (the ARM log message's Method)."""

    RUDDER = 0
    MAVLINK = 1
    AUTOMATIC = 2  # landed, auto-disarm, failsafe


class Arming:
    """Decides whether the motors may arm, and arms or disarms them."""

    def __init__(self, copter: Copter) -> None:
        self._copter = copter
        self._stick_timer_s = 0.0
        self._disarm_timer_s = 0.0

    def prearm_failures(self) -> list[str]:
        """Why arming would be refused (empty when the checks pass)."""
        c = self._copter
        fails: list[str] = []
        v = c.params.values
        if not c.ahrs.healthy:
            fails.append("AHRS not healthy")
        if not c.altitude.calibrated:
            fails.append("Baro not calibrated")
        if v["BATT_MONITOR"] and v["BATT_LOW_VOLT"] > 0 and c.battery.voltage_v < v["BATT_LOW_VOLT"]:
            fails.append(f"Battery below minimum arming voltage {v['BATT_LOW_VOLT']:.1f} V")
        if c.failsafes.battery:
            fails.append("Battery failsafe")
        if v["FS_THR_ENABLE"] and not c.rc.has_valid_input:
            fails.append("RC not found")
        if c.failsafes.rc:
            fails.append("Radio failsafe")
        if c.failsafes.gcs:
            fails.append("GCS failsafe")
        return fails

    def arm(self, force: bool, method: ArmingMethod = ArmingMethod.MAVLINK) -> tuple[bool, str]:
        """Arm the motors; returns (accepted, message). ``force`` skips the checks."""
        c = self._copter
        if c.armed:
            return True, "Already armed"
        if not force:
            if not c.mode.allows_arming(method):
                return self._refuse(f"Mode {c.mode.name} not armable")
            if c.params.values["ARMING_CHECK"]:
                fails = self.prearm_failures()
                if fails:
                    return self._refuse(fails[0])
            if not c.mode.throttle_low_for_arming(c.rc.throttle):
                return self._refuse("Throttle too high")
        c.on_arm(force, int(method))
        c.send_text(Severity.INFO, "Arming motors")
        return True, "Arming motors"

    def _refuse(self, reason: str) -> tuple[bool, str]:
        text = f"PreArm: {reason}"
        self._copter.send_text(Severity.CRITICAL, text)
        return False, text

    def disarm(self, force: bool, reason: str = "",
               method: ArmingMethod = ArmingMethod.MAVLINK) -> tuple[bool, str]:
        """Disarm; refused in the air unless forced."""
        c = self._copter
        if not c.armed:
            return True, "Already disarmed"
        if not force and not c.transition.on_ground:
            text = "Disarm refused: vehicle is airborne"
            c.send_text(Severity.WARNING, text)
            return False, text
        c.on_disarm(force, int(method))
        text = "Disarming motors" + (f" ({reason})" if reason else "")
        c.send_text(Severity.INFO, text)
        return True, text

    def stick_check(self) -> None:
        """Rudder arming and disarming (a 10 Hz task)."""
        c = self._copter
        rc = c.rc
        if not rc.has_valid_input or c.failsafes.rc or rc.throttle > 0.05:
            self._stick_timer_s = 0.0
            return
        if (rc.yaw > 0.9 and not c.armed) or (rc.yaw < -0.9 and c.armed):
            self._stick_timer_s += 0.1
        else:
            self._stick_timer_s = 0.0
            return
        if self._stick_timer_s >= STICK_HOLD_S - 1e-9:
            self._stick_timer_s = 0.0
            if not c.armed:
                self.arm(force=False, method=ArmingMethod.RUDDER)
            elif c.transition.on_ground:
                self.disarm(force=False, method=ArmingMethod.RUDDER)

    def auto_disarm(self, dt_s: float) -> None:
        """As ArduCopter: landed in a flight mode with the throttle stick at zero for DISARM_DELAY."""
        c = self._copter
        delay = c.params.values["DISARM_DELAY"]
        t = c.transition
        idle = c.armed and t.on_ground and not t.rolling and c.mode.domain is Domain.FLIGHT \
            and c.rc.throttle <= 0.02
        if not idle or delay <= 0:
            self._disarm_timer_s = 0.0
            return
        self._disarm_timer_s += dt_s
        if self._disarm_timer_s >= delay:
            self._disarm_timer_s = 0.0
            self.disarm(force=True, reason="auto-disarm: landed with throttle down", method=ArmingMethod.AUTOMATIC)
