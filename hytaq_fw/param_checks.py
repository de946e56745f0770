"""Rules between parameters: values that are fine alone but contradict each other.

`MOT_PWM_MIN 1900` is inside its range, and so is `MOT_PWM_MAX 1000`; together
they make a disarmed vehicle spin its motors. Each owner declares such rules
next to its `PARAMS` (a `CHECKS` list, or a function of what the vehicle has,
such as its mode numbers); the vehicle gives them to its `ParamTable`, which
then refuses a change that breaks one (a PARAM_SET is answered with the old
value and a STATUSTEXT naming the conflict), skips a stored value that breaks
one, and refuses a defaults file that leaves the table contradicting itself
(``file:line``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

__all__ = ["ParamCheck", "ordered", "one_of"]

Values = Mapping[str, "float | int"]


def _fmt(value: float | int) -> str:
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(value) if isinstance(value, float) else str(value)


@dataclass(frozen=True, slots=True)
class ParamCheck:
    """One rule: the `names` it reads, and `problem(values)`: what is wrong, or None."""

    names: tuple[str, ...]
    problem: Callable[[Values], str | None]


def ordered(lower: str, upper: str, *, strict: bool = True, unless_zero: bool = False) -> ParamCheck:
    """`lower` below `upper` (at most `upper` when not `strict`).

    With `unless_zero` the rule holds only while both are nonzero (0 disables
    a failsafe level, as ArduPilot's BATT_* do).
    """
    relation = "below" if strict else "at most"

    def problem(v: Values) -> str | None:
        lo, hi = v[lower], v[upper]
        if (unless_zero and (lo == 0 or hi == 0)) or lo < hi or (not strict and lo == hi):
            return None
        return f"{lower} {_fmt(lo)} must be {relation} {upper} {_fmt(hi)}"

    return ParamCheck((lower, upper), problem)


def one_of(name: str, allowed: Iterable[int], what: str) -> ParamCheck:
    """`name` must be one of `allowed` (the `what` this vehicle has: "mode")."""
    choices = frozenset(allowed)
    listed = ", ".join(str(c) for c in sorted(choices))

    def problem(v: Values) -> str | None:
        if v[name] in choices:
            return None
        return f"{name} {_fmt(v[name])}: no such {what} (valid: {listed})"

    return ParamCheck((name,), problem)
