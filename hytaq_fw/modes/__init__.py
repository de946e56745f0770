"""Flight and rolling modes, one module each (ArduCopter numbering, plus ROLLING 40).

:class:`ModeNumber` is the one table of mode numbers and names; what ground
stations, the RC switch and the tests know of the modes derives from it and
from :data:`ALL_MODES` (see ``README.md`` here for how to add a mode).
"""

from __future__ import annotations

from .alt_hold import AltHold
from .base import Mode, ModeNumber
from .brake import Brake
from .land import PARAMS as LAND_PARAMS
from .land import Land
from .rolling import Rolling
from .stabilize import Stabilize

ALL_MODES: tuple[type[Mode], ...] = (Stabilize, AltHold, Land, Brake, Rolling)
#: The modes' parameters.
PARAMS = [*LAND_PARAMS]

#: Number -> name of every mode this vehicle has.
MODE_NAMES: dict[int, str] = {int(cls.number): cls.number.name for cls in ALL_MODES}
_BY_NUMBER: dict[int, type[Mode]] = {int(cls.number): cls for cls in ALL_MODES}


def guided_flag(number: int) -> bool:
    """Whether HEARTBEAT sets MAV_MODE_FLAG_GUIDED_ENABLED in mode ``number``."""
    cls = _BY_NUMBER.get(number)
    return cls is not None and cls.guided_flag


def switch_label(number: ModeNumber) -> str:
    """The FLTMODEn value label of a mode, ArduPilot style (ALT_HOLD -> AltHold)."""
    return "".join(word.capitalize() for word in number.name.split("_"))


def custom_mode_map(copter_modes: dict[int, str]) -> dict[str, dict[str, str]]:
    """pymavlink's ``custom_mode_map.json`` content: ArduCopter's modes plus this vehicle's.

    ``copter_modes`` is ArduCopter's number -> name map (pymavlink's
    ``mode_mapping_acm``); the file replaces the whole map of MAV_TYPE 2.
    """
    merged = {**copter_modes, **MODE_NAMES}
    return {"2": {str(n): merged[n] for n in sorted(merged)}}


__all__ = ["Mode", "ModeNumber", "ALL_MODES", "PARAMS", "MODE_NAMES", "guided_flag", "switch_label", "custom_mode_map",
           "Stabilize", "AltHold", "Land", "Brake", "Rolling"]
