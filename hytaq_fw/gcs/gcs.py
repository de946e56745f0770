"""The ground-station interface: ArduPilot's GCS_MAVLink for this vehicle.

`GCS(vehicle, ports)` makes one MAVLink channel per serial port (channel n
uses the `SRn_*` stream rates). The scheduler calls `update()` (50 Hz
suggested): it reads and handles every channel's input, sends what is due
by simulated time (`vehicle.time_us()`), and flushes each channel once.
With a `SigningStore`, MAVLink 2 signing is as ArduPilot's (`hytaq_fw.gcs.signing`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.enums import ModeReason
from hytaq_fw.gcs import commands, params_protocol, standard_modes, streams
from hytaq_fw.gcs.channel import COMPONENT_ID, Channel, ChannelStats
from hytaq_fw.gcs.ftp import FtpServer
from hytaq_fw.gcs.log_transfer import LogTransfer
from hytaq_fw.gcs.params_protocol import ParamListSender
from hytaq_fw.gcs.signing import SigningKeeper, SigningStore
from hytaq_fw.gcs.streams import STREAM_GROUPS, StreamSchedule
from hytaq_fw.gcs.vehicle_interface import GcsVehicle
from hytaq_fw.hal import SerialPort
from hytaq_fw.params import ParamDef, ParamType, ParamValue, param

M = mavlink
STATUSTEXT_LEN = 50
# USB identity of the APM2.5 (its ATmega32U2 USB bridge runs Arduino's Mega 2560 firmware).
USB_VENDOR_ID = 0x2341
USB_PRODUCT_ID = 0x0010
#: Every channel speaks MAVLink 2 (and reads MAVLink 1 and 2).
BASE_CAPABILITIES = M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
#: Each AUTOPILOT_VERSION capability and the message whose handler implements
#: it: a capability is advertised exactly when its handler is registered.
CAPABILITY_HANDLERS = {
    M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT: M.MAVLINK_MSG_ID_PARAM_SET,
    M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST: M.MAVLINK_MSG_ID_PARAM_SET,
    M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT: M.MAVLINK_MSG_ID_COMMAND_INT,
    M.MAV_PROTOCOL_CAPABILITY_FTP: M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL,
    M.MAV_PROTOCOL_CAPABILITY_MISSION_INT: M.MAVLINK_MSG_ID_MISSION_ITEM_INT,
    M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED:
        M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT:
        M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
}
#: Port space kept free of paced traffic (streams, parameter lists) for
#: replies: COMMAND_ACK, PARAM_VALUE, HEARTBEAT, STATUSTEXT.
TX_RESERVE_BYTES = 128
_RC_RELEASE_EXT = 0xFFFE  # UINT16_MAX - 1: release channels 9-18 to the receiver
_UINT16_MAX = 0xFFFF

_ON_DEMAND = {
    M.MAVLINK_MSG_ID_HOME_POSITION,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    standard_modes.MSG_ID_AVAILABLE_MODES,
    standard_modes.MSG_ID_CURRENT_MODE,
    standard_modes.MSG_ID_AVAILABLE_MODES_MONITOR,
}
SENDABLE = frozenset(streams.STREAMED_SENDERS) | _ON_DEMAND

# A handler of one message id: (channel, message, now_us). The dispatch table
# is keyed by id, so each handler takes that id's message class.
_Handler = Callable[[Channel, Any, int], None]


class _Targeted(Protocol):
    """A message aimed at one system and component."""

    @property
    def target_system(self) -> int: ...

    @property
    def target_component(self) -> int: ...


def gcs_param_defs(num_channels: int) -> list[ParamDef]:
    """Parameters of the GCS library for `num_channels` MAVLink channels."""
    return streams.stream_param_defs(num_channels) + [
        param("SYSID_THISMAV", ParamType.INT16, 1, 1, 255, "",
              "MAVLink system id of this vehicle"),
        param("SYSID_MYGCS", ParamType.INT16, 255, 1, 255, "",
              "MAVLink system id of the ground station allowed to send RC override "
              "and manual control"),
    ]


def _rc_override_channels(msg: mavlink.MAVLink_rc_channels_override_message) -> list[int | None]:
    """RC_CHANNELS_OVERRIDE fields as the facade wants them.

    Channels 1-8: UINT16_MAX leaves the channel as is, 0 releases it.
    Channels 9-18: 0 or UINT16_MAX leave it, UINT16_MAX-1 releases it.
    """
    out: list[int | None] = []
    for i in range(1, 19):
        raw: int = getattr(msg, f"chan{i}_raw")
        if i <= 8:
            out.append(None if raw == _UINT16_MAX else raw)
        elif raw == 0 or raw == _UINT16_MAX:
            out.append(None)
        else:
            out.append(0 if raw == _RC_RELEASE_EXT else raw)
    return out


class GCS:
    """MAVLink to ground stations on every port, against the vehicle facade."""

    def __init__(self, vehicle: GcsVehicle, ports: Sequence[SerialPort],
                 state_dir: Path | None = None, signing_store: SigningStore | None = None) -> None:
        """`state_dir`: the board's filesystem, served by MAVFTP (None: no FTP)."""
        self.vehicle = vehicle
        self.params = vehicle.params
        sysid = self.params.get_int("SYSID_THISMAV")
        self.channels = [Channel(i, port, sysid) for i, port in enumerate(ports)]
        self._schedules = [StreamSchedule(i) for i in range(len(self.channels))]
        self._param_lists = [ParamListSender(i) for i in range(len(self.channels))]
        self._param_broadcast: dict[str, None] = {}
        self._last_mode = vehicle.mode_number
        self._last_home = vehicle.telemetry.home
        self._monitor_due_us = 0
        self._modes_seq = standard_modes.modes_seq(vehicle.modes)
        self._statustext_id = 0
        self.params.add_listener(self._on_param_change)
        self.logs = LogTransfer(vehicle, self._for_us, self.send_text)
        self._handlers: dict[int, _Handler] = {
            M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._handle_param_request_list,
            M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._handle_param_request_read,
            M.MAVLINK_MSG_ID_PARAM_SET: self._handle_param_set,
            M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: self._handle_request_data_stream,
            M.MAVLINK_MSG_ID_SET_MODE: self._handle_set_mode,
            M.MAVLINK_MSG_ID_COMMAND_LONG: self._handle_command_long,
            M.MAVLINK_MSG_ID_COMMAND_INT: self._handle_command_int,
            M.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE: self._handle_rc_override,
            M.MAVLINK_MSG_ID_MANUAL_CONTROL: self._handle_manual_control,
            M.MAVLINK_MSG_ID_TIMESYNC: self._handle_timesync,
            M.MAVLINK_MSG_ID_RADIO_STATUS: self._handle_radio_status,
            M.MAVLINK_MSG_ID_RADIO: self._handle_radio_status,
            M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._handle_mission_request_list,
            M.MAVLINK_MSG_ID_MISSION_COUNT: self._handle_mission_upload,
            M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._handle_mission_clear_all,
            M.MAVLINK_MSG_ID_LOG_REQUEST_LIST: self.logs.handle_request_list,
            M.MAVLINK_MSG_ID_LOG_REQUEST_DATA: self.logs.handle_request_data,
            M.MAVLINK_MSG_ID_LOG_REQUEST_END: self.logs.handle_request_end,
            M.MAVLINK_MSG_ID_LOG_ERASE: self.logs.handle_erase,
            M.MAVLINK_MSG_ID_SETUP_SIGNING: self._handle_setup_signing,
        }
        self.ftp = None if state_dir is None else FtpServer(state_dir, self.params)
        if self.ftp is not None:
            self._handlers[M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL] = self._handle_ftp
        self.signing = SigningKeeper(signing_store, self.channels)
        if self.signing.boot_error is not None:
            self.send_text(M.MAV_SEVERITY_ERROR, self.signing.boot_error)

    @property
    def stats(self) -> list[ChannelStats]:
        """Counters per channel (index = channel number)."""
        return [ch.stats for ch in self.channels]

    # ---- the scheduler's entry point -------------------------------------------------

    def update(self) -> None:
        """Handle input, send what is due, flush every channel."""
        if not self.channels:
            return
        v = self.vehicle
        now_us = v.time_us()
        self.signing.tick(now_us)
        for ch in self.channels:
            for msg in ch.receive():
                self._handle(ch, msg, now_us)
        values = self.params.values
        sysid = self.params.get_int("SYSID_THISMAV")
        if self.channels[0].sysid != sysid:
            for ch in self.channels:
                ch.sysid = sysid
        if v.mode_number != self._last_mode:
            self._last_mode = v.mode_number
            for ch in self.channels:
                standard_modes.send_current_mode(ch, v)
        home = v.telemetry.home
        if home != self._last_home:
            self._last_home = home
            for ch in self.channels:
                streams.send_home_position(ch, v, now_us)
        if self._param_broadcast:
            for name in self._param_broadcast:
                for ch in self.channels:
                    params_protocol.send_param_value(ch, self.params, name)
            self._param_broadcast.clear()
        modes_seq = standard_modes.modes_seq(v.modes)
        monitor_due = now_us >= self._monitor_due_us or modes_seq != self._modes_seq
        if monitor_due:
            self._modes_seq = modes_seq
            self._monitor_due_us = now_us + standard_modes.MONITOR_INTERVAL_US
        for ch, schedule, plist in zip(self.channels, self._schedules, self._param_lists):
            # Replies are queued already; the paced traffic gets the room the port
            # has left, less a reserve for the next replies: parameters first.
            room = ch.tx_room() - TX_RESERVE_BYTES
            room -= plist.service(ch, self.params, now_us, room)
            for msg_id in schedule.due(now_us, values, room):
                self.send_message(ch, msg_id, 0)
            # File and log transfers take what the streams left.
            if self.ftp is not None:
                self.ftp.service(ch, ch.tx_room() - TX_RESERVE_BYTES)
            self.logs.service(ch, ch.tx_room() - TX_RESERVE_BYTES)
            if monitor_due:
                standard_modes.send_available_modes_monitor(ch, v)
            ch.flush()
        self._signing_note(self.signing.after_send())

    def close(self) -> None:
        """At shutdown (exit, reboot): store what must outlive it (the signing timestamp)."""
        self._signing_note(self.signing.close())

    def _signing_note(self, text: str | None) -> None:
        if text is not None:
            self.send_text(M.MAV_SEVERITY_WARNING, text)

    def send_text(self, severity: int, text: str) -> None:
        """STATUSTEXT on every channel (MAV_SEVERITY_*); long texts go in chunks."""
        data = text.encode("utf-8", "replace")
        if len(data) <= STATUSTEXT_LEN:
            chunks = [data]
            text_id = 0
        else:
            chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
            if len(chunks[-1]) == STATUSTEXT_LEN:
                chunks.append(b"")  # the terminating NUL lives in a final chunk
            self._statustext_id = self._statustext_id % 0xFFFF + 1
            text_id = self._statustext_id
        for ch in self.channels:
            for seq, chunk in enumerate(chunks):
                ch.send(ch.mav.statustext_encode(severity, chunk, text_id, seq))

    # ---- services used by the command handlers ---------------------------------------

    def schedule(self, ch: Channel) -> StreamSchedule:
        """The message schedule of `ch`."""
        return self._schedules[ch.index]

    def can_send(self, msg_id: int) -> bool:
        """Whether this vehicle can send message `msg_id` at all."""
        return msg_id in SENDABLE

    def available(self, msg_id: int, param2: int) -> bool:
        """Whether `msg_id` can be sent now (home known; a valid mode index)."""
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            return self.vehicle.telemetry.home is not None
        if msg_id == standard_modes.MSG_ID_AVAILABLE_MODES:
            return 0 <= param2 <= len(self.vehicle.modes)
        return True

    def send_message(self, ch: Channel, msg_id: int, param2: int) -> bool:
        """Send one message on `ch`; `param2` selects AVAILABLE_MODES' index."""
        v = self.vehicle
        sender = streams.STREAMED_SENDERS.get(msg_id)
        if sender is not None:
            sender(ch, v, v.time_us())
            return True
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            return streams.send_home_position(ch, v, v.time_us())
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send_autopilot_version(ch)
            return True
        if msg_id == standard_modes.MSG_ID_AVAILABLE_MODES:
            return standard_modes.send_available_modes(ch, v, param2)
        if msg_id == standard_modes.MSG_ID_CURRENT_MODE:
            standard_modes.send_current_mode(ch, v)
            return True
        if msg_id == standard_modes.MSG_ID_AVAILABLE_MODES_MONITOR:
            standard_modes.send_available_modes_monitor(ch, v)
            return True
        return False

    def reboot(self) -> None:
        """Flush (so the ack leaves) and ask the vehicle to reboot."""
        for ch in self.channels:
            ch.flush()
        self.vehicle.request_reboot()

    # ---- input -----------------------------------------------------------------------

    def _on_param_change(self, name: str, value: ParamValue) -> None:
        self._param_broadcast[name] = None

    def _for_us(self, msg: _Targeted) -> bool:
        """Targeted at this vehicle's autopilot (0 counts as "all")."""
        return (msg.target_system in (0, self.channels[0].sysid)
                and msg.target_component in (0, COMPONENT_ID))

    def _handle(self, ch: Channel, msg: mavlink.MAVLink_message, now_us: int) -> None:
        msg_id = msg.get_msgId()
        if (msg.get_srcSystem() == self.params.values["SYSID_MYGCS"]
                or (isinstance(msg, mavlink.MAVLink_heartbeat_message)
                    and msg.type == M.MAV_TYPE_GCS)):
            self.vehicle.gcs_heartbeat(now_us)
        handler = self._handlers.get(msg_id)
        if handler is not None:
            handler(ch, msg, now_us)

    def _handle_param_request_list(self, ch: Channel,
                                   msg: mavlink.MAVLink_param_request_list_message,
                                   now_us: int) -> None:
        if self._for_us(msg):
            # As ArduPilot: a parameter download is when a ground station has
            # just connected, so it gets the version and frame banner again.
            self.vehicle.send_banner()
            self._param_lists[ch.index].start()

    # ---- mission protocol: this vehicle has no AUTO mode, so no missions ------------
    # Ground stations (QGroundControl, MAVProxy's wp module) ask for the mission,
    # fence and rally lists on connecting; an empty list ends the transfer cleanly.

    def _handle_mission_request_list(self, ch: Channel,
                                     msg: mavlink.MAVLink_mission_request_list_message,
                                     now_us: int) -> None:
        if self._for_us(msg):
            ch.send(ch.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                msg.mission_type))

    def _handle_mission_upload(self, ch: Channel, msg: mavlink.MAVLink_mission_count_message,
                               now_us: int) -> None:
        if self._for_us(msg):
            ch.send(ch.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                              M.MAV_MISSION_UNSUPPORTED, msg.mission_type))

    def _handle_mission_clear_all(self, ch: Channel,
                                  msg: mavlink.MAVLink_mission_clear_all_message,
                                  now_us: int) -> None:
        if self._for_us(msg):
            ch.send(ch.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                              M.MAV_MISSION_ACCEPTED, msg.mission_type))

    def _handle_ftp(self, ch: Channel, msg: mavlink.MAVLink_file_transfer_protocol_message,
                    now_us: int) -> None:
        if self.ftp is not None and self._for_us(msg):
            self.ftp.handle(ch, msg, now_us)

    def _handle_param_request_read(self, ch: Channel,
                                   msg: mavlink.MAVLink_param_request_read_message,
                                   now_us: int) -> None:
        if self._for_us(msg):
            params_protocol.handle_request_read(ch, self.params, msg)

    def _handle_param_set(self, ch: Channel, msg: mavlink.MAVLink_param_set_message,
                          now_us: int) -> None:
        if not self._for_us(msg):
            return
        name, refusal = params_protocol.handle_set(self.params, msg)
        if name is None:
            return
        if refusal is not None:
            self.send_text(M.MAV_SEVERITY_WARNING, refusal)
        else:
            for schedule in self._schedules:
                schedule.clear_group_override(name)
        # Answered on every channel, changed or not (ArduPilot's notify).
        self._param_broadcast[name] = None

    def _handle_request_data_stream(self, ch: Channel,
                                    msg: mavlink.MAVLink_request_data_stream_message,
                                    now_us: int) -> None:
        if not self._for_us(msg) or msg.start_stop not in (0, 1):
            return
        rate_hz = msg.req_message_rate if msg.start_stop == 1 else 0
        schedule = self._schedules[ch.index]
        if msg.req_stream_id == M.MAV_DATA_STREAM_ALL:
            for group in range(len(STREAM_GROUPS)):
                schedule.set_group_rate(group, rate_hz)
        elif msg.req_stream_id in schedule.group_of_stream_id:
            schedule.set_group_rate(schedule.group_of_stream_id[msg.req_stream_id], rate_hz)

    def _handle_set_mode(self, ch: Channel, msg: mavlink.MAVLink_set_mode_message,
                         now_us: int) -> None:
        if msg.target_system != ch.sysid:
            return
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = commands.change_mode(self, msg.custom_mode, ModeReason.GCS_COMMAND)
        else:
            result = M.MAV_RESULT_DENIED
        self._ack(ch, msg, M.MAVLINK_MSG_ID_SET_MODE, result)

    def _handle_command_long(self, ch: Channel, msg: mavlink.MAVLink_command_long_message,
                             now_us: int) -> None:
        if self._for_us(msg):
            self._run_command(ch, msg, commands.from_command_long(msg))

    def _handle_command_int(self, ch: Channel, msg: mavlink.MAVLink_command_int_message,
                            now_us: int) -> None:
        if self._for_us(msg):
            self._run_command(ch, msg, commands.from_command_int(msg))

    def _run_command(self, ch: Channel, msg: mavlink.MAVLink_message,
                     cmd: commands.Command) -> None:
        handler = commands.HANDLERS.get(cmd.command)
        result = M.MAV_RESULT_UNSUPPORTED if handler is None else handler(self, ch, cmd)
        self._ack(ch, msg, cmd.command, result)
        for action in cmd.after_ack:
            action()

    def _ack(self, ch: Channel, msg: mavlink.MAVLink_message, command: int, result: int) -> None:
        ch.send(ch.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(),
                                          msg.get_srcComponent()))

    def _from_my_gcs(self, msg: mavlink.MAVLink_message, target_system: int) -> bool:
        """Pilot input: only from SYSID_MYGCS and aimed at this vehicle (as ArduPilot)."""
        return (msg.get_srcSystem() == self.params.values["SYSID_MYGCS"]
                and target_system == self.channels[0].sysid)

    def _handle_rc_override(self, ch: Channel, msg: mavlink.MAVLink_rc_channels_override_message,
                            now_us: int) -> None:
        if (self._from_my_gcs(msg, msg.target_system)
                and msg.target_component in (0, COMPONENT_ID)):
            self.vehicle.rc_override(_rc_override_channels(msg), now_us)

    def _handle_manual_control(self, ch: Channel, msg: mavlink.MAVLink_manual_control_message,
                               now_us: int) -> None:
        if self._from_my_gcs(msg, msg.target):
            self.vehicle.manual_control(msg.x, msg.y, msg.z, msg.r, now_us)

    def _handle_timesync(self, ch: Channel, msg: mavlink.MAVLink_timesync_message,
                         now_us: int) -> None:
        if msg.tc1 == 0:
            ch.send(ch.mav.timesync_encode(now_us * 1000, msg.ts1))

    def _handle_setup_signing(self, ch: Channel, msg: mavlink.MAVLink_setup_signing_message,
                              now_us: int) -> None:
        """A new signing key: accepted on channel 0 (the TCP server, the board's USB) only."""
        if not self._for_us(msg):
            return
        if ch.index != 0:
            self.send_text(M.MAV_SEVERITY_WARNING,
                           f"Signing setup refused: channel {ch.index} is not USB")
            return
        self.send_text(M.MAV_SEVERITY_INFO, self.signing.setup(bytes(msg.secret_key),
                                                               msg.initial_timestamp, now_us))

    def _handle_radio_status(self, ch: Channel, msg: Any, now_us: int) -> None:
        """A telemetry radio on this channel: its free buffer paces the streams (ArduPilot)."""
        self._schedules[ch.index].radio_status(msg.txbuf)

    @property
    def capabilities(self) -> int:
        """MAV_PROTOCOL_CAPABILITY bits of what the registered handlers implement."""
        caps = BASE_CAPABILITIES
        for bit, msg_id in CAPABILITY_HANDLERS.items():
            if msg_id in self._handlers:
                caps |= bit
        return caps

    def _send_autopilot_version(self, ch: Channel) -> None:
        major, minor, patch = self.vehicle.firmware_version
        sw_version = ((major << 24) | (minor << 16) | (patch << 8)
                      | M.FIRMWARE_VERSION_TYPE_OFFICIAL)
        ch.send(ch.mav.autopilot_version_encode(
            self.capabilities, sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            USB_VENDOR_ID, USB_PRODUCT_ID, 0))
