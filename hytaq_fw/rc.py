"""RC input: the receiver, ground-station overrides, sticks and the mode switch.

Channels 1 roll, 2 pitch, 3 throttle, 4 yaw (AETR as ArduCopter), the mode
switch on FLTMODE_CH. RC_CHANNELS_OVERRIDE and MANUAL_CONTROL replace a
receiver channel until released or until RC_OVERRIDE_TIME passes without a
refresh. Everything is timed in the firmware's clock (simulated time).
"""

from __future__ import annotations

from collections.abc import Iterable

from .hal import RcInputSample
from .modes import ALL_MODES, switch_label
from .param_checks import ParamCheck, one_of, ordered
from .params import ParamDef, ParamType, ParamValue, param

NUM_CHANNELS = 16
#: Stick deadzone around trim (PWM), as ArduPilot's RCn_DZ default.
STICK_DEADZONE_US = 20
#: ArduPilot's mode-switch PWM bands: upper limits of positions 1..5.
FLTMODE_BANDS_US = (1230, 1360, 1490, 1620, 1749)
_NO_SIGNAL = [0] * NUM_CHANNELS

_MODE_VALUES = tuple((int(cls.number), switch_label(cls.number)) for cls in ALL_MODES)


def _channel_params() -> list[ParamDef]:
    defs = []
    for n in range(1, 9):
        defs += [
            param(f"RC{n}_MIN", ParamType.INT16, 1100, 800, 2200, "PWM", f"RC channel {n} minimum PWM"),
            param(f"RC{n}_MAX", ParamType.INT16, 1900, 800, 2200, "PWM", f"RC channel {n} maximum PWM"),
            param(f"RC{n}_TRIM", ParamType.INT16, 1500, 800, 2200, "PWM", f"RC channel {n} centre PWM"),
        ]
    return defs


PARAMS = [
    *_channel_params(),
    param("RC_OVERRIDE_TIME", ParamType.REAL32, 3.0, -1.0, 120.0, "s", "How long a ground-station override lasts without a refresh (-1 forever)"),
    param("FLTMODE_CH", ParamType.INT8, 5, 0, 16, "", "Channel of the flight-mode switch (0 none)"),
    *[param(f"FLTMODE{n}", ParamType.INT8, default, 0, 127, "", f"Flight mode at switch position {n}", _MODE_VALUES)
      for n, default in zip(range(1, 7), (0, 2, 9, 40, 40, 17))],
]
#: As ArduPilot's RC checks: MIN <= TRIM <= MAX (a throttle's trim may sit at an end), MIN < MAX.
CHECKS = [check for n in range(1, 9) for check in (
    ordered(f"RC{n}_MIN", f"RC{n}_MAX"),
    ordered(f"RC{n}_MIN", f"RC{n}_TRIM", strict=False),
    ordered(f"RC{n}_TRIM", f"RC{n}_MAX", strict=False))]


def mode_checks(mode_numbers: Iterable[int]) -> list[ParamCheck]:
    """FLTMODEn must name one of `mode_numbers` (the modes the vehicle has)."""
    numbers = frozenset(mode_numbers)
    return [one_of(f"FLTMODE{n}", numbers, "mode") for n in range(1, 7)]


class RcInput:
    """The channels the firmware uses, and the pilot's normalised sticks."""

    def __init__(self, values: dict[str, ParamValue]) -> None:
        self._values = values
        self.channels_us = [0] * NUM_CHANNELS
        self._override_us = [0] * NUM_CHANNELS
        self._override_time_us = [0] * NUM_CHANNELS
        self.override_active = False
        self.roll = self.pitch = self.yaw = 0.0
        self.throttle = 0.0
        self.throttle_us = 0
        self.receiver_ok = False
        self._stick_keys = [(f"RC{n}_TRIM", f"RC{n}_MIN", f"RC{n}_MAX") for n in range(1, 5)]

    def set_override(self, channel: int, pwm_us: int, now_us: int) -> None:
        """Override channel index ``channel`` (0-based); 0 releases it."""
        if 0 <= channel < NUM_CHANNELS:
            self._override_us[channel] = pwm_us
            self._override_time_us[channel] = now_us

    def update(self, rx: RcInputSample, now_us: int) -> None:
        """Merge receiver and overrides, then normalise the sticks."""
        self.receiver_ok = rx.signal_ok
        chans = self.channels_us
        chans[:] = rx.channels_us if rx.signal_ok else _NO_SIGNAL
        if any(self._override_us):
            self.override_active = self._apply_overrides(now_us)
        else:
            self.override_active = False
        self.roll = self._stick(0)
        self.pitch = self._stick(1)
        self.yaw = self._stick(3)
        self.throttle_us = chans[2]
        self.throttle = self._throttle()

    def _apply_overrides(self, now_us: int) -> bool:
        """Overrides over the receiver; expired ones are released. True if any is active."""
        timeout_s = self._values["RC_OVERRIDE_TIME"]
        timeout_us = int(timeout_s * 1e6)
        active = False
        chans = self.channels_us
        for i, ov in enumerate(self._override_us):
            if not ov:
                continue
            if timeout_s < 0 or now_us - self._override_time_us[i] <= timeout_us:
                chans[i] = ov
                active = True
            else:
                self._override_us[i] = 0
        return active

    @property
    def has_valid_input(self) -> bool:
        """Receiver or an active override provides the sticks."""
        return self.receiver_ok or self.override_active

    def _stick(self, i: int) -> float:
        pwm = self.channels_us[i]
        if pwm == 0:
            return 0.0
        v = self._values
        trim_key, min_key, max_key = self._stick_keys[i]
        trim, lo, hi = v[trim_key], v[min_key], v[max_key]
        if pwm > trim + STICK_DEADZONE_US:
            return min(1.0, (pwm - trim - STICK_DEADZONE_US) / max(1, hi - trim - STICK_DEADZONE_US))
        if pwm < trim - STICK_DEADZONE_US:
            return max(-1.0, (pwm - trim + STICK_DEADZONE_US) / max(1, trim - STICK_DEADZONE_US - lo))
        return 0.0

    def _throttle(self) -> float:
        pwm = self.channels_us[2]
        if pwm == 0:
            return 0.0
        v = self._values
        lo, hi = v["RC3_MIN"], v["RC3_MAX"]
        return min(1.0, max(0.0, (pwm - lo) / max(1, hi - lo)))

    def mode_switch_position(self) -> int | None:
        """Switch position 1..6 from FLTMODE_CH, or None without a channel or signal."""
        ch = int(self._values["FLTMODE_CH"])  # an INT8: int() only tells the type checker
        if ch <= 0:
            return None
        pwm = self.channels_us[ch - 1]
        if pwm == 0:
            return None
        for pos, upper in enumerate(FLTMODE_BANDS_US, start=1):
            if pwm <= upper:
                return pos
        return 6
