"""ROLLING: drive on the cage. Throttle sets the speed, yaw the turn rate.

Selected in the air, the vehicle first descends as in LAND (without
disarming); on touchdown it pitches up towards GRND_PITCH as the speed
builds, within what the lower pair's f2 >= 0 allows.
"""

from __future__ import annotations

import math

from ..enums import Severity
from .base import Mode, ModeNumber


class Rolling(Mode):
    number = ModeNumber.ROLLING
    domain = "ground"

    def enter(self) -> None:
        c = self.copter
        if not c.landed and not c.rolling_config:
            c.send_text(Severity.INFO, "ROLLING: airborne, landing first")
            c.altitude_ctrl.reset(c.altitude.alt_m)

    def run(self, dt_s: float) -> None:
        c = self.copter
        if not c.armed:
            c.motors_off()
            return
        if not c.rolling_config:
            if not c.landed:
                c.hold_altitude(-c.params.values["LAND_SPEED"] * 0.01, 0.0, 0.0, 0.0, dt_s)
                return
            c.enter_ground_config("ROLLING: on the ground, rolling")
        v = c.params.values
        c.roll_on_ground(
            c.rc.throttle * v["GRND_SPD_MAX"],
            c.rc.yaw * math.radians(v["GRND_TURN_MAX"]),
            math.radians(v["GRND_PITCH"]),
            dt_s,
        )
