"""Battery monitor (AP_BattMonitor): voltage, current, consumed charge, failsafe levels.

The APM2.5 power module measures pack voltage and current; the monitor
filters the voltage, integrates the current into mAh and Wh, and reports the
failsafe level: low or critical when the voltage stays below its threshold
for BATT_LOW_TIMER seconds, or at once when the consumed charge passes its
threshold.
"""

from __future__ import annotations

import enum

from .hal import BatterySample
from .param_checks import ordered
from .params import ParamType, ParamValue, param

_ACTIONS = ((0, "None"), (1, "Land (rolling: stop, then disarm)"), (2, "Brake"), (5, "Terminate"))

PARAMS = [
    param("BATT_MONITOR", ParamType.INT8, 4, 0, 4, "", "Battery monitor type", ((0, "Disabled"), (4, "Analog voltage and current"))),
    param("BATT_CAPACITY", ParamType.INT32, 1350, 0, 100000, "mAh", "Pack capacity"),
    param("BATT_LOW_VOLT", ParamType.REAL32, 10.8, 0.0, 30.0, "V", "Low-battery failsafe voltage (0 disables)"),
    param("BATT_CRT_VOLT", ParamType.REAL32, 10.5, 0.0, 30.0, "V", "Critical-battery failsafe voltage (0 disables)"),
    param("BATT_LOW_MAH", ParamType.INT32, 0, 0, 100000, "mAh", "Low-battery failsafe remaining charge (0 disables)"),
    param("BATT_CRT_MAH", ParamType.INT32, 0, 0, 100000, "mAh", "Critical-battery failsafe remaining charge (0 disables)"),
    param("BATT_LOW_TIMER", ParamType.INT16, 10, 0, 120, "s", "How long the voltage must stay below a level to trigger"),
    param("BATT_FS_LOW_ACT", ParamType.INT8, 1, 0, 5, "", "Action at the low-battery failsafe", _ACTIONS),
    param("BATT_FS_CRT_ACT", ParamType.INT8, 1, 0, 5, "", "Action at the critical-battery failsafe", _ACTIONS),
]
#: The critical level comes after the low one (when both are enabled).
CHECKS = [ordered("BATT_CRT_VOLT", "BATT_LOW_VOLT", unless_zero=True),
          ordered("BATT_CRT_MAH", "BATT_LOW_MAH", unless_zero=True)]


class BatteryLevel(enum.IntEnum):
    """Failsafe level, in the order they can only rise."""

    OK = 0
    LOW = 1
    CRITICAL = 2


class BatteryMonitor:
    """Voltage (V), current (A), consumed mAh and Wh, and the failsafe level."""

    def __init__(self, values: dict[str, ParamValue]) -> None:
        self._values = values
        self.voltage_v = 0.0
        self.current_a = 0.0
        self.consumed_mah = 0.0
        self.consumed_wh = 0.0
        self.level = BatteryLevel.OK
        self._low_since_s: float | None = None
        self._crit_since_s: float | None = None
        self._initialised = False

    @property
    def remaining_pct(self) -> int:
        """Remaining charge from the capacity (%), -1 when unknown."""
        cap = self._values["BATT_CAPACITY"]
        if cap <= 0:
            return -1
        return max(0, min(100, int(round(100.0 * (1.0 - self.consumed_mah / cap)))))

    @property
    def power_w(self) -> float:
        """Electrical power drawn (W)."""
        return self.voltage_v * self.current_a

    def update(self, sample: BatterySample, now_s: float, dt_s: float) -> BatteryLevel:
        """New reading; returns the failsafe level (it never falls back)."""
        if not self._initialised:
            self.voltage_v = sample.voltage_v
            self._initialised = True
        self.voltage_v += min(1.0, dt_s / 0.5) * (sample.voltage_v - self.voltage_v)
        self.current_a = sample.current_a
        self.consumed_mah += sample.current_a * dt_s / 3.6
        self.consumed_wh += sample.voltage_v * sample.current_a * dt_s / 3600.0
        v = self._values
        self._low_since_s = self._since(self._low_since_s, v["BATT_LOW_VOLT"], now_s)
        self._crit_since_s = self._since(self._crit_since_s, v["BATT_CRT_VOLT"], now_s)
        timer = v["BATT_LOW_TIMER"]
        remaining = v["BATT_CAPACITY"] - self.consumed_mah
        crit_mah, low_mah = v["BATT_CRT_MAH"], v["BATT_LOW_MAH"]
        if (self._crit_since_s is not None and now_s - self._crit_since_s >= timer) or (crit_mah > 0 and remaining < crit_mah):
            self.level = BatteryLevel.CRITICAL
        elif self.level < BatteryLevel.LOW and (
            (self._low_since_s is not None and now_s - self._low_since_s >= timer) or (low_mah > 0 and remaining < low_mah)
        ):
            self.level = BatteryLevel.LOW
        return self.level

    def _since(self, since_s: float | None, threshold_v: float, now_s: float) -> float | None:
        if threshold_v <= 0.0 or self.voltage_v >= threshold_v:
            return None
        return now_s if since_s is None else since_s
