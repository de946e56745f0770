"""What every mode is: a number, a name, a domain and a `run` step."""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..vehicle import Copter


class ModeNumber(enum.IntEnum):
    """HEARTBEAT custom_mode numbers (ArduCopter's, and ROLLING)."""

    STABILIZE = 0
    ALT_HOLD = 2
    LAND = 9
    BRAKE = 17
    ROLLING = 40


class Mode:
    """Base of the modes. A mode reads the pilot and the estimates and drives
    the motors through the vehicle's controllers once per main loop."""

    number: ModeNumber
    #: "flight", "ground" or "both" (SPEC's domain column).
    domain = "flight"
    #: Arming allowed in this mode.
    armable = True

    def __init__(self, copter: "Copter"):
        self.copter = copter

    @property
    def name(self) -> str:
        """The mode's name as ground stations show it."""
        return self.number.name

    def enter(self) -> None:
        """Called when the mode is selected."""

    def run(self, dt_s: float) -> None:
        """One main-loop step."""
        raise NotImplementedError

    def flight_ready(self, dt_s: float) -> bool:
        """Whether a flight mode may fly this loop.

        Not while the vehicle still rolls (it stops and levels first, this
        loop included) nor disarmed (the motors are stopped).
        """
        c = self.copter
        if c.rolling_config and not c.leave_ground_config(dt_s):
            return False
        if not c.armed:
            c.motors_off()
            return False
        return True

    def throttle_low_for_arming(self, throttle: float) -> bool:
        """Whether the throttle stick is low enough to arm in this mode."""
        return throttle <= 0.05
