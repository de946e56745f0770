"""ROLLING: drive on the cage. Throttle sets the speed, yaw the turn rate.

Selected in the air, the vehicle first descends as in LAND (without
disarming: the transition's TOUCHDOWN); on touchdown it pitches up towards
GRND_PITCH as the speed builds, within what the lower pair's f2 >= 0 allows.
"""

from __future__ import annotations

import math

from ..transition import Domain, HybridState
from .base import Mode, ModeNumber


class Rolling(Mode):
    number = ModeNumber.ROLLING
    domain = Domain.GROUND

    def is_landing(self) -> bool:
        return True  # airborne in ROLLING is always on the way down

    def enter(self) -> None:
        super().enter()
        c = self.copter
        if c.transition.state is HybridState.TOUCHDOWN:
            c.altitude_ctrl.reset(c.altitude.alt_m)

    def run(self, dt_s: float) -> None:
        c = self.copter
        if not c.armed:
            self.motors_off()
            return
        t = c.transition
        t.request(Domain.GROUND)
        if not t.rolling:
            self.hold_altitude(-c.params.values["LAND_SPEED"] * 0.01, 0.0, 0.0, 0.0, dt_s)
            return
        v = c.params.values
        self.roll_on_ground(
            c.rc.throttle * v["GRND_SPD_MAX"],
            c.rc.yaw * math.radians(v["GRND_TURN_MAX"]),
            math.radians(v["GRND_PITCH"]),
            dt_s,
        )
