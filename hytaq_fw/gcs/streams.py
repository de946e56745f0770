"""Telemetry messages, ArduPilot's stream groups and the per-channel schedule.

Each message has one sender ``(channel, vehicle, now_us)`` that reads the
vehicle's telemetry (SI units) and packs the MAVLink fields in MAVLink units.
The groups follow ArduCopter's (`SRn_RAW_SENS` ... `SRn_EXTRA3`), with this
vehicle's WHEEL_DISTANCE (cage encoder) in EXTRA3 as ArduRover has it.
Rates count simulated time. `SET_MESSAGE_INTERVAL` overrides a message's
group rate per channel; `REQUEST_DATA_STREAM` overrides a group's rate per
channel until its `SRn_*` parameter is set again (not saved, as ArduPilot).
On a port with a finite transmit buffer a message goes only when it fits
(ArduPilot's payload-space check): what does not fit stays due, so a slow
link thins the streams, low-priority groups first; a telemetry radio's
RADIO_STATUS slows them further while its buffer is filling.
"""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.gcs.channel import Channel
from hytaq_fw.gcs.vehicle_interface import GcsVehicle
from hytaq_fw.hal import UNBOUNDED_TX_SPACE
from hytaq_fw.modes import guided_flag
from hytaq_fw.params import ParamDef, ParamType, ParamValue, param

M = mavlink
SenderFn = Callable[[Channel, GcsVehicle, int], None]

# PID_TUNING axes: the rolling speed loop as ArduRover reports its speed
# controller (ACCZ), the rolling pitch hold as PITCH.
PID_AXIS_SPEED = M.PID_TUNING_ACCZ
PID_AXIS_PITCH = M.PID_TUNING_PITCH
_UINT16_MAX = 0xFFFF
_INT16_MAX = 0x7FFF
_MG_PER_MPS2 = 1000.0 / 9.80665


def _deg_e7(deg: float) -> int:
    return int(round(deg * 1e7))


def _cdeg_0_36000(deg: float) -> int:
    return int(round((deg % 360.0) * 100.0)) % 36000


def _clamp_int16(value: float) -> int:
    return max(-0x8000, min(_INT16_MAX, int(round(value))))


def send_heartbeat(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    base = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
    if guided_flag(v.mode_number):  # modes that hold or go to a position, as ArduCopter flags them
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    if v.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    ch.send(ch.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                    base, v.mode_number, v.system_status, 3))


def send_raw_imu(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    t = v.telemetry
    ax, ay, az = t.imu_accel
    gx, gy, gz = t.imu_gyro
    mx, my, mz = t.compass_field
    ch.send(ch.mav.raw_imu_encode(
        now_us, _clamp_int16(ax * _MG_PER_MPS2), _clamp_int16(ay * _MG_PER_MPS2),
        _clamp_int16(az * _MG_PER_MPS2), _clamp_int16(gx * 1000.0), _clamp_int16(gy * 1000.0),
        _clamp_int16(gz * 1000.0), _clamp_int16(mx * 1000.0), _clamp_int16(my * 1000.0),
        _clamp_int16(mz * 1000.0)))


def send_scaled_pressure(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    t = v.telemetry
    ch.send(ch.mav.scaled_pressure_encode(now_us // 1000, t.baro_pressure_pa / 100.0, 0.0,
                                          _clamp_int16(t.baro_temperature_c * 100.0)))


def send_sys_status(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    t = v.telemetry
    present, enabled, healthy = v.sensors_health
    ch.send(ch.mav.sys_status_encode(
        present, enabled, healthy, v.load_permille,
        min(_UINT16_MAX, int(round(t.battery_voltage_v * 1000.0))),
        _clamp_int16(t.battery_current_a * 100.0), int(t.battery_remaining_pct),
        0, 0, 0, 0, 0, 0))


def send_gps_raw_int(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    t = v.telemetry
    eph = min(_UINT16_MAX, int(round(t.gps_eph_cm)))
    ch.send(ch.mav.gps_raw_int_encode(
        now_us, t.gps_fix_type, _deg_e7(t.gps_lat_deg), _deg_e7(t.gps_lon_deg),
        int(round(t.gps_alt_msl_m * 1000.0)), eph, eph,
        min(_UINT16_MAX - 1, int(round(t.gps_vel_mps * 100.0))), _cdeg_0_36000(t.gps_cog_deg),
        t.gps_num_sats))


def send_extended_sys_state(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    ch.send(ch.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, v.landed_state))


def send_rc_channels(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    t = v.telemetry
    rc = t.rc_channels_us
    count = 0
    for i, pwm in enumerate(rc):
        if pwm > 0:
            count = i + 1
    ch.send(ch.mav.rc_channels_encode(
        now_us // 1000, count, rc[0], rc[1], rc[2], rc[3], rc[4], rc[5], rc[6], rc[7], rc[8],
        rc[9], rc[10], rc[11], rc[12], rc[13], rc[14], rc[15], _UINT16_MAX, _UINT16_MAX,
        t.rc_rssi))


def send_servo_output_raw(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    s = v.telemetry.servo_pwm_us
    ch.send(ch.mav.servo_output_raw_encode(now_us & 0xFFFFFFFF, 0, s[0], s[1], s[2], s[3],
                                           0, 0, 0, 0))


def send_global_position_int(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    t = v.telemetry
    ch.send(ch.mav.global_position_int_encode(
        now_us // 1000, _deg_e7(t.lat_deg), _deg_e7(t.lon_deg), int(round(t.alt_msl_m * 1000.0)),
        int(round(t.rel_alt_m * 1000.0)), _clamp_int16(t.vn_mps * 100.0),
        _clamp_int16(t.ve_mps * 100.0), _clamp_int16(t.vd_mps * 100.0),
        _cdeg_0_36000(t.heading_deg)))


def send_local_position_ned(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    t = v.telemetry
    ch.send(ch.mav.local_position_ned_encode(now_us // 1000, t.pn_m, t.pe_m, t.pd_m,
                                             t.vn_mps, t.ve_mps, t.vd_mps))


def send_attitude(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    t = v.telemetry
    ch.send(ch.mav.attitude_encode(now_us // 1000, t.roll_rad, t.pitch_rad, t.yaw_rad,
                                   t.rollspeed_radps, t.pitchspeed_radps, t.yawspeed_radps))


def send_pid_tuning(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    t = v.telemetry
    for axis, pid in ((PID_AXIS_SPEED, t.pid_speed), (PID_AXIS_PITCH, t.pid_pitch)):
        ch.send(ch.mav.pid_tuning_encode(axis, *pid))


def send_vfr_hud(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    t = v.telemetry
    heading = int(round(t.heading_deg % 360.0)) % 360
    ch.send(ch.mav.vfr_hud_encode(t.airspeed_mps, t.groundspeed_mps, heading,
                                  max(0, min(100, int(round(t.throttle_pct)))), t.alt_msl_m,
                                  t.climb_mps))


def send_system_time(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    # No wall-clock source on board: time_unix_usec 0 means "unknown".
    ch.send(ch.mav.system_time_encode(0, (now_us // 1000) & 0xFFFFFFFF))


def send_battery_status(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    t = v.telemetry
    cells = [min(_UINT16_MAX - 1, int(round(t.battery_voltage_v * 1000.0)))] + [_UINT16_MAX] * 9
    energy_hj = int(round(t.battery_energy_wh * 36.0))  # hJ consumed
    ch.send(ch.mav.battery_status_encode(
        0, M.MAV_BATTERY_FUNCTION_UNKNOWN, M.MAV_BATTERY_TYPE_UNKNOWN, _INT16_MAX, cells,
        _clamp_int16(t.battery_current_a * 100.0), int(round(t.battery_consumed_mah)), energy_hj,
        int(t.battery_remaining_pct)))


def send_wheel_distance(ch: Channel, v: GcsVehicle, now_us: int) -> None:
    t = v.telemetry
    distances = [0.0] * 16
    distances[0] = t.wheel_distance_m
    ch.send(ch.mav.wheel_distance_encode(now_us, 1, distances))


def send_home_position(ch: Channel, v: GcsVehicle, now_us: int) -> bool:
    """HOME_POSITION; False (nothing sent) while home is not set."""
    home = v.telemetry.home
    if home is None:
        return False
    lat, lon, alt = home
    ch.send(ch.mav.home_position_encode(_deg_e7(lat), _deg_e7(lon), int(round(alt * 1000.0)),
                                        0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                        now_us))
    return True


# Stream groups: parameter suffix, MAV_DATA_STREAM id, default rate (Hz), messages.
STREAM_GROUPS: tuple[tuple[str, int, int, tuple[int, ...]], ...] = (
    ("RAW_SENS", M.MAV_DATA_STREAM_RAW_SENSORS, 4,
     (M.MAVLINK_MSG_ID_RAW_IMU, M.MAVLINK_MSG_ID_SCALED_PRESSURE)),
    ("EXT_STAT", M.MAV_DATA_STREAM_EXTENDED_STATUS, 4,
     (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
      M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)),
    ("RC_CHAN", M.MAV_DATA_STREAM_RC_CHANNELS, 4,
     (M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, M.MAVLINK_MSG_ID_RC_CHANNELS)),
    ("POSITION", M.MAV_DATA_STREAM_POSITION, 4,
     (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)),
    ("EXTRA1", M.MAV_DATA_STREAM_EXTRA1, 10,
     (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_PID_TUNING)),
    ("EXTRA2", M.MAV_DATA_STREAM_EXTRA2, 4, (M.MAVLINK_MSG_ID_VFR_HUD,)),
    ("EXTRA3", M.MAV_DATA_STREAM_EXTRA3, 2,
     (M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_BATTERY_STATUS,
      M.MAVLINK_MSG_ID_WHEEL_DISTANCE)),
)
PARAMS_GROUP = "PARAMS"
PARAMS_DEFAULT_HZ = 50

STREAMED_SENDERS: dict[int, SenderFn] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: send_heartbeat,
    M.MAVLINK_MSG_ID_RAW_IMU: send_raw_imu,
    M.MAVLINK_MSG_ID_SCALED_PRESSURE: send_scaled_pressure,
    M.MAVLINK_MSG_ID_SYS_STATUS: send_sys_status,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: send_gps_raw_int,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: send_extended_sys_state,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: send_servo_output_raw,
    M.MAVLINK_MSG_ID_RC_CHANNELS: send_rc_channels,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: send_global_position_int,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: send_local_position_ned,
    M.MAVLINK_MSG_ID_ATTITUDE: send_attitude,
    M.MAVLINK_MSG_ID_PID_TUNING: send_pid_tuning,
    M.MAVLINK_MSG_ID_VFR_HUD: send_vfr_hud,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: send_system_time,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: send_battery_status,
    M.MAVLINK_MSG_ID_WHEEL_DISTANCE: send_wheel_distance,
}
HEARTBEAT_INTERVAL_US = 1_000_000
#: The order groups are served in when the port cannot take them all: the
#: vehicle's state first (status and failsafes, position, attitude), raw sensors last.
GROUP_PRIORITY = ("EXT_STAT", "POSITION", "EXTRA1", "EXTRA2", "RC_CHAN", "EXTRA3", "RAW_SENS")
_GROUP_ORDER = tuple(next(g for g, group in enumerate(STREAM_GROUPS) if group[0] == suffix)
                     for suffix in GROUP_PRIORITY)
MAVLINK2_OVERHEAD_BYTES = 12
MAX_FRAME_BYTES = MAVLINK2_OVERHEAD_BYTES + 255  # a message not streamed by group, unsigned
_FRAMES_PER_SEND = {M.MAVLINK_MSG_ID_PID_TUNING: 2}
#: The most bytes one send of each streamed message puts on the wire (unsigned MAVLink 2).
FRAME_BYTES = {msg_id: _FRAMES_PER_SEND.get(msg_id, 1)
               * (MAVLINK2_OVERHEAD_BYTES + M.mavlink_map[msg_id].unpacker.size)
               for msg_id in STREAMED_SENDERS}
# ArduPilot's stream slowdown from a radio's RADIO_STATUS txbuf (free buffer, %).
SLOWDOWN_MAX_US = 2_000_000


def stream_param_defs(num_channels: int) -> list[ParamDef]:
    """`SRn_*` stream rates for channels 0 .. num_channels-1."""
    defs = []
    for n in range(num_channels):
        for suffix, _, default_hz, msg_ids in STREAM_GROUPS:
            names = ", ".join(M.mavlink_map[i].msgname for i in msg_ids)
            defs.append(param(f"SR{n}_{suffix}", ParamType.INT16, default_hz, 0, 50, "Hz",
                              f"Channel {n} rate of {names}"))
        defs.append(param(f"SR{n}_{PARAMS_GROUP}", ParamType.INT16, PARAMS_DEFAULT_HZ, 0, 50,
                          "Hz", f"Channel {n} parameter list pace: bursts of up to "
                          "5 PARAM_VALUE per second (0: 1 burst/s)"))
    return defs


def _interval_us(rate_hz: float) -> int:
    return int(round(1_000_000 / rate_hz))


class StreamSchedule:
    """When each periodic message of one channel is due, in simulated time."""

    def __init__(self, channel_index: int) -> None:
        n = channel_index
        self.group_params = [f"SR{n}_{suffix}" for suffix, _, _, _ in STREAM_GROUPS]
        self.group_of_stream_id = {sid: i for i, (_, sid, _, _) in enumerate(STREAM_GROUPS)}
        self._group_due_us = [0] * len(STREAM_GROUPS)
        self._group_rate_override: list[int | None] = [None] * len(STREAM_GROUPS)
        # msg id -> interval (us, -1 off); HEARTBEAT is always interval-driven.
        self._intervals: dict[int, int] = {M.MAVLINK_MSG_ID_HEARTBEAT: HEARTBEAT_INTERVAL_US}
        self._msg_due_us: dict[int, int] = {M.MAVLINK_MSG_ID_HEARTBEAT: 0}
        self.slowdown_us = 0  # added to every interval but HEARTBEAT's (RADIO_STATUS)
        self.thinned = 0      # sends skipped because they were held back for room
        self._held: set[int] = set()  # message ids, and -1-group, held back for room

    def set_group_rate(self, group: int, rate_hz: int) -> None:
        """REQUEST_DATA_STREAM: run `group` at `rate_hz` on this channel."""
        self._group_rate_override[group] = rate_hz

    def clear_group_override(self, param_name: str) -> None:
        """The `SRn_*` parameter was set: it rules its group again."""
        if param_name in self.group_params:
            self._group_rate_override[self.group_params.index(param_name)] = None

    def group_rate(self, group: int, values: dict[str, ParamValue]) -> float:
        override = self._group_rate_override[group]
        return values[self.group_params[group]] if override is None else override

    def set_interval(self, msg_id: int, interval_us: int, now_us: int) -> None:
        """SET_MESSAGE_INTERVAL: -1 off, 0 back to the default, else the interval."""
        if interval_us == 0:
            if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                self._intervals[msg_id] = HEARTBEAT_INTERVAL_US
            else:
                self._intervals.pop(msg_id, None)
                self._msg_due_us.pop(msg_id, None)
            return
        self._intervals[msg_id] = interval_us
        self._msg_due_us[msg_id] = now_us

    def interval_us(self, msg_id: int, values: dict[str, ParamValue]) -> int:
        """Current interval of `msg_id` on this channel (-1: not sent)."""
        if msg_id in self._intervals:
            return self._intervals[msg_id]
        for g, (_, _, _, ids) in enumerate(STREAM_GROUPS):
            if msg_id in ids:
                rate = self.group_rate(g, values)
                return _interval_us(rate) if rate > 0 else -1
        return -1

    def radio_status(self, txbuf_percent: int) -> None:
        """A telemetry radio reported its free buffer space: adjust `slowdown_us`.

        ArduPilot's adaptive flow control: nearly full (< 20 % free) slows
        every stream a lot, filling (< 50 %) a little, and a nearly empty
        buffer (> 90 %, > 95 %) speeds them back up; at most 2 s is added.
        """
        slow = self.slowdown_us
        if txbuf_percent < 20 and slow < SLOWDOWN_MAX_US:
            slow += 60_000
        elif txbuf_percent < 50 and slow < SLOWDOWN_MAX_US:
            slow += 20_000
        elif txbuf_percent > 95 and slow > 200_000:
            slow -= 40_000
        elif txbuf_percent > 90 and slow > 0:
            slow -= 20_000
        self.slowdown_us = max(0, slow)

    def _next_due(self, key: int, due_us: int, interval_us: int, now_us: int) -> int:
        """When a message (or group, `key` < 0) sent now is due again.

        If it had been held back for room, counts the sends its lateness skipped.
        """
        if key in self._held:
            self._held.discard(key)
            self.thinned += (now_us - due_us) // interval_us
        due_us += interval_us
        return due_us if due_us > now_us else now_us + interval_us

    def due(self, now_us: int, values: dict[str, ParamValue],
            room_bytes: int = UNBOUNDED_TX_SPACE) -> list[int]:
        """Message ids to send now, advancing their schedule.

        HEARTBEAT goes whenever it is due. The rest goes while it fits in
        `room_bytes` (the port's free space, at `FRAME_BYTES` per message):
        messages with their own interval first, then the groups in
        `GROUP_PRIORITY` order. The first that does not fit, and everything
        after it, waits still due for the next call (late, not lost);
        `thinned` counts the sends that lateness skipped. `slowdown_us`
        stretches every interval but HEARTBEAT's.
        """
        out = []
        slow = self.slowdown_us
        full = False
        for msg_id, interval in self._intervals.items():
            if interval <= 0:
                continue
            due = self._msg_due_us.get(msg_id, now_us)
            if now_us < due:
                continue
            if msg_id != M.MAVLINK_MSG_ID_HEARTBEAT:
                size = FRAME_BYTES.get(msg_id, MAX_FRAME_BYTES)
                if full or size > room_bytes:
                    full = True
                    self._held.add(msg_id)
                    continue
                room_bytes -= size
                interval += slow
            out.append(msg_id)
            self._msg_due_us[msg_id] = self._next_due(msg_id, due, interval, now_us)
        overridden = self._intervals
        for g in _GROUP_ORDER:
            rate = self.group_rate(g, values)
            if rate <= 0:
                continue
            due = self._group_due_us[g]
            if now_us < due:
                continue
            ids = [msg_id for msg_id in STREAM_GROUPS[g][3] if msg_id not in overridden]
            size = sum(FRAME_BYTES[msg_id] for msg_id in ids)
            if full or size > room_bytes:
                full = True
                self._held.add(-1 - g)
                continue
            room_bytes -= size
            self._group_due_us[g] = self._next_due(-1 - g, due, _interval_us(rate) + slow, now_us)
            out += ids
        return out
