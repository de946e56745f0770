"""The radio's sensor stream: one XBEE.md record at XBEE_RATE to the radio's UART.

The record's layout is in ``xbee_record.py``; this module decides when to
send one and fills it from the vehicle's estimates and outputs.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from .params import ParamDef, ParamType, param
from .xbee_record import FLAG_ARMED, FLAG_FAILSAFE, FLAG_ON_GROUND, pack_record

if TYPE_CHECKING:
    from .vehicle import Copter

PARAMS: list[ParamDef] = [
    param("XBEE_RATE", ParamType.INT16, 10, 0, 100, "Hz", "Sensor records sent on the radio per second (0 off)"),
    param("XBEE_API", ParamType.INT8, 2, 1, 2, "", "Radio API mode", ((1, "API"), (2, "API with escaping"))),
    param("XBEE_PROTO", ParamType.INT8, 0, 0, 1, "", "Radio protocol", ((0, "802.15.4"), (1, "ZigBee"))),
    param("XBEE_BAUD", ParamType.INT32, 57600, 1200, 230400, "bps", "Radio serial rate"),
]


class RadioRecord:
    """Sends the sensor record on a fixed grid of 1/XBEE_RATE (a missed slot is skipped)."""

    def __init__(self, copter: Copter) -> None:
        self._c = copter
        self._due_us = 0
        self._seq = 0

    def send(self) -> None:
        """The every-loop task: a record when one is due."""
        c = self._c
        port = c.hal.radio_port
        rate = int(c.params.values["XBEE_RATE"])
        now = c.time_us()
        if port is None or rate <= 0 or now < self._due_us:
            return
        period_us = 1_000_000 // rate
        self._due_us = max(self._due_us + period_us, now - now % period_us + period_us)
        flags = (FLAG_ARMED if c.armed else 0) | (FLAG_ON_GROUND if c.transition.on_ground else 0) \
            | (FLAG_FAILSAFE if c.failsafes.active else 0)
        t = c.telemetry
        b = c.battery
        odo = c.odometry
        mixer = c.mixer
        port.write(pack_record(
            seq=self._seq, time_boot_ms=now // 1000, custom_mode=c.mode_number,
            flags=flags, roll_cd=math.degrees(t.roll_rad) * 100, pitch_cd=math.degrees(t.pitch_rad) * 100,
            yaw_cd=t.heading_deg * 100, ground_speed_mmps=odo.speed_mps * 1000,
            encoder_count=odo.count, voltage_mv=b.voltage_v * 1000, current_ca=b.current_a * 100,
            power_dw=b.power_w * 10, consumed_mah=b.consumed_mah, f1_mn=mixer.rear_pair_n * 1000,
            f2_mn=mixer.front_pair_n * 1000, alt_cm=c.altitude.alt_m * 100))
        self._seq = (self._seq + 1) & 0xFFFF
