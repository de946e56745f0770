"""An ArduPilot-style PID controller (AC_PID): P, I, D, FF, IMAX and filters.

The gains are read from the parameter table on every update, so a change
from the ground station takes effect at once. Output units are whatever the
gains make them (the owners say: N per m/s, N·m per rad, ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from .params import ParamDef, ParamType, param


class PidTerm(NamedTuple):
    """The declaration of one gain of a PID group: default, range, units, description.

    Without a description, :func:`pid_params` writes "<loop> P gain" and the like.
    """

    default: float
    minimum: float
    maximum: float
    units: str
    description: str = ""


_TERM_TEXT = (("P", "P gain"), ("I", "I gain"), ("D", "D gain"), ("FF", "feed-forward"),
              ("IMAX", "integrator limit"), ("FLTE", "error filter"), ("FLTD", "derivative filter"))


def pid_params(prefix: str, loop: str, *, p: PidTerm, i: PidTerm, d: PidTerm, imax: PidTerm,
               ff: PidTerm | None = None, flte: PidTerm | None = None,
               fltd: PidTerm | None = None) -> list[ParamDef]:
    """The REAL32 parameters a :class:`Pid` of ``prefix`` reads, in the order P, I, D, FF, IMAX, FLTE, FLTD.

    ``loop`` names the loop in the default descriptions ("Rolling speed
    loop" gives "Rolling speed loop P gain").
    """
    terms = dict(zip(("P", "I", "D", "FF", "IMAX", "FLTE", "FLTD"), (p, i, d, ff, imax, flte, fltd)))
    defs = []
    for key, text in _TERM_TEXT:
        term = terms[key]
        if term is not None:
            defs.append(param(prefix + key, ParamType.REAL32, term.default, term.minimum, term.maximum,
                              term.units, term.description or f"{loop} {text}"))
    return defs


def lowpass_alpha(cutoff_hz: float, dt_s: float) -> float:
    """Coefficient of a first-order low-pass filter; 1 passes everything."""
    if cutoff_hz <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt_s / (dt_s + rc)


@dataclass(slots=True)
class PidTerms:
    """The last update's terms, for PID_TUNING and the log."""

    target: float = 0.0
    actual: float = 0.0
    error: float = 0.0
    p: float = 0.0
    i: float = 0.0
    d: float = 0.0
    ff: float = 0.0
    output: float = 0.0


class Pid:
    """PID with feed-forward, integrator limit and input filters.

    Parameters
    ----------
    values:
        The parameter table's value dict (read live).
    prefix:
        Parameter name prefix, e.g. ``"GRND_SPD_"``: reads ``P``, ``I``,
        ``D``, ``FF`` and ``IMAX`` under it, and the optional ``FLTE``
        (error filter, Hz) and ``FLTD`` (derivative filter, Hz).
    """

    def __init__(self, values: dict[str, float | int], prefix: str) -> None:
        self._values = values
        self._keys = tuple(prefix + k for k in ("P", "I", "D", "FF", "IMAX", "FLTE", "FLTD"))
        self.integrator = 0.0
        self._error = 0.0
        self._derivative = 0.0
        self._reset = True
        # Filter coefficients, recomputed only when a cutoff or the step changes.
        self._filters: tuple[float, float, float] | None = None
        self._alphas = (1.0, 1.0)
        self.terms = PidTerms()

    def reset(self) -> None:
        """Forget the integrator and the filter states."""
        self.integrator = 0.0
        self._reset = True

    def update(
        self, target: float, actual: float, dt_s: float, limit: bool = False,
        ff_input: float | None = None, actual_rate: float | None = None,
    ) -> float:
        """One step: returns P + I + D + FF.

        ``limit`` freezes the integrator when the output is saturated in the
        direction it would grow (anti-windup). ``ff_input`` is what the FF
        gain multiplies (default: the target). ``actual_rate``, when given,
        is the measured rate of ``actual`` (a gyro, say): the D term then
        acts on it instead of on the differentiated error.
        """
        v = self._values
        kp_key, ki_key, kd_key, kff_key, imax_key, flte_key, fltd_key = self._keys
        error = target - actual
        if self._reset:
            self._reset = False
            self._error = error
            self._derivative = 0.0
        else:
            prev = self._error
            filters = (v.get(flte_key, 0.0), v.get(fltd_key, 0.0), dt_s)
            if filters != self._filters:
                self._filters = filters
                self._alphas = (lowpass_alpha(filters[0], dt_s), lowpass_alpha(filters[1], dt_s))
            alpha_e, alpha_d = self._alphas
            self._error += alpha_e * (error - prev)
            if dt_s > 0.0:
                raw_d = (self._error - prev) / dt_s
                self._derivative += alpha_d * (raw_d - self._derivative)
        err = self._error
        ki = v[ki_key]
        imax = v[imax_key]
        if ki > 0.0 and dt_s > 0.0:
            step = err * ki * dt_s
            if not (limit and step * self.integrator > 0.0):
                self.integrator += step
            if self.integrator > imax:
                self.integrator = imax
            elif self.integrator < -imax:
                self.integrator = -imax
        else:
            self.integrator = 0.0
        p = err * v[kp_key]
        d = (self._derivative if actual_rate is None else -actual_rate) * v[kd_key]
        ff = (target if ff_input is None else ff_input) * v.get(kff_key, 0.0)
        out = p + self.integrator + d + ff
        t = self.terms
        t.target, t.actual, t.error = target, actual, err
        t.p, t.i, t.d, t.ff, t.output = p, self.integrator, d, ff, out
        return out
