"""STABILIZE: the pilot's sticks set lean angles and yaw rate, the throttle sets thrust."""

from __future__ import annotations

from .base import Mode, ModeNumber


class Stabilize(Mode):
    number = ModeNumber.STABILIZE

    def has_manual_throttle(self) -> bool:
        return True

    def run(self, dt_s: float) -> None:
        c = self.copter
        if not self.flight_ready(dt_s):
            return
        if c.transition.on_ground and c.rc.throttle <= 0.02:
            self.motors_idle()
            return
        roll, pitch = self.pilot_lean_targets()
        self.fly(roll, pitch, self.pilot_yaw_rate(), self.pilot_thrust() * c.attitude.angle_boost(), dt_s)
