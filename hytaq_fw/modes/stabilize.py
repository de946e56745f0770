"""STABILIZE: the pilot's sticks set lean angles and yaw rate, the throttle sets thrust."""

from __future__ import annotations

from .base import Mode, ModeNumber


class Stabilize(Mode):
    number = ModeNumber.STABILIZE

    def run(self, dt_s: float) -> None:
        c = self.copter
        if not self.flight_ready(dt_s):
            return
        if c.landed and c.rc.throttle <= 0.02:
            c.motors_idle()
            return
        roll, pitch = c.pilot_lean_targets()
        c.fly(roll, pitch, c.pilot_yaw_rate(), c.pilot_thrust() * c.attitude.angle_boost(), dt_s)
