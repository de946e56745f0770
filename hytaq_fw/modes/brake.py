"""BRAKE: in flight, level and hold altitude; rolling, stop.

When rolling, the speed target is zero and the pitch target lowers with the
speed to what the lower pair can hold at rest. Selected during a transition,
it calls the transition off (the vehicle stays in the domain it is in).
"""

from __future__ import annotations

import math

from ..transition import Domain
from .base import Mode, ModeNumber


class Brake(Mode):
    number = ModeNumber.BRAKE
    domain = Domain.BOTH
    guided_flag = True  # BRAKE holds position, as ArduCopter flags it

    def enter(self) -> None:
        c = self.copter
        c.altitude_ctrl.reset(c.altitude.alt_m)
        super().enter()

    def run(self, dt_s: float) -> None:
        c = self.copter
        if not c.armed:
            self.motors_off()
            return
        if c.transition.rolling:
            self.roll_on_ground(0.0, 0.0, math.radians(c.params.values["GRND_PITCH"]), dt_s)
            return
        if c.transition.on_ground:
            self.motors_idle()
            return
        self.hold_altitude(None, 0.0, 0.0, 0.0, dt_s)

    def throttle_low_for_arming(self, throttle: float) -> bool:
        return True
