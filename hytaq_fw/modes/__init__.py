"""Flight and rolling modes, one module each (ArduCopter numbering, plus ROLLING 40)."""

from __future__ import annotations

from .base import Mode, ModeNumber
from .alt_hold import AltHold
from .brake import Brake
from .land import Land
from .rolling import Rolling
from .stabilize import Stabilize

ALL_MODES: tuple[type[Mode], ...] = (Stabilize, AltHold, Land, Brake, Rolling)

__all__ = ["Mode", "ModeNumber", "ALL_MODES", "Stabilize", "AltHold", "Land", "Brake", "Rolling"]
