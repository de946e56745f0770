"""LAND: descend at LAND_SPEED with the pilot's lean angles; disarm on touchdown."""

from __future__ import annotations

from ..arming import ArmingMethod
from ..params import ParamDef, ParamType, param
from .base import Mode, ModeNumber

PARAMS: list[ParamDef] = [
    param("LAND_SPEED", ParamType.INT16, 50, 30, 200, "cm/s", "Descent rate in LAND and when ROLLING is selected in the air"),
]


class Land(Mode):
    number = ModeNumber.LAND

    def allows_arming(self, method: ArmingMethod) -> bool:
        return False

    def is_landing(self) -> bool:
        return True

    def enter(self) -> None:
        c = self.copter
        c.altitude_ctrl.reset(c.altitude.alt_m)
        super().enter()

    def run(self, dt_s: float) -> None:
        c = self.copter
        if not self.flight_ready(dt_s):
            return
        if c.transition.on_ground:
            c.disarm(force=True, reason="landed")
            self.motors_off()
            return
        roll, pitch = self.pilot_lean_targets()
        self.hold_altitude(-c.params.values["LAND_SPEED"] * 0.01, roll, pitch, self.pilot_yaw_rate(), dt_s)
