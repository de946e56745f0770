"""COMMAND_LONG / COMMAND_INT handlers; each returns a MAV_RESULT.

One table maps MAV_CMD to a handler ``(gcs, channel, params) -> MAV_RESULT``,
where params are the seven command parameters (COMMAND_INT's x, y, z as 5-7).
The caller sends the COMMAND_ACK; a handler that must act after the ack
(reboot) returns a follow-up through `Command.after_ack`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.enums import ModeReason
from hytaq_fw.gcs.channel import Channel
from hytaq_fw.modes import ModeNumber

if TYPE_CHECKING:
    from hytaq_fw.gcs.gcs import GCS

M = mavlink
ARM_FORCE_MAGIC = 21196
LAND_MODE = int(ModeNumber.LAND)


@dataclass(slots=True)
class Command:
    """A command as received: id, seven parameters, and what to do after the ack."""

    command: int
    params: tuple[float, ...]
    after_ack: list[Callable[[], object]] = field(default_factory=list)


Handler = Callable[["GCS", Channel, Command], int]


def _int(x: float) -> int:
    """A float command parameter as an integer; NaN and infinities give -1,
    which no command accepts."""
    return int(x) if math.isfinite(x) else -1


def _arm_disarm(gcs: GCS, ch: Channel, cmd: Command) -> int:
    p1, p2 = cmd.params[0], cmd.params[1]
    force = _int(p2) == ARM_FORCE_MAGIC
    # The vehicle reports its own refusals (STATUSTEXT and log).
    if p1 == 1.0:
        ok, _ = gcs.vehicle.arm(force)
    elif p1 == 0.0:
        ok, _ = gcs.vehicle.disarm(force)
    else:
        return M.MAV_RESULT_UNSUPPORTED
    return M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED


def change_mode(gcs: GCS, number: int, reason: ModeReason) -> int:
    """Ask the vehicle for mode `number`; FAILED if it cannot (the vehicle says why)."""
    ok, _ = gcs.vehicle.set_mode(number, reason)
    return M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED


def _do_set_mode(gcs: GCS, ch: Channel, cmd: Command) -> int:
    base_mode = max(0, _int(cmd.params[0]))
    if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return M.MAV_RESULT_DENIED
    return change_mode(gcs, _int(cmd.params[1]), ModeReason.GCS_COMMAND)


def _nav_land(gcs: GCS, ch: Channel, cmd: Command) -> int:
    return change_mode(gcs, LAND_MODE, ModeReason.GCS_COMMAND)


def _set_message_interval(gcs: GCS, ch: Channel, cmd: Command) -> int:
    msg_id = _int(cmd.params[0])
    interval_us = _int(cmd.params[1]) if math.isfinite(cmd.params[1]) else -2
    if not gcs.can_send(msg_id) or interval_us < -1:
        return M.MAV_RESULT_FAILED
    gcs.schedule(ch).set_interval(msg_id, interval_us, gcs.vehicle.time_us())
    return M.MAV_RESULT_ACCEPTED


def _request_message(gcs: GCS, ch: Channel, cmd: Command) -> int:
    msg_id = _int(cmd.params[0])
    param2 = _int(cmd.params[1])
    if not gcs.can_send(msg_id) or not gcs.available(msg_id, param2):
        return M.MAV_RESULT_FAILED
    # The message follows the ack, as ArduPilot's deferred send does.
    cmd.after_ack.append(lambda: gcs.send_message(ch, msg_id, param2))
    return M.MAV_RESULT_ACCEPTED


def _request_autopilot_capabilities(gcs: GCS, ch: Channel, cmd: Command) -> int:
    if _int(cmd.params[0]) != 1:
        return M.MAV_RESULT_UNSUPPORTED
    cmd.after_ack.append(lambda: gcs.send_message(ch, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0))
    return M.MAV_RESULT_ACCEPTED


def _reboot(gcs: GCS, ch: Channel, cmd: Command) -> int:
    if _int(cmd.params[0]) != 1:
        return M.MAV_RESULT_UNSUPPORTED
    if gcs.vehicle.armed:
        gcs.send_text(M.MAV_SEVERITY_WARNING, "Reboot refused: vehicle armed")
        return M.MAV_RESULT_FAILED
    cmd.after_ack.append(gcs.reboot)
    return M.MAV_RESULT_ACCEPTED


HANDLERS: dict[int, Handler] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    M.MAV_CMD_DO_SET_MODE: _do_set_mode,
    M.MAV_CMD_NAV_LAND: _nav_land,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: _request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _request_autopilot_capabilities,
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _reboot,
}


def from_command_long(msg: mavlink.MAVLink_command_long_message) -> Command:
    return Command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4,
                                 msg.param5, msg.param6, msg.param7))


def from_command_int(msg: mavlink.MAVLink_command_int_message) -> Command:
    return Command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4,
                                 float(msg.x), float(msg.y), msg.z))
