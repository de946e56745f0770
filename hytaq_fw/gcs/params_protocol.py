"""The MAVLink parameter protocol, as ArduPilot implements it.

PARAM_REQUEST_LIST starts a paced send of the whole table on the asking
channel (`SRn_PARAMS` bursts per second of up to `BURST` PARAM_VALUEs, like
ArduPilot's queued parameter send on links without flow control; a burst
shrinks to what the port has room for, and is never skipped).
PARAM_REQUEST_READ answers on the asking channel, by name (index -1) or by
index. PARAM_SET converts and range-checks through the table; a refusal
answers PARAM_VALUE with the current value plus a STATUSTEXT, unknown names
are ignored. Every accepted set, and every change of a value made on board,
goes out as PARAM_VALUE on every channel. Values are C-cast to float.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.gcs.channel import Channel
from hytaq_fw.hal import UNBOUNDED_TX_SPACE
from hytaq_fw.params import ParamError, ParamTable

BURST = 5
#: A PARAM_VALUE frame at most (MAVLink 2, unsigned).
PARAM_VALUE_BYTES = 12 + mavlink.MAVLink_param_value_message.unpacker.size


def param_id_text(raw: str | bytes) -> str:
    """A param_id field as text (pymavlink gives str, or bytes if not UTF-8)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


class ParamListSender:
    """Progress of one channel's paced PARAM_REQUEST_LIST answer."""

    __slots__ = ("rate_param", "cursor", "last_burst_us")

    def __init__(self, channel_index: int) -> None:
        self.rate_param = f"SR{channel_index}_PARAMS"
        self.cursor: int | None = None
        self.last_burst_us = 0

    def start(self) -> None:
        """Begin (or restart) the list from index 0."""
        self.cursor = 0

    def service(self, ch: Channel, table: ParamTable, now_us: int,
                room_bytes: int = UNBOUNDED_TX_SPACE) -> int:
        """Send the next burst if one is due, as much of it as fits in `room_bytes`.

        Returns the bytes queued; with no room the burst waits for the next call.
        """
        if self.cursor is None:
            return 0
        rate_hz = table.get_int(self.rate_param) or 1
        if 0 <= now_us - self.last_burst_us < 1_000_000 // rate_hz:
            return 0
        count = min(BURST, room_bytes // PARAM_VALUE_BYTES)
        if count <= 0:
            return 0
        self.last_burst_us = now_us
        start = self.cursor
        end = min(start + count, len(table))
        for index in range(start, end):
            send_param_value(ch, table, table.name_at(index))
        self.cursor = end if end < len(table) else None
        return (end - start) * PARAM_VALUE_BYTES


def send_param_value(ch: Channel, table: ParamTable, name: str) -> None:
    """PARAM_VALUE of `name` on `ch`, its value C-cast to float."""
    ptype = table.definition(name).ptype
    ch.send(ch.mav.param_value_encode(name.encode(), table.as_float(ptype, table.values[name]),
                                      int(ptype), len(table), table.index_of(name)))


def handle_request_read(ch: Channel, table: ParamTable,
                        msg: mavlink.MAVLink_param_request_read_message) -> None:
    """PARAM_REQUEST_READ: by index, or by name when the index is -1."""
    if msg.param_index >= 0:
        if msg.param_index >= len(table):
            return
        name = table.name_at(msg.param_index)
    else:
        name = param_id_text(msg.param_id)
        if name not in table:
            return
    send_param_value(ch, table, name)


def handle_set(table: ParamTable,
               msg: mavlink.MAVLink_param_set_message) -> tuple[str | None, str | None]:
    """PARAM_SET: returns ``(name to report, refusal text)``.

    The name is None for unknown parameters (ignored); the refusal text is
    None when the value was accepted.
    """
    name = param_id_text(msg.param_id)
    if name not in table:
        return None, None
    try:
        table.set(name, float(msg.param_value), source="GCS")
    except ParamError as err:
        return name, str(err)
    return name, None

