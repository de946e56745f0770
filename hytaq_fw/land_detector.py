"""The land detector (ArduCopter's land_detector.cpp), reporting to the transition.

Landed when the thrust asked for is well under hover and the climb rate is
small for a second; airborne again when the thrust rises above hover. While
the rolling controller drives, the cage is on the ground by definition and
the detector stays out of it.
"""

from __future__ import annotations

from .transition import Transition

#: Landed: thrust under this share of hover, climbing slower than this (m/s), for this long (s).
LANDED_THRUST_RATIO = 0.8
LANDED_CLIMB_MPS = 0.3
LANDED_HOLD_S = 1.0
#: Airborne: thrust above this share of hover.
AIRBORNE_THRUST_RATIO = 1.05


class LandDetector:
    """Decides touchdown and lift-off from the thrust command and the climb rate."""

    def __init__(self, transition: Transition) -> None:
        self._transition = transition
        self._timer_s = 0.0

    def update(self, armed: bool, thrust_n: float, hover_n: float, climb_mps: float, dt_s: float) -> None:
        """One loop, after the mode has set this loop's thrust."""
        t = self._transition
        if not armed:
            t.landed()
            self._timer_s = 0.0
        elif not t.rolling:
            if t.on_ground:
                if thrust_n > AIRBORNE_THRUST_RATIO * hover_n:
                    t.lifted_off()
                    self._timer_s = 0.0
            elif thrust_n < LANDED_THRUST_RATIO * hover_n and abs(climb_mps) < LANDED_CLIMB_MPS:
                self._timer_s += dt_s
                if self._timer_s >= LANDED_HOLD_S:
                    t.landed()
                    self._timer_s = 0.0
            else:
                self._timer_s = 0.0
