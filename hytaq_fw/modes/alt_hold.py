"""ALT_HOLD: pilot lean angles, barometric altitude hold; the throttle stick sets a climb rate.

On the ground the motors idle until the stick goes above mid (plus the
deadzone), which takes off.
"""

from __future__ import annotations

from .base import Mode, ModeNumber


class AltHold(Mode):
    number = ModeNumber.ALT_HOLD

    def enter(self) -> None:
        c = self.copter
        c.altitude_ctrl.reset(c.altitude.alt_m)
        super().enter()

    def run(self, dt_s: float) -> None:
        c = self.copter
        if not self.flight_ready(dt_s):
            return
        climb = self.pilot_climb_rate()
        if c.transition.on_ground and climb <= 0.0:
            self.motors_idle()
            c.altitude_ctrl.reset(c.altitude.alt_m)
            return
        roll, pitch = self.pilot_lean_targets()
        self.hold_altitude(climb, roll, pitch, self.pilot_yaw_rate(), dt_s)

    def throttle_low_for_arming(self, throttle: float) -> bool:
        return throttle <= 0.55
