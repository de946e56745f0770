"""The vehicle: HyTAQ's firmware, in the shape of ArduCopter's Copter class.

It owns the parameter table, the estimators, the controllers, the modes, the
arming and failsafe logic, the ground-station link and the log, and runs
them from one task table at SCHED_LOOP_RATE. The world is reached only
through the HAL (`hal.py`).
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path
from typing import Iterable

from . import (
    ahrs as ahrs_mod,
    altitude_control,
    arming as arming_mod,
    attitude_control,
    battery as battery_mod,
    failsafe,
    motors,
    nav,
    rc as rc_mod,
    rolling_control,
)
from .ahrs import Ahrs
from .altitude_control import AltitudeController
from .arming import Arming, ArmingMethod
from .attitude_control import AttitudeController
from .battery import BatteryMonitor
from .enums import ModeReason, Severity
from .failsafe import Failsafes
from .gcs import GCS, gcs_param_defs
from .hal import Hal
from .modes import ALL_MODES, Mode, ModeNumber
from .motors import Mixer
from .nav import AltitudeEstimator, Position, WheelOdometry
from .param_checks import ParamCheck
from .params import ParamDef, ParamStore, ParamTable, ParamType, param
from .rc import RcInput
from .rolling_control import RollingController
from .scheduler import Scheduler, Task
from .telemetry import Telemetry
from .vehicle_log import VehicleLog
from .xbee_record import FLAG_ARMED, FLAG_FAILSAFE, FLAG_ON_GROUND, pack_record

FIRMWARE_NAME = "HyTAQ"
FIRMWARE_VERSION = (0, 1, 0)
FRAME_NAME = "QUAD/X caged hybrid (HyTAQ)"
MAX_GCS_CHANNELS = 4

VEHICLE_PARAMS = [
    param("SCHED_LOOP_RATE", ParamType.INT16, 100, 50, 400, "Hz", "Main loop rate (takes effect at boot)"),
    param("SCHED_DEBUG", ParamType.INT8, 0, 0, 3, "", "Scheduler debug: 1 reports load and slips, 2 also per-task overruns, every 10 s; 3 also logs host timing in PM (breaks log determinism)"),
    param("LAND_SPEED", ParamType.INT16, 50, 30, 200, "cm/s", "Descent rate in LAND and when ROLLING is selected in the air"),
    param("COMPASS_DEC", ParamType.REAL32, 0.0, -3.142, 3.142, "rad", "Magnetic declination"),
    param("XBEE_RATE", ParamType.INT16, 10, 0, 100, "Hz", "Sensor records sent on the radio per second (0 off)"),
    param("XBEE_API", ParamType.INT8, 2, 1, 2, "", "Radio API mode", ((1, "API"), (2, "API with escaping"))),
    param("XBEE_PROTO", ParamType.INT8, 0, 0, 1, "", "Radio protocol", ((0, "802.15.4"), (1, "ZigBee"))),
    param("XBEE_BAUD", ParamType.INT32, 57600, 1200, 230400, "bps", "Radio serial rate"),
]

MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_IN_AIR, MAV_LANDED_STATE_LANDING = 1, 2, 4
SENSOR_GYRO, SENSOR_ACCEL, SENSOR_MAG, SENSOR_BARO, SENSOR_GPS = 0x1, 0x2, 0x4, 0x8, 0x20
SENSOR_MOTORS, SENSOR_RC_RECEIVER, SENSOR_AHRS, SENSOR_BATTERY = 0x8000, 0x10000, 0x200000, 0x2000000
SENSOR_PREARM_CHECK = 0x10000000
SENSORS_PRESENT = (SENSOR_GYRO | SENSOR_ACCEL | SENSOR_MAG | SENSOR_BARO | SENSOR_GPS | SENSOR_MOTORS
                   | SENSOR_RC_RECEIVER | SENSOR_AHRS | SENSOR_BATTERY | SENSOR_PREARM_CHECK)

_REASONS_BY_NAME = {"rc": ModeReason.RC_COMMAND, "gcs": ModeReason.GCS_COMMAND}


def all_param_defs(board_defs: Iterable[ParamDef] = ()) -> list[ParamDef]:
    """Every parameter of the firmware, plus the board's (the simulator's SIM_*)."""
    return [
        *VEHICLE_PARAMS,
        *arming_mod.PARAMS,
        *failsafe.PARAMS,
        *ahrs_mod.PARAMS,
        *nav.PARAMS,
        *battery_mod.PARAMS,
        *rc_mod.PARAMS,
        *motors.PARAMS,
        *attitude_control.PARAMS,
        *altitude_control.PARAMS,
        *rolling_control.PARAMS,
        *gcs_param_defs(MAX_GCS_CHANNELS),
        *board_defs,
    ]


def all_param_checks() -> list[ParamCheck]:
    """Every rule between parameters, from their owners; FLTMODEn against the modes this vehicle has."""
    return [*motors.CHECKS, *rc_mod.CHECKS, *battery_mod.CHECKS,
            *rc_mod.mode_checks(cls.number for cls in ALL_MODES)]


class Copter:
    """The firmware. Call :meth:`update` once per main loop, after the HAL's samples are fresh.

    Parameters
    ----------
    hal: the board.
    board_param_defs: parameters the board adds to the table (SIM_* in simulation).
    defaults_files: ``.parm``/``.param`` files applied over the declared defaults, in order.
    default_overrides: defaults set before the files (``SYSID_THISMAV`` per instance, say).
    unlogged_params: board parameters kept out of the log (wall-clock pacing, which
        must not make two runs' logs differ).
    """

    firmware_name = FIRMWARE_NAME
    firmware_version = FIRMWARE_VERSION

    def __init__(self, hal: Hal, board_param_defs: Iterable[ParamDef] = (),
                 defaults_files: Iterable[Path] = (), default_overrides: dict | None = None,
                 unlogged_params: Iterable[str] = ()):
        self.hal = hal
        self.params = ParamTable(all_param_defs(board_param_defs))
        self.params.add_checks(all_param_checks())
        boot_warnings: list[str] = []
        for name, value in (default_overrides or {}).items():
            self.params.set_default(name, value)
        for path in defaults_files:
            boot_warnings += self.params.load_defaults(path)
        self.param_store = ParamStore(self.params, Path(hal.state_dir) / "eeprom.parm")
        boot_warnings += self.param_store.load()
        v = self.params.values
        self.loop_rate_hz = int(v["SCHED_LOOP_RATE"])
        self.dt_s = 1.0 / self.loop_rate_hz

        self.ahrs = Ahrs(v)
        self.altitude = AltitudeEstimator(v)
        self.odometry = WheelOdometry(v)
        self.position = Position()
        self.battery = BatteryMonitor(v)
        self.rc = RcInput(v)
        self.mixer = Mixer(v)
        self.attitude = AttitudeController(v, self.ahrs)
        self.altitude_ctrl = AltitudeController(v)
        self.rolling_ctrl = RollingController(v, self.mixer)
        self.arming = Arming(self)
        self.failsafes = Failsafes(self)
        self._modes: dict[int, Mode] = {cls.number: cls(self) for cls in ALL_MODES}
        self.mode: Mode = self._modes[ModeNumber.STABILIZE]

        self.armed = False
        self.landed = True
        self.rolling_config = False
        self.reboot_requested = False
        self.thrust_cmd_n = 0.0
        self.messages: deque[tuple[int, int, str]] = deque(maxlen=200)
        self._land_timer_s = 0.0
        self._ground_exit_timer_s = 0.0
        self._switch_position: int | None = None
        self._ahrs_started = False
        self._compass_time_us = 0
        self._radio_due_us = 0
        self._radio_seq = 0
        self._last_load_pct = 0.0

        self.telemetry = Telemetry(self)
        self.gcs = GCS(self, hal.gcs_ports[:MAX_GCS_CHANNELS])
        self._log = None if hal.log_dir is None else VehicleLog(
            self, Path(hal.log_dir), f"{FIRMWARE_NAME} Copter {self.version_string}", frozenset(unlogged_params))
        if self._log is not None:
            self._log.parameters()
        self.params.add_listener(self._on_param_change)
        self.scheduler = Scheduler(self._task_table(), self.loop_rate_hz,
                                   measure_host_time=v["SCHED_DEBUG"] > 0)
        self.send_banner()
        for warning in boot_warnings:
            self.send_text(Severity.WARNING, warning)
        if self.logger is not None and self.logger.stopped_reason:
            self.send_text(Severity.ERROR, f"Logging stopped: {self.logger.stopped_reason}")
        if self._log is not None:
            self._log.mode(ModeReason.INITIALISED)

    def send_banner(self) -> None:
        """The firmware version and frame, as STATUSTEXT (at boot and on a parameter download)."""
        self.send_text(Severity.INFO, f"{FIRMWARE_NAME} {self.version_string}")
        self.send_text(Severity.INFO, f"Frame: {FRAME_NAME}")

    @property
    def version_string(self) -> str:
        """``V0.1.0``."""
        return "V" + ".".join(map(str, FIRMWARE_VERSION))

    @property
    def logger(self):
        """The DataFlash logger, or None without a log (the board may add its own messages)."""
        return None if self._log is None else self._log.logger

    # ------------------------------------------------------------------ tasks
    def _task_table(self) -> list[Task]:
        """Every periodic task, once: function, name, rate (Hz, 0 = every loop), budget (us), priority."""
        log = self._log
        table = [
            Task(self._read_sensors, "read_sensors", 0, 120, 0),
            Task(self._rc_update, "rc_update", 0, 40, 1),
            Task(self._run_mode, "run_mode", 0, 150, 2),
            Task(self._update_land_detector, "land_detector", 0, 20, 3),
            Task(self.arming.stick_check, "arm_stick_check", 10, 20, 10),
            Task(self.failsafes.check, "failsafe_check", 10, 40, 11),
            Task(self.failsafes.battery_update, "battery_update", 10, 40, 12),
            Task(self._gps_update, "gps_update", 10, 30, 13),
            Task(self.gcs.update, "gcs_update", 50, 1500, 20),
            Task(self._send_radio_record, "radio_record", 0, 100, 21),
            Task(self._scheduler_report, "scheduler_report", 1, 100, 28),
            Task(self._param_store_poll, "param_store", 2, 500, 30),
        ]
        if log is not None:
            table += [
                Task(log.fast, "log_fast", 0, 60, 25),
                Task(log.at_25hz, "log_25hz", 25, 150, 26),
                Task(log.at_10hz, "log_10hz", 10, 150, 27),
                Task(self._log_flush, "log_flush", 10, 2000, 29),
            ]
        return table

    def update(self) -> None:
        """One main-loop iteration."""
        self.scheduler.tick(self.hal.clock.micros())

    def time_us(self) -> int:
        """Microseconds since boot (simulated time in SITL)."""
        return self.hal.clock.micros()

    # ---------------------------------------------------------------- sensors
    def _read_sensors(self) -> None:
        """AHRS, cage odometry and altitude from this loop's samples."""
        hal = self.hal
        imu = hal.imu
        gyro = (imu.gyro_x, imu.gyro_y, imu.gyro_z)
        accel = (imu.accel_x, imu.accel_y, imu.accel_z)
        comp = hal.compass
        dec = self.params.values["COMPASS_DEC"]
        earth = (math.cos(dec), math.sin(dec), 0.0)
        dt = self.dt_s
        ahrs = self.ahrs
        field = None
        field_dt_s = 0.0
        if comp.time_us != self._compass_time_us:
            field = (comp.field_x, comp.field_y, comp.field_z)
            field_dt_s = (comp.time_us - self._compass_time_us) * 1e-6
            self._compass_time_us = comp.time_us
        if not self._ahrs_started:
            ahrs.initialise(accel, (comp.field_x, comp.field_y, comp.field_z), earth)
            self._ahrs_started = True
            field = None
        if self.landed or self.rolling_config:
            # The cage's own acceleration, so that it is not taken for tilt.
            odo = self.odometry
            ch, sh = math.cos(ahrs.heading_rad), math.sin(ahrs.heading_rad)
            a_fwd, a_lat = odo.accel_mps2, odo.speed_mps * ahrs.yaw_rate_world_radps
            lin = (a_fwd * ch - a_lat * sh, a_fwd * sh + a_lat * ch, 0.0)
        else:
            lin = (0.0, 0.0, 0.0)
        ahrs.update(gyro, accel, field, earth, lin, dt, field_dt_s)
        self.odometry.update(hal.wheel_encoder, ahrs.rate_y)
        alt = self.altitude
        if not alt.calibrated:
            alt.calibrate(hal.baro, self.loop_rate_hz)
            return
        r = ahrs.r
        accel_down = r[6] * accel[0] + r[7] * accel[1] + r[8] * accel[2] + nav.GRAVITY_MPS2
        alt.update(hal.baro, -accel_down, dt)

    def _gps_update(self) -> None:
        self.position.update(self.hal.gps)

    def _param_store_poll(self) -> None:
        notice = self.param_store.poll(self.time_us() * 1e-6)
        if notice is not None:
            self.send_text(*notice)

    # --------------------------------------------------------------------- rc
    def _rc_update(self) -> None:
        """Receiver and overrides; the mode switch acts when it moves to another band."""
        self.rc.update(self.hal.rc, self.time_us())
        if not self.rc.has_valid_input or self.failsafes.rc:
            return
        position = self.rc.mode_switch_position()
        if position is not None and position != self._switch_position:
            self._switch_position = position
            number = self.params.values[f"FLTMODE{position}"]
            if number != self.mode.number:
                self.set_mode(number, ModeReason.RC_COMMAND)

    def resync_mode_switch(self) -> None:
        """Take the switch's present band as seen (after an RC failsafe clears)."""
        self._switch_position = self.rc.mode_switch_position()

    # ------------------------------------------------------------------ modes
    def _run_mode(self) -> None:
        self.mode.run(self.dt_s)

    def set_mode(self, number: int, reason: ModeReason | str = ModeReason.GCS_COMMAND) -> tuple[bool, str]:
        """Change mode; returns (accepted, message)."""
        if not isinstance(reason, ModeReason):
            reason = _REASONS_BY_NAME.get(str(reason).lower(), ModeReason.GCS_COMMAND)
        mode = self._modes.get(int(number))
        if mode is None:
            text = f"No such mode {int(number)}"
            self.send_text(Severity.WARNING, text)
            return False, text
        if mode is self.mode:
            return True, f"Mode {mode.name}"
        self.mode = mode
        mode.enter()
        text = f"Mode {mode.name}"
        if self.rolling_config and mode.domain == "flight":
            text += ": stopping and levelling first"
        self.send_text(Severity.INFO, text)
        if self._log is not None:
            self._log.mode(reason)
        return True, text

    @property
    def mode_number(self) -> int:
        """The current mode's number (HEARTBEAT custom_mode)."""
        return int(self.mode.number)

    # ------------------------------------------------------- mode primitives
    def motors_off(self) -> None:
        """Disarmed: every motor at MOT_PWM_MIN."""
        self.thrust_cmd_n = 0.0
        self.mixer.output_disarmed()
        self.hal.motors.pwm_us[:] = self.mixer.pwm_us

    def motors_idle(self) -> None:
        """Armed on the ground with the throttle down: spin at MOT_SPIN_ARM."""
        self.thrust_cmd_n = 0.0
        self.attitude.reset()
        self.mixer.output(0.0, 0.0, 0.0, 0.0)
        self.hal.motors.pwm_us[:] = self.mixer.pwm_us

    def fly(self, roll_rad: float, pitch_rad: float, yaw_rate_radps: float, thrust_n: float, dt_s: float) -> None:
        """Attitude control at a thrust (N)."""
        mx, my, mz = self.attitude.update(roll_rad, pitch_rad, yaw_rate_radps, dt_s, self.mixer.limited)
        if self.landed:
            self.attitude.relax_integrators()
        self.thrust_cmd_n = thrust_n
        self.mixer.output(thrust_n, mx, my, mz)
        self.hal.motors.pwm_us[:] = self.mixer.pwm_us

    def hold_altitude(self, climb_mps: float | None, roll_rad: float, pitch_rad: float,
                      yaw_rate_radps: float, dt_s: float) -> None:
        """Altitude control (``climb_mps`` moves the target; None holds it) with attitude control."""
        thrust = self.altitude_ctrl.update(
            climb_mps, self.altitude.alt_m, self.altitude.climb_mps, self.mixer.hover_thrust_n(),
            self.attitude.angle_boost(), dt_s, self.mixer.limited)
        if self.landed:
            self.altitude_ctrl.relax(self.altitude.alt_m)
        self.fly(roll_rad, pitch_rad, yaw_rate_radps, thrust, dt_s)

    def roll_on_ground(self, speed_mps: float, turn_radps: float, pitch_ceiling_rad: float, dt_s: float) -> None:
        """Rolling control towards a speed, a turn rate and (at most) a pitch."""
        ahrs = self.ahrs
        odo = self.odometry
        out = self.rolling_ctrl.update(speed_mps, turn_radps, pitch_ceiling_rad, odo.speed_mps, odo.accel_mps2,
                                       ahrs.theta_rad, ahrs.theta_rate_radps, ahrs.yaw_rate_world_radps, dt_s)
        self.thrust_cmd_n = out.thrust_n
        self.hal.motors.pwm_us[:] = self.mixer.pwm_us

    def enter_ground_config(self, text: str) -> None:
        """The rolling controller takes the motors (after touchdown, or armed on the ground)."""
        self.rolling_config = True
        self.landed = True
        self.rolling_ctrl.reset(self.odometry.speed_mps, self.ahrs.theta_rad)
        self.send_text(Severity.INFO, text)

    def leave_ground_config(self, dt_s: float) -> bool:
        """Stop and level before a flight mode takes over; True once done."""
        if not self.armed:
            self.rolling_config = False
            return True
        self.roll_on_ground(0.0, 0.0, 0.0, dt_s)
        if abs(self.odometry.speed_mps) < 0.2 and abs(self.ahrs.theta_rad) < math.radians(5.0):
            self._ground_exit_timer_s += dt_s
        else:
            self._ground_exit_timer_s = 0.0
        if self._ground_exit_timer_s < 0.5:
            return False
        self._ground_exit_timer_s = 0.0
        self.rolling_config = False
        self.attitude.reset()
        self.altitude_ctrl.reset(self.altitude.alt_m)
        self.send_text(Severity.INFO, f"{self.mode.name}: stopped and level, flight control active")
        return True

    # ----------------------------------------------------------- pilot input
    def pilot_lean_targets(self) -> tuple[float, float]:
        """Roll and pitch targets (rad, aviation) from the sticks, up to ANGLE_MAX."""
        if self.failsafes.rc:
            return 0.0, 0.0
        angle_max = math.radians(self.params.values["ANGLE_MAX"] * 0.01)
        return self.rc.roll * angle_max, -self.rc.pitch * angle_max

    def pilot_yaw_rate(self) -> float:
        """Yaw rate target (rad/s) from the yaw stick."""
        if self.failsafes.rc:
            return 0.0
        return self.rc.yaw * math.radians(self.params.values["PILOT_Y_RATE"])

    def pilot_thrust(self) -> float:
        """STABILIZE thrust (N): mid-stick is the hover thrust."""
        t = self.rc.throttle
        hover = self.mixer.hover_thrust_n()
        if t <= 0.5:
            return 2.0 * t * hover
        return hover + (t - 0.5) * 2.0 * (self.mixer.max_total_thrust_n() - hover)

    def pilot_climb_rate(self) -> float:
        """ALT_HOLD climb rate (m/s) from the throttle, with a deadzone around mid-stick."""
        if self.failsafes.rc:
            return 0.0
        v = self.params.values
        t = self.rc.throttle
        dz = v["THR_DZ"] / 1000.0
        if t > 0.5 + dz:
            return v["PILOT_SPEED_UP"] * 0.01 * (t - 0.5 - dz) / (0.5 - dz)
        if t < 0.5 - dz:
            down = v["PILOT_SPEED_DN"] or v["PILOT_SPEED_UP"]
            return -down * 0.01 * (0.5 - dz - t) / (0.5 - dz)
        return 0.0

    # ---------------------------------------------------------- land detector
    def _update_land_detector(self) -> None:
        """ArduCopter-style: landed when pushing well under hover and not moving for 1 s."""
        if not self.armed:
            self.landed = True
            self._land_timer_s = 0.0
        elif not self.rolling_config:
            hover = self.mixer.hover_thrust_n()
            if self.landed:
                if self.thrust_cmd_n > 1.05 * hover:
                    self.landed = False
                    self._land_timer_s = 0.0
            elif self.thrust_cmd_n < 0.8 * hover and abs(self.altitude.climb_mps) < 0.3:
                self._land_timer_s += self.dt_s
                if self._land_timer_s >= 1.0:
                    self.landed = True
                    self._land_timer_s = 0.0
            else:
                self._land_timer_s = 0.0
        self.arming.auto_disarm(self.dt_s)

    # ------------------------------------------------------- arming, failsafes
    def arm(self, force: bool = False) -> tuple[bool, str]:
        """Arm the motors (MAVLink or rudder); returns (accepted, message)."""
        return self.arming.arm(force)

    def disarm(self, force: bool = False, reason: str = "") -> tuple[bool, str]:
        """Disarm; refused in the air unless forced. With a reason, the firmware disarms by itself."""
        method = ArmingMethod.AUTOMATIC if reason else ArmingMethod.MAVLINK
        return self.arming.disarm(force, reason, method)

    def on_arm(self, forced: bool, method: int) -> None:
        """Controllers start from the present state; home is set where the vehicle stands."""
        if self._log is not None:
            self._log.arm_state(True, forced, method)
        self.armed = True
        self.landed = True
        self.attitude.reset()
        self.altitude_ctrl.reset(self.altitude.alt_m)
        self.rolling_ctrl.reset(self.odometry.speed_mps, self.ahrs.theta_rad)
        gps = self.hal.gps
        if gps.fix_type >= 3:
            self.position.set_home(gps.lat_deg, gps.lon_deg, gps.alt_msl_m)

    def on_disarm(self, forced: bool, method: int) -> None:
        """Motors stop; the body sags back to level inside the cage."""
        if self._log is not None:
            self._log.arm_state(False, forced, method)
        self.armed = False
        self.rolling_config = False
        self.motors_off()

    def gcs_heartbeat(self, now_us: int) -> None:
        """A ground station is alive (the GCS failsafe)."""
        self.failsafes.gcs_heartbeat(now_us)

    # ------------------------------------------------------------- messages
    def send_text(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every ground station, and a MSG in the log."""
        now = self.time_us()
        self.messages.append((now, int(severity), text))
        self.gcs.send_text(int(severity), text)
        if self._log is not None:
            self._log.text(now, text)

    # ------------------------------------------------- ground-station facade
    @property
    def modes(self) -> dict[int, str]:
        """Mode numbers and names this vehicle has."""
        return {number: mode.name for number, mode in self._modes.items()}

    @property
    def system_status(self) -> int:
        """MAV_STATE: CRITICAL under a failsafe, ACTIVE armed, STANDBY otherwise."""
        if self.failsafes.active:
            return MAV_STATE_CRITICAL
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if self.landed:
            return MAV_LANDED_STATE_ON_GROUND
        if self.mode.number in (ModeNumber.LAND, ModeNumber.ROLLING):
            return MAV_LANDED_STATE_LANDING
        return MAV_LANDED_STATE_IN_AIR

    @property
    def sensors_health(self) -> tuple[int, int, int]:
        """SYS_STATUS sensor bitmasks: present, enabled, healthy."""
        healthy = SENSORS_PRESENT
        if not self.ahrs.healthy:
            healthy &= ~SENSOR_AHRS
        if not self.rc.has_valid_input:
            healthy &= ~SENSOR_RC_RECEIVER
        if self.hal.gps.fix_type < 3:
            healthy &= ~SENSOR_GPS
        if self.failsafes.battery:
            healthy &= ~SENSOR_BATTERY
        if self.arming.prearm_failures():
            healthy &= ~SENSOR_PREARM_CHECK
        return SENSORS_PRESENT, SENSORS_PRESENT, healthy

    @property
    def load_permille(self) -> int:
        """Main-loop load (0.1 %): host CPU time per loop period (0 unless SCHED_DEBUG measures it)."""
        return int(min(1000.0, self._last_load_pct * 10.0))

    def rc_override(self, channels: list[int | None], now_us: int) -> None:
        """RC_CHANNELS_OVERRIDE: a PWM overrides, 0 releases, None leaves a channel."""
        for i, pwm in enumerate(channels[: rc_mod.NUM_CHANNELS]):
            if pwm is not None:
                self.rc.set_override(i, int(pwm), now_us)

    def manual_control(self, x: int, y: int, z: int, r: int, now_us: int) -> None:
        """MANUAL_CONTROL: x pitch, y roll, r yaw in -1000..1000, z throttle 0..1000."""
        v = self.params.values

        def stick(n: int, value: int) -> int:
            trim, lo, hi = v[f"RC{n}_TRIM"], v[f"RC{n}_MIN"], v[f"RC{n}_MAX"]
            value = max(-1000, min(1000, value))
            return int(round(trim + value / 1000.0 * ((hi - trim) if value > 0 else (trim - lo))))

        lo3, hi3 = v["RC3_MIN"], v["RC3_MAX"]
        self.rc.set_override(0, stick(1, y), now_us)
        self.rc.set_override(1, stick(2, -x), now_us)
        self.rc.set_override(2, int(round(lo3 + max(0, min(1000, z)) / 1000.0 * (hi3 - lo3))), now_us)
        self.rc.set_override(3, stick(4, r), now_us)

    def request_reboot(self) -> None:
        """Ask the board to restart the firmware (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)."""
        self.reboot_requested = True

    def _on_param_change(self, name: str, value: float) -> None:
        if name in ("SCHED_LOOP_RATE", "SIM_RATE_HZ"):
            self.send_text(Severity.INFO, f"{name} takes effect after a reboot")
        if self._log is not None:
            self._log.param_changed(name, value)

    def shutdown(self) -> None:
        """Save the parameters and close the log (exit, reboot)."""
        self.param_store.close()
        if self._log is not None:
            self._log.close()

    # ---------------------------------------------------------------- radio
    def _send_radio_record(self) -> None:
        """The sensor record of XBEE.md at XBEE_RATE, to the radio's UART."""
        port = self.hal.radio_port
        rate = self.params.values["XBEE_RATE"]
        now = self.time_us()
        if port is None or rate <= 0 or now < self._radio_due_us:
            return
        # On a fixed grid of 1/XBEE_RATE (to the loop's resolution); a missed slot is skipped.
        period_us = 1_000_000 // rate
        self._radio_due_us = max(self._radio_due_us + period_us, now - now % period_us + period_us)
        flags = (FLAG_ARMED if self.armed else 0) | (FLAG_ON_GROUND if self.landed else 0) \
            | (FLAG_FAILSAFE if self.failsafes.active else 0)
        t = self.telemetry
        b = self.battery
        if self.rolling_config:
            f1, f2 = self.rolling_ctrl.out.f1_n, self.rolling_ctrl.out.f2_n
        else:
            f1, f2 = self.mixer.rear_pair_n, self.mixer.front_pair_n
        port.write(pack_record(
            seq=self._radio_seq, time_boot_ms=self.time_us() // 1000, custom_mode=self.mode_number,
            flags=flags, roll_cd=math.degrees(t.roll_rad) * 100, pitch_cd=math.degrees(t.pitch_rad) * 100,
            yaw_cd=t.heading_deg * 100, ground_speed_mmps=self.odometry.speed_mps * 1000,
            encoder_count=self.odometry.count, voltage_mv=b.voltage_v * 1000, current_ca=b.current_a * 100,
            power_dw=b.power_w * 10, consumed_mah=b.consumed_mah, f1_mn=f1 * 1000, f2_mn=f2 * 1000,
            alt_cm=self.altitude.alt_m * 100))
        self._radio_seq = (self._radio_seq + 1) & 0xFFFF

    # ------------------------------------------------------ scheduler report
    def _scheduler_report(self) -> None:
        """Once a second: the load figure, SCHED_DEBUG texts every 10 s, and PM."""
        tasks = self.scheduler.task_stats()
        stats = self.scheduler.take_period_stats()
        if stats.loops == 0:
            return  # the first tick after boot: no period to report yet
        self._last_load_pct = stats.load_pct
        debug = self.params.values["SCHED_DEBUG"]
        if debug and self.time_us() % 10_000_000 < 1_000_000:
            self.send_text(Severity.DEBUG, f"Sched: load {stats.load_pct:.1f}% max {stats.max_loop_us:.0f}us "
                                           f"long {stats.long_loops} slips {stats.slips} ovr {stats.overruns}")
            if debug >= 2:
                for name, ts in tasks.items():
                    if ts.overruns or ts.slips:
                        self.send_text(Severity.DEBUG, f"Sched: {name} over budget {ts.overruns}x, "
                                                       f"slipped {ts.slips}x, mean {ts.total_us / max(ts.runs, 1):.0f}us "
                                                       f"max {ts.max_us:.0f}us")
        if self._log is not None:
            self._log.performance(stats, host_timing=debug >= 3)

    def _log_flush(self) -> None:
        reason = self._log.flush()
        if reason:
            self.send_text(Severity.ERROR, f"Logging stopped: {reason}")
