"""MAVLink's standard-modes protocol (QGroundControl 4.4+ shows ROLLING by name).

AVAILABLE_MODES (435), CURRENT_MODE (436) and AVAILABLE_MODES_MONITOR (437)
exist only in pymavlink's `all` dialect; they are packed with the channel's
`all`-dialect encoder so that they continue the channel's sequence numbers.
"""

from __future__ import annotations

import zlib
from typing import Any

from pymavlink.dialects.v20 import all as mavlink_all

from hytaq_fw.gcs.channel import Channel

A = mavlink_all
MSG_ID_AVAILABLE_MODES = A.MAVLINK_MSG_ID_AVAILABLE_MODES
MSG_ID_CURRENT_MODE = A.MAVLINK_MSG_ID_CURRENT_MODE
MSG_ID_AVAILABLE_MODES_MONITOR = A.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR
MONITOR_INTERVAL_US = 3_333_333  # "nominally 0.3 Hz"

# ArduCopter's custom modes that are also standard modes.
_STANDARD_MODE_BY_NAME = {
    "ALT_HOLD": A.MAV_STANDARD_MODE_ALTITUDE_HOLD,
    "LAND": A.MAV_STANDARD_MODE_LAND,
}


def standard_mode(name: str) -> int:
    """MAV_STANDARD_MODE of a mode name (NON_STANDARD when there is none)."""
    return _STANDARD_MODE_BY_NAME.get(name, A.MAV_STANDARD_MODE_NON_STANDARD)


def modes_seq(modes: dict[int, str]) -> int:
    """AVAILABLE_MODES_MONITOR.seq: a digest of the mode set, so it changes
    only when the set changes."""
    text = ";".join(f"{n}={modes[n]}" for n in sorted(modes))
    return zlib.crc32(text.encode()) & 0xFF


def send_available_modes(ch: Channel, v: Any, index: int) -> bool:
    """AVAILABLE_MODES for mode `index` (1-based), or every mode for 0.

    Returns False (nothing sent) for an index outside 1 .. number of modes.
    """
    modes = v.modes
    numbers = sorted(modes)
    count = len(numbers)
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
        ch.send_all_dialect(enc.available_modes_encode(count, i, standard_mode(name), number, 0,
                                                       name.encode()))
    return True


def send_current_mode(ch: Channel, v: Any) -> None:
    number = v.mode_number
    name = v.modes.get(number, "")
    ch.send_all_dialect(ch.all_dialect.current_mode_encode(standard_mode(name), number, number))


def send_available_modes_monitor(ch: Channel, v: Any) -> None:
    ch.send_all_dialect(ch.all_dialect.available_modes_monitor_encode(modes_seq(v.modes)))
