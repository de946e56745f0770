"""LAND: descend at LAND_SPEED with the pilot's lean angles; disarm on touchdown."""

from __future__ import annotations

from .base import Mode, ModeNumber


class Land(Mode):
    number = ModeNumber.LAND
    armable = False

    def enter(self) -> None:
        c = self.copter
        c.altitude_ctrl.reset(c.altitude.alt_m)

    def run(self, dt_s: float) -> None:
        c = self.copter
        if not self.flight_ready(dt_s):
            return
        if c.landed:
            c.disarm(force=True, reason="landed")
            c.motors_off()
            return
        roll, pitch = c.pilot_lean_targets()
        c.hold_altitude(-c.params.values["LAND_SPEED"] * 0.01, roll, pitch, c.pilot_yaw_rate(), dt_s)
