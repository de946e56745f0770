"""Numbers the firmware shares with ground stations and logs (ArduPilot's and MAVLink's)."""

from __future__ import annotations

import enum


class ModeReason(enum.IntEnum):
    """Why the mode changed (ArduPilot's ModeReason numbers, in the MODE log)."""

    UNKNOWN = 0
    RC_COMMAND = 1
    GCS_COMMAND = 2
    RADIO_FAILSAFE = 3
    BATTERY_FAILSAFE = 4
    GCS_FAILSAFE = 5
    INITIALISED = 26


class Severity(enum.IntEnum):
    """MAV_SEVERITY of a STATUSTEXT."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class FailsafeAction(enum.IntEnum):
    """What a failsafe does (FS_THR_ENABLE, FS_GCS_ENABLE, BATT_FS_*_ACT)."""

    NONE = 0
    LAND = 1  # land in flight, stop when rolling
    BRAKE = 2
    TERMINATE = 5
