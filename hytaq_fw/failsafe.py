"""Failsafes: RC, ground station and battery (ArduCopter's events.cpp).

Each is timed in the firmware's clock (simulated time), so a test that stops
its heartbeats sees the failsafe at the same simulated moment at any speedup.
An active failsafe makes HEARTBEAT's system_status CRITICAL; each start and
clear is logged as ERR.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .battery import BatteryLevel
from .enums import FailsafeAction, ModeReason, Severity
from .log_structures import ErrorSubsystem
from .modes import Mode, ModeNumber
from .params import ParamDef, ParamType, param
from .transition import Domain

if TYPE_CHECKING:
    from .vehicle import Copter

#: Standing still: slower than this (m/s) for this long (s).
_STOPPED_MPS = 0.1
_STOPPED_HOLD_S = 2.0

_FS_ACTIONS = ((0, "Disabled"), (1, "Enabled: land, or stop when rolling"), (2, "Enabled: brake"))

PARAMS: list[ParamDef] = [
    param("FS_THR_ENABLE", ParamType.INT8, 1, 0, 2, "", "RC (throttle) failsafe", _FS_ACTIONS),
    param("FS_THR_VALUE", ParamType.INT16, 975, 910, 1100, "PWM", "Throttle PWM below which the RC failsafe triggers"),
    param("RC_FS_TIMEOUT", ParamType.REAL32, 1.0, 0.1, 10.0, "s", "RC input lost for this long triggers the RC failsafe"),
    param("FS_GCS_ENABLE", ParamType.INT8, 0, 0, 2, "", "Ground-station failsafe", _FS_ACTIONS),
    param("FS_GCS_TIMEOUT", ParamType.REAL32, 5.0, 2.0, 120.0, "s", "Ground-station heartbeat timeout"),
]


class Failsafes:
    """Watches the RC link, the ground station and the battery; acts once per event."""

    def __init__(self, copter: Copter) -> None:
        self._copter = copter
        self.rc = False
        self.gcs = False
        self.battery = BatteryLevel.OK
        self._last_gcs_heartbeat_us: int | None = None
        self._rc_lost_since_us: int | None = None
        # A battery failsafe that stopped a rolling vehicle disarms it once it stands still,
        # unless another mode was chosen meanwhile.
        self._stopping_mode: Mode | None = None
        self._stopped_s = 0.0

    @property
    def active(self) -> bool:
        """Any failsafe in force."""
        return self.rc or self.gcs or self.battery > BatteryLevel.OK

    def gcs_heartbeat(self, now_us: int) -> None:
        """A ground station is alive."""
        self._last_gcs_heartbeat_us = now_us

    def check(self) -> None:
        """The RC and ground-station failsafes (a 10 Hz task)."""
        c = self._copter
        v = c.params.values
        now = c.time_us()
        rc = c.rc
        # RC: no input for RC_FS_TIMEOUT, or the receiver's throttle below FS_THR_VALUE.
        if rc.has_valid_input:
            self._rc_lost_since_us = None
        elif self._rc_lost_since_us is None:
            self._rc_lost_since_us = now
        lost = self._rc_lost_since_us is not None and now - self._rc_lost_since_us >= v["RC_FS_TIMEOUT"] * 1e6
        low_throttle = rc.receiver_ok and not rc.override_active and 0 < rc.throttle_us < v["FS_THR_VALUE"]
        rc_failed = bool(v["FS_THR_ENABLE"]) and (lost or low_throttle)
        if rc_failed and not self.rc:
            self.rc = True
            c.log_failsafe(ErrorSubsystem.FAILSAFE_RADIO, True)
            c.send_text(Severity.CRITICAL, "Radio failsafe")
            self._act(int(v["FS_THR_ENABLE"]), ModeReason.RADIO_FAILSAFE)
        elif not rc_failed and self.rc:
            self.rc = False
            c.log_failsafe(ErrorSubsystem.FAILSAFE_RADIO, False)
            c.mode_switch.resync()
            c.send_text(Severity.INFO, "Radio failsafe cleared")
        # GCS: heartbeats stopped for FS_GCS_TIMEOUT after one was seen.
        seen = self._last_gcs_heartbeat_us
        gcs_failed = bool(v["FS_GCS_ENABLE"]) and seen is not None and now - seen >= v["FS_GCS_TIMEOUT"] * 1e6
        if gcs_failed and not self.gcs:
            self.gcs = True
            c.log_failsafe(ErrorSubsystem.FAILSAFE_GCS, True)
            c.send_text(Severity.CRITICAL, "GCS failsafe")
            self._act(int(v["FS_GCS_ENABLE"]), ModeReason.GCS_FAILSAFE)
        elif not gcs_failed and self.gcs:
            self.gcs = False
            c.log_failsafe(ErrorSubsystem.FAILSAFE_GCS, False)
            c.send_text(Severity.INFO, "GCS failsafe cleared")
        self._disarm_once_stopped()

    def _disarm_once_stopped(self) -> None:
        """After a battery failsafe stopped the rolling vehicle: disarm at rest, as LAND does on touchdown."""
        c = self._copter
        if self._stopping_mode is None:
            return
        if not c.armed or c.mode is not self._stopping_mode:
            self._stopping_mode = None
            return
        self._stopped_s = self._stopped_s + 0.1 if abs(c.odometry.speed_mps) < _STOPPED_MPS else 0.0
        if self._stopped_s >= _STOPPED_HOLD_S:
            self._stopping_mode = None
            c.disarm(force=True, reason="battery failsafe, stopped")

    def battery_update(self) -> None:
        """The battery monitor and its failsafe (a 10 Hz task)."""
        c = self._copter
        monitor = c.battery
        level = monitor.update(c.hal.battery, c.time_us() * 1e-6, 0.1)
        if level <= self.battery:
            return
        self.battery = level
        c.log_failsafe(ErrorSubsystem.FAILSAFE_BATT, True)
        v = c.params.values
        if level == BatteryLevel.CRITICAL:
            text, action = "Battery failsafe: critical", int(v["BATT_FS_CRT_ACT"])
        else:
            text, action = "Battery failsafe: low", int(v["BATT_FS_LOW_ACT"])
        c.send_text(Severity.CRITICAL, f"{text} ({monitor.voltage_v:.2f} V, {monitor.consumed_mah:.0f} mAh used)")
        self._act(action, ModeReason.BATTERY_FAILSAFE)

    def _act(self, action: int, reason: ModeReason) -> None:
        """Land (or stop when rolling), brake, or terminate; nothing when disarmed."""
        c = self._copter
        if not c.armed or action == FailsafeAction.NONE:
            return
        if action == FailsafeAction.TERMINATE:
            c.disarm(force=True, reason="failsafe terminate")
        elif action == FailsafeAction.BRAKE or c.transition.rolling or c.mode.domain is Domain.GROUND:
            c.set_mode(ModeNumber.BRAKE, reason)
            if action == FailsafeAction.LAND and reason == ModeReason.BATTERY_FAILSAFE:
                self._stopping_mode = c.mode
                self._stopped_s = 0.0
        elif c.transition.on_ground:
            c.disarm(force=True, reason="failsafe on the ground")
        else:
            c.set_mode(ModeNumber.LAND, reason)
