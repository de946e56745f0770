"""MAVLink's standard-modes protocol (QGroundControl 4.4+ shows ROLLING by name).

AVAILABLE_MODES (435), CURRENT_MODE (436) and AVAILABLE_MODES_MONITOR (437)
exist only in pymavlink's `all` dialect; they are packed with the channel's
`all`-dialect encoder so that they continue the channel's sequence numbers.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20 import all as mavlink_all

from hytaq_fw.gcs.channel import Channel
from hytaq_fw.modes import ModeNumber

A = mavlink_all
MSG_ID_AVAILABLE_MODES = A.MAVLINK_MSG_ID_AVAILABLE_MODES
MSG_ID_CURRENT_MODE = A.MAVLINK_MSG_ID_CURRENT_MODE
MSG_ID_AVAILABLE_MODES_MONITOR = A.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR
MONITOR_INTERVAL_US = 3_333_333  # "nominally 0.3 Hz"

# This vehicle's modes that are also standard modes (the rest are NON_STANDARD).
_STANDARD_MODES: dict[int, int] = {
    ModeNumber.ALT_HOLD: A.MAV_STANDARD_MODE_ALTITUDE_HOLD,
    ModeNumber.LAND: A.MAV_STANDARD_MODE_LAND,
}


def standard_mode(number: int) -> int:
    """MAV_STANDARD_MODE of a mode number (NON_STANDARD when there is none)."""
    return int(_STANDARD_MODES.get(number, A.MAV_STANDARD_MODE_NON_STANDARD))


def modes_seq(modes: dict[int, str]) -> int:
    """AVAILABLE_MODES_MONITOR.seq: a digest of the mode set, so it changes
    only when the set changes."""
    text = ";".join(f"{n}={modes[n]}" for n in sorted(modes))
    return zlib.crc32(text.encode()) & 0xFF


def send_available_modes(ch: Channel, v: Any, index: int) -> bool:
    """AVAILABLE_MODES for mode `index` (1-based), or every mode for 0.

    Returns False (nothing sent) for an index outside 1 .. number of modes.
    """
    modes: dict[int, str] = v.modes
    numbers = sorted(modes)
    count = len(numbers)
    chosen: Sequence[int]
    if index == 0:
        chosen = range(1, count + 1)
    elif 1 <= index <= count:
        chosen = (index,)
    else:
        return False
    enc = ch.all_dialect
    for i in chosen:
        number = numbers[i - 1]
        name = modes[number]
        ch.send_all_dialect(enc.available_modes_encode(count, i, standard_mode(number), number, 0,
                                                       name.encode()))
    return True


def send_current_mode(ch: Channel, v: Any) -> None:
    """CURRENT_MODE: the mode's standard mode and number."""
    number: int = v.mode_number
    ch.send_all_dialect(ch.all_dialect.current_mode_encode(standard_mode(number), number, number))


def send_available_modes_monitor(ch: Channel, v: Any) -> None:
    """AVAILABLE_MODES_MONITOR: the digest of the mode set."""
    ch.send_all_dialect(ch.all_dialect.available_modes_monitor_encode(modes_seq(v.modes)))
