"""3S LiPo battery: open-circuit voltage curve, internal resistance, charge count."""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class BatteryModel:
    """Battery parameters.

    Attributes
    ----------
    cells : number of cells in series.
    capacity_mah : rated capacity (mAh), 100 % to 0 % state of charge.
    internal_resistance_ohm : pack resistance (ohm), gives the voltage sag.
    soc : state-of-charge breakpoints, increasing from 0 to 1.
    cell_ocv_v : open-circuit cell voltage (V) at each breakpoint.
    critical_voltage_v : pack terminal voltage (V) the firmware treats as
        empty (its ``BATT_CRT_VOLT`` default).
    usable_energy_j : energy (J) delivered at constant power down to
        ``critical_voltage_v``: the E of the range model (eq. 27).
    """

    cells: int
    capacity_mah: float
    internal_resistance_ohm: float
    soc: tuple[float, ...]
    cell_ocv_v: tuple[float, ...]
    critical_voltage_v: float
    usable_energy_j: float

    def ocv_v(self, soc: float) -> float:
        """Open-circuit pack voltage (V) at a state of charge (clamped to 0..1)."""
        points = self.soc
        if soc <= points[0]:
            return self.cells * self.cell_ocv_v[0]
        if soc >= points[-1]:
            return self.cells * self.cell_ocv_v[-1]
        i = bisect_right(points, soc) - 1
        v0, v1 = self.cell_ocv_v[i], self.cell_ocv_v[i + 1]
        return self.cells * (v0 + (v1 - v0) * (soc - points[i]) / (points[i + 1] - points[i]))


class Battery:
    """Battery state: charge drawn, terminal voltage and current.

    :meth:`draw` takes the electrical power the ESCs need and solves
    P = (V_oc - I R) I for the current; a demand above the pack's maximum
    power V_oc^2 / 4R is capped there.
    """

    __slots__ = ("model", "consumed_mah", "consumed_energy_j", "voltage_v", "current_a", "power_w", "_r")

    def __init__(self, model: BatteryModel):
        self.model = model
        self._r = model.internal_resistance_ohm
        self.reset()

    def reset(self, soc: float = 1.0) -> None:
        """A battery at state of charge ``soc``, at rest."""
        self.consumed_mah = (1.0 - soc) * self.model.capacity_mah
        self.consumed_energy_j = 0.0
        self.voltage_v = self.model.ocv_v(soc)
        self.current_a = 0.0
        self.power_w = 0.0

    @property
    def soc(self) -> float:
        """State of charge, 1 full, 0 empty (can go below 0 if over-drawn)."""
        return 1.0 - self.consumed_mah / self.model.capacity_mah

    def draw(self, power_w: float, dt_s: float) -> None:
        """Deliver ``power_w`` (W) for ``dt_s`` (s) and update the state."""
        ocv = self.model.ocv_v(1.0 - self.consumed_mah / self.model.capacity_mah)
        r = self._r
        if power_w <= 0.0:
            current = 0.0
        else:
            disc = ocv * ocv - 4.0 * r * power_w
            if disc <= 0.0:
                current = ocv / (2.0 * r)
            else:
                current = 2.0 * power_w / (ocv + math.sqrt(disc))
        voltage = ocv - current * r
        self.current_a = current
        self.voltage_v = voltage
        self.power_w = voltage * current
        self.consumed_mah += current * dt_s / 3.6
        self.consumed_energy_j += voltage * current * dt_s
