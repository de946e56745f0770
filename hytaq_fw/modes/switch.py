"""The RC mode switch (ArduCopter's switches.cpp): FLTMODE1..6 by the band of FLTMODE_CH."""

from __future__ import annotations

from collections.abc import Callable

from ..enums import ModeReason
from ..rc import RcInput


class ModeSwitch:
    """Selects FLTMODEn when the switch moves into another band (not while it stays)."""

    def __init__(self, rc: RcInput, values: dict[str, float | int],
                 set_mode: Callable[[int, ModeReason], object]) -> None:
        self._rc = rc
        self._values = values
        self._set_mode = set_mode
        self._position: int | None = None

    def update(self) -> None:
        """After the receiver's update, unless the RC is in failsafe."""
        position = self._rc.mode_switch_position()
        if position is not None and position != self._position:
            self._position = position
            self._set_mode(int(self._values[f"FLTMODE{position}"]), ModeReason.RC_COMMAND)

    def resync(self) -> None:
        """Take the switch's present band as seen (after an RC failsafe clears)."""
        self._position = self._rc.mode_switch_position()
