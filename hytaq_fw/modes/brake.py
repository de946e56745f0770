"""BRAKE: in flight, level and hold altitude; rolling, stop.

When rolling, the speed target is zero and the pitch target lowers with the
speed to what the lower pair can hold at rest.
"""

from __future__ import annotations

import math

from .base import Mode, ModeNumber


class Brake(Mode):
    number = ModeNumber.BRAKE
    domain = "both"

    def enter(self) -> None:
        c = self.copter
        c.altitude_ctrl.reset(c.altitude.alt_m)

    def run(self, dt_s: float) -> None:
        c = self.copter
        if not c.armed:
            c.motors_off()
            return
        if c.rolling_config:
            c.roll_on_ground(0.0, 0.0, math.radians(c.params.values["GRND_PITCH"]), dt_s)
            return
        if c.landed:
            c.motors_idle()
            return
        c.hold_altitude(None, 0.0, 0.0, 0.0, dt_s)

    def throttle_low_for_arming(self, throttle: float) -> bool:
        return True
