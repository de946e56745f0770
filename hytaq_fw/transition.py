"""The flight <-> rolling transition as one state machine (ArduPlane's transition.h).

HyTAQ flies as a quadrotor or rolls on its cage. Which of the two it does,
and the steps between, are this object's state; the modes ask for a domain
(:meth:`Transition.request`), the land detector and the arming logic report
what happened, and everything else (arming, failsafes, telemetry, the radio
record, the log) reads the queries. Every change of state is reported once
to the ``on_change`` callback (the vehicle logs HYB and sends a STATUSTEXT).

States (the numbers are those of the HYB log message)::

    0 ON_GROUND  landed in the flight configuration: disarmed, or the motors idle
    1 TAKEOFF    on the ground in a flight mode with the motors pushing
    2 FLYING     airborne
    3 TOUCHDOWN  descending to roll (a ground mode was asked for in the air)
    4 ROLLING    on the cage, the rolling controller drives
    5 LEVELLING  stopping and levelling before a flight mode takes over

Allowed moves (``ALLOWED_MOVES``)::

    ON_GROUND -> TAKEOFF    a flight mode pushes the motors above idle
    ON_GROUND -> ROLLING    a ground mode, armed
    TAKEOFF   -> FLYING     the land detector sees the lift-off
    TAKEOFF   -> ON_GROUND  back to idle, or disarmed
    TAKEOFF   -> ROLLING    a ground mode
    FLYING    -> TOUCHDOWN  a ground mode in the air: descend
    FLYING    -> ON_GROUND  the land detector sees the touchdown (or disarmed)
    TOUCHDOWN -> ROLLING    touchdown: pitch up and roll
    TOUCHDOWN -> FLYING     a flight (or "both") mode again before touchdown
    ROLLING   -> LEVELLING  a flight mode: stop and level first
    LEVELLING -> ON_GROUND  stopped and level for LEVEL_HOLD_S: the flight mode flies
    LEVELLING -> ROLLING    a ground (or "both") mode again
    ROLLING/LEVELLING/TOUCHDOWN -> ON_GROUND  disarmed

                  +----------- idle -----------+
                  v                            |
        +---> ON_GROUND ---- pushing ----> TAKEOFF ---- lift-off ----> FLYING <-----------+
        |       |   ^                                                   |   |            |
        |       |   +----------- touchdown (land detector) -------------+   | ground     | flight
        |       |                                                           v mode       | mode
        |       +-- ground mode, armed --> ROLLING <------ touchdown ----- TOUCHDOWN ----+
        |                                  |     ^
        |                      flight mode v     | ground mode
        +------ stopped and level ----- LEVELLING

        and: disarmed -> ON_GROUND from every state; TAKEOFF -> ROLLING for a ground mode

Disarming goes to ON_GROUND from every state (at once when rolling, when the
land detector next runs otherwise, as the land detector decides "landed").
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable

#: Stopped and level: slower than this (m/s), flatter than this (rad), for this long (s).
LEVEL_SPEED_MPS = 0.2
LEVEL_PITCH_RAD = math.radians(5.0)
LEVEL_HOLD_S = 0.5


class Domain(enum.IntEnum):
    """Where a mode works (SPEC section 6's domain column)."""

    FLIGHT = 0
    GROUND = 1
    BOTH = 2


class HybridState(enum.IntEnum):
    """The transition's states (HYB.State and HYB.Prev)."""

    ON_GROUND = 0
    TAKEOFF = 1
    FLYING = 2
    TOUCHDOWN = 3
    ROLLING = 4
    LEVELLING = 5


S = HybridState
#: Every move the state machine may make (a test checks that no other happens).
ALLOWED_MOVES: dict[HybridState, frozenset[HybridState]] = {
    S.ON_GROUND: frozenset({S.TAKEOFF, S.ROLLING}),
    S.TAKEOFF: frozenset({S.ON_GROUND, S.FLYING, S.ROLLING}),
    S.FLYING: frozenset({S.ON_GROUND, S.TOUCHDOWN}),
    S.TOUCHDOWN: frozenset({S.ON_GROUND, S.FLYING, S.ROLLING}),
    S.ROLLING: frozenset({S.ON_GROUND, S.LEVELLING}),
    S.LEVELLING: frozenset({S.ON_GROUND, S.ROLLING}),
}
_ON_GROUND = frozenset({S.ON_GROUND, S.TAKEOFF, S.ROLLING, S.LEVELLING})
_ROLLING = frozenset({S.ROLLING, S.LEVELLING})
_READY = {Domain.FLIGHT: frozenset({S.ON_GROUND, S.TAKEOFF, S.FLYING}), Domain.GROUND: frozenset({S.ROLLING})}


def describe(prev: HybridState, new: HybridState) -> str:
    """The STATUSTEXT of a change (after the mode's name)."""
    if new is S.ON_GROUND:
        if prev is S.LEVELLING:
            return "stopped and level, flight control active"
        return "landed" if prev in (S.FLYING, S.TOUCHDOWN) else "on the ground"
    return {
        S.TAKEOFF: "taking off",
        S.FLYING: "airborne" if prev is not S.TOUCHDOWN else "flying on",
        S.TOUCHDOWN: "airborne, landing first",
        S.ROLLING: "on the ground, rolling",
        S.LEVELLING: "stopping and levelling",
    }[new]


class Transition:
    """The hybrid state: what the vehicle does between flying and rolling.

    Parameters
    ----------
    speed_mps, theta_rad:
        The cage's ground speed and the paper's pitch theta, read while levelling.
    on_change:
        Called once per change of state with (new, previous).
    """

    def __init__(self, speed_mps: Callable[[], float], theta_rad: Callable[[], float],
                 on_change: Callable[[HybridState, HybridState], None]) -> None:
        self._speed_mps = speed_mps
        self._theta_rad = theta_rad
        self._on_change = on_change
        self.state = S.ON_GROUND
        self.requested = Domain.FLIGHT
        self._armed = False
        self._level_s = 0.0
        #: Set when ROLLING starts afresh: the rolling controller starts from the present state.
        self.rolling_started = False

    # ------------------------------------------------------------- queries
    @property
    def on_ground(self) -> bool:
        """The cage is on the ground (ArduCopter's ``ap.land_complete``)."""
        return self.state in _ON_GROUND

    @property
    def rolling(self) -> bool:
        """The rolling controller has the motors (rolling, or stopping to fly)."""
        return self.state in _ROLLING

    def ready_for(self, domain: Domain) -> bool:
        """Whether a mode of ``domain`` may drive now (BOTH: either)."""
        if domain is Domain.BOTH:
            return self.state not in (S.TOUCHDOWN, S.LEVELLING)
        return self.state in _READY[domain]

    def complete(self) -> bool:
        """The last request is done (ArduPlane's ``transition->complete()``)."""
        return self.ready_for(self.requested)

    # ------------------------------------------------------------ requests
    def request(self, domain: Domain) -> None:
        """A mode wants to fly (FLIGHT) or roll (GROUND); BOTH stays where the vehicle is.

        A ground mode in the air descends first (TOUCHDOWN); on the ground,
        armed, it rolls at once. A flight mode while rolling stops and
        levels first (LEVELLING); in TOUCHDOWN it flies on.
        """
        state = self.state
        if domain is Domain.BOTH:
            # Stay in the domain the vehicle is in: a transition under way is called off.
            if state is S.LEVELLING:
                self._move(S.ROLLING)
            elif state is S.TOUCHDOWN:
                self._move(S.FLYING)
            self.requested = Domain.GROUND if self.rolling else Domain.FLIGHT
            return
        self.requested = domain
        if domain is Domain.GROUND:
            if state is S.FLYING:
                self._move(S.TOUCHDOWN)
            elif self._armed and state in (S.ON_GROUND, S.TAKEOFF, S.LEVELLING):
                self._move(S.ROLLING)
        elif state is S.ROLLING:
            self._move(S.LEVELLING)
        elif state is S.TOUCHDOWN:
            self._move(S.FLYING)

    def update(self, dt_s: float) -> None:
        """Once per loop: LEVELLING ends after LEVEL_HOLD_S stopped and level."""
        if self.state is not S.LEVELLING:
            return
        if abs(self._speed_mps()) < LEVEL_SPEED_MPS and abs(self._theta_rad()) < LEVEL_PITCH_RAD:
            self._level_s += dt_s
        else:
            self._level_s = 0.0
        if self._level_s >= LEVEL_HOLD_S:
            self._move(S.ON_GROUND)

    # -------------------------------------------------------------- events
    def armed(self) -> None:
        """The motors armed (always on the ground)."""
        self._armed = True
        if self.state is not S.ON_GROUND:
            self._move(S.ON_GROUND)

    def disarmed(self) -> None:
        """The motors stopped: rolling ends at once; in the air, the land detector decides."""
        self._armed = False
        if self.state in (S.ROLLING, S.LEVELLING, S.TAKEOFF):
            self._move(S.ON_GROUND)

    def pushing(self) -> None:
        """A flight mode drives the motors above idle (on the ground: taking off)."""
        if self.state is S.ON_GROUND:
            self._move(S.TAKEOFF)

    def idling(self) -> None:
        """A flight mode holds the motors at idle (or off)."""
        if self.state is S.TAKEOFF:
            self._move(S.ON_GROUND)

    def landed(self) -> None:
        """The land detector saw a touchdown (or the motors are disarmed)."""
        if self.state is S.TOUCHDOWN and self._armed:
            self._move(S.ROLLING)
        elif self.state in (S.FLYING, S.TOUCHDOWN, S.TAKEOFF):
            self._move(S.ON_GROUND)

    def lifted_off(self) -> None:
        """The land detector saw the thrust lift the vehicle."""
        if self.state is S.ON_GROUND:
            self._move(S.TAKEOFF)
        if self.state is S.TAKEOFF:
            self._move(S.FLYING)

    def _move(self, new: HybridState) -> None:
        prev = self.state
        if new not in ALLOWED_MOVES[prev]:
            raise RuntimeError(f"transition {prev.name} -> {new.name} is not allowed")
        self.state = new
        self._level_s = 0.0
        if new is S.ROLLING and prev is not S.LEVELLING:
            self.rolling_started = True
        self._on_change(new, prev)
