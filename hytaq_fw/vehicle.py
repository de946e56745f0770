"""The vehicle: HyTAQ's firmware, in the shape of ArduCopter's Copter class.

It owns the parameter table, the estimators, the controllers, the modes and
the ground-station link, and runs them from one task table at
SCHED_LOOP_RATE. The world is reached only through the HAL (`hal.py`).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from pathlib import Path
from typing import Iterable

from . import (
    ahrs as ahrs_mod,
    altitude_control,
    attitude_control,
    battery as battery_mod,
    motors,
    nav,
    rc as rc_mod,
    rolling_control,
)
from .ahrs import Ahrs
from .gcs import GCS
from .log_structures import VEHICLE_MESSAGES
from .logger import DataFlashLogger
from .telemetry import Telemetry
from .xbee_record import pack_record
from .altitude_control import AltitudeController
from .attitude_control import AttitudeController
from .battery import BatteryLevel, BatteryMonitor
from .hal import Hal
from .modes import ALL_MODES, Mode, ModeNumber
from .motors import Mixer
from .nav import AltitudeEstimator, Position, WheelOdometry
from .params import ParamDef, ParamStore, ParamTable, ParamType, param
from .rc import RcInput
from .rolling_control import RollingController
from .scheduler import Scheduler, Task

FIRMWARE_NAME = "HyTAQ"
FIRMWARE_VERSION = (0, 1, 0)
FRAME_NAME = "QUAD/X caged hybrid (HyTAQ)"

_FS_ACTIONS = ((0, "Disabled"), (1, "Enabled: land, or stop when rolling"), (2, "Enabled: brake"))

VEHICLE_PARAMS = [
    param("SCHED_LOOP_RATE", ParamType.INT16, 100, 50, 400, "Hz", "Main loop rate (takes effect at boot)"),
    param("SCHED_DEBUG", ParamType.INT8, 0, 0, 3, "", "Scheduler debug: 1 reports load and slips, 2 also per-task overruns, every 10 s; 3 also logs host timing in PM (breaks log determinism)"),
    param("LAND_SPEED", ParamType.INT16, 50, 30, 200, "cm/s", "Descent rate in LAND and when ROLLING is selected in the air"),
    param("DISARM_DELAY", ParamType.INT8, 10, 0, 127, "s", "Disarm after this long landed with zero throttle in a flight mode (0 never)"),
    param("ARMING_CHECK", ParamType.INT8, 1, 0, 1, "", "Pre-arm checks", ((0, "Disabled"), (1, "All"))),
    param("COMPASS_DEC", ParamType.REAL32, 0.0, -3.142, 3.142, "rad", "Magnetic declination"),
    param("FS_THR_ENABLE", ParamType.INT8, 1, 0, 2, "", "RC (throttle) failsafe", _FS_ACTIONS),
    param("FS_THR_VALUE", ParamType.INT16, 975, 910, 1100, "PWM", "Throttle PWM below which the RC failsafe triggers"),
    param("RC_FS_TIMEOUT", ParamType.REAL32, 1.0, 0.1, 10.0, "s", "RC input lost for this long triggers the RC failsafe"),
    param("FS_GCS_ENABLE", ParamType.INT8, 0, 0, 2, "", "Ground-station failsafe", _FS_ACTIONS),
    param("FS_GCS_TIMEOUT", ParamType.REAL32, 5.0, 2.0, 120.0, "s", "Ground-station heartbeat timeout"),
    param("XBEE_RATE", ParamType.INT16, 10, 0, 100, "Hz", "Sensor records sent on the radio per second (0 off)"),
    param("XBEE_API", ParamType.INT8, 2, 1, 2, "", "Radio API mode", ((1, "API"), (2, "API with escaping"))),
    param("XBEE_PROTO", ParamType.INT8, 0, 0, 1, "", "Radio protocol", ((0, "802.15.4"), (1, "ZigBee"))),
    param("XBEE_BAUD", ParamType.INT32, 57600, 1200, 230400, "bps", "Radio serial rate"),
]


def all_param_defs(board_defs: Iterable[ParamDef] = ()) -> list[ParamDef]:
    """Every parameter of the firmware, plus the board's (the simulator's SIM_*)."""
    from .gcs import gcs_param_defs

    defs: list[ParamDef] = [
        *VEHICLE_PARAMS,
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
    return defs


MAX_GCS_CHANNELS = 4

MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_IN_AIR, MAV_LANDED_STATE_LANDING = 1, 2, 4
SENSOR_GYRO, SENSOR_ACCEL, SENSOR_MAG, SENSOR_BARO, SENSOR_GPS = 0x1, 0x2, 0x4, 0x8, 0x20
SENSOR_MOTORS, SENSOR_RC_RECEIVER, SENSOR_AHRS, SENSOR_BATTERY = 0x8000, 0x10000, 0x200000, 0x2000000
SENSOR_PREARM_CHECK = 0x10000000
SENSORS_PRESENT = (SENSOR_GYRO | SENSOR_ACCEL | SENSOR_MAG | SENSOR_BARO | SENSOR_GPS | SENSOR_MOTORS
                   | SENSOR_RC_RECEIVER | SENSOR_AHRS | SENSOR_BATTERY)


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
    """MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class Copter:
    """The firmware. Call :meth:`update` once per main loop, after the HAL's samples are fresh.

    Parameters
    ----------
    hal: the board.
    board_param_defs: parameters the board adds to the table (SIM_* in simulation).
    defaults_files: ``.parm``/``.param`` files applied over the declared defaults, in order.
    default_overrides: defaults set before the files (``SYSID_THISMAV`` per instance, say).
    """

    def __init__(self, hal: Hal, board_param_defs: Iterable[ParamDef] = (),
                 defaults_files: Iterable[Path] = (), default_overrides: dict | None = None):
        self.hal = hal
        self.params = ParamTable(all_param_defs(board_param_defs))
        self.boot_warnings: list[str] = []
        for name, value in (default_overrides or {}).items():
            self.params.set_default(name, value)
        for path in defaults_files:
            self.boot_warnings += self.params.load_defaults(path) or []
        self.param_store = ParamStore(self.params, Path(hal.state_dir) / "eeprom.parm")
        self.boot_warnings += self.param_store.load()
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
        self._modes: dict[int, Mode] = {cls.number: cls(self) for cls in ALL_MODES}
        self.mode: Mode = self._modes[ModeNumber.STABILIZE]

        self.armed = False
        self.landed = True
        self.rolling_config = False
        self.reboot_requested = False
        self.messages: deque[tuple[int, int, str]] = deque(maxlen=200)
        self.thrust_cmd_n = 0.0
        self._land_timer_s = 0.0
        self._ground_exit_timer_s = 0.0
        self._disarm_timer_s = 0.0
        self._stick_arm_timer_s = 0.0
        self._switch_position: int | None = None
        self.failsafe_rc = False
        self.failsafe_gcs = False
        self.failsafe_battery = BatteryLevel.OK
        self._last_gcs_heartbeat_us: int | None = None
        self._rc_lost_since_us: int | None = None
        self._ahrs_started = False
        self._xbee_accum_us = 0
        self._xbee_seq = 0
        self._last_load_pct = 0.0
        self.params.add_listener(self._on_param_change)

        self.telemetry = Telemetry(self)
        self.gcs = GCS(self, hal.gcs_ports[:MAX_GCS_CHANNELS])
        self.logger: DataFlashLogger | None = None
        log_dir = getattr(hal, "log_dir", None)
        if log_dir is not None:
            self.logger = DataFlashLogger(Path(log_dir), VEHICLE_MESSAGES, f"{FIRMWARE_NAME} Copter {self.version_string}")
            self._log_parameters()
        self.scheduler = Scheduler(self._task_table(), self.loop_rate_hz,
                                   measure_host_time=self.params.values["SCHED_DEBUG"] > 0)
        self.send_text(Severity.INFO, f"{FIRMWARE_NAME} {self.version_string}")
        self.send_text(Severity.INFO, f"Frame: {FRAME_NAME}")
        for warning in self.boot_warnings:
            self.send_text(Severity.WARNING, warning)
        if self.logger is not None and self.logger.stopped_reason:
            self.send_text(Severity.ERROR, f"Logging stopped: {self.logger.stopped_reason}")
        self._log_mode(ModeReason.INITIALISED)

    @property
    def version_string(self) -> str:
        """``V0.1.0``."""
        return "V" + ".".join(map(str, FIRMWARE_VERSION))

    firmware_name = FIRMWARE_NAME
    firmware_version = FIRMWARE_VERSION

    # ------------------------------------------------------------------ tasks
    def _task_table(self) -> list[Task]:
        """Every periodic task, once (rate Hz, budget us, priority)."""
        return [
            Task(self._read_sensors, "read_sensors", 0, 120, 0),
            Task(self._rc_update, "rc_update", 0, 40, 1),
            Task(self._run_mode, "run_mode", 0, 150, 2),
            Task(self._update_land_detector, "land_detector", 0, 20, 3),
            Task(self._arm_stick_check, "arm_stick_check", 10, 20, 10),
            Task(self._failsafe_check, "failsafe_check", 10, 40, 11),
            Task(self._battery_update, "battery_update", 10, 40, 12),
            Task(self._gps_update, "gps_update", 10, 30, 13),
            Task(self.gcs.update, "gcs_update", 50, 1500, 20),
            Task(self._send_radio_record, "radio_record", 50, 100, 21),
            Task(self._log_fast, "log_fast", 0, 60, 25),
            Task(self._log_25hz, "log_25hz", 25, 150, 26),
            Task(self._log_10hz, "log_10hz", 10, 150, 27),
            Task(self._log_performance, "log_pm", 1, 100, 28),
            Task(self._log_flush, "log_flush", 10, 2000, 29),
            Task(self._param_store_poll, "param_store", 2, 500, 30),
        ]

    def update(self) -> None:
        """One main-loop iteration."""
        self.scheduler.tick(self.hal.clock.micros())

    def time_us(self) -> int:
        """Microseconds since boot (simulated time in SITL)."""
        return self.hal.clock.micros()

    # ---------------------------------------------------------------- sensors
    def _read_sensors(self) -> None:
        hal = self.hal
        imu = hal.imu
        gyro = (imu.gyro_x, imu.gyro_y, imu.gyro_z)
        accel = (imu.accel_x, imu.accel_y, imu.accel_z)
        comp = hal.compass
        field = (comp.field_x, comp.field_y, comp.field_z)
        dec = self.params.values["COMPASS_DEC"]
        earth = (math.cos(dec), math.sin(dec), 0.0)
        dt = self.dt_s
        ahrs = self.ahrs
        if not self._ahrs_started:
            ahrs.initialise(accel, field, earth)
            self._ahrs_started = True
        if self.landed or self.rolling_config:
            odo = self.odometry
            ch, sh = math.cos(ahrs.heading_rad), math.sin(ahrs.heading_rad)
            turn = ahrs.yaw_rate_world_radps
            a_fwd, a_lat = odo.accel_mps2, odo.speed_mps * turn
            lin = (a_fwd * ch - a_lat * sh, a_fwd * sh + a_lat * ch, 0.0)
        else:
            lin = (0.0, 0.0, 0.0)
        ahrs.update(gyro, accel, field, earth, lin, dt)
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

    def _battery_update(self) -> None:
        level = self.battery.update(self.hal.battery, self.time_us() * 1e-6, 0.1)
        if level > self.failsafe_battery:
            self.failsafe_battery = level
            if level == BatteryLevel.CRITICAL:
                text, action = "Battery failsafe: critical", self.params.values["BATT_FS_CRT_ACT"]
            else:
                text, action = "Battery failsafe: low", self.params.values["BATT_FS_LOW_ACT"]
            self.send_text(Severity.CRITICAL, f"{text} ({self.battery.voltage_v:.2f} V, {self.battery.consumed_mah:.0f} mAh used)")
            self._failsafe_action(action, ModeReason.BATTERY_FAILSAFE)

    def _param_store_poll(self) -> None:
        warning = self.param_store.poll(self.time_us() * 1e-6)
        if warning:
            self.send_text(Severity.ERROR, warning)

    # --------------------------------------------------------------------- rc
    def _rc_update(self) -> None:
        now = self.time_us()
        self.rc.update(self.hal.rc, now)
        position = self.rc.mode_switch_position() if self.rc.has_valid_input and not self.failsafe_rc else None
        if position is not None and position != self._switch_position:
            self._switch_position = position
            number = self.params.values[f"FLTMODE{position}"]
            if number != self.mode.number:
                self.set_mode(number, ModeReason.RC_COMMAND)

    def _arm_stick_check(self) -> None:
        """Rudder arming: throttle down and yaw right (arm) or left (disarm) for 2 s."""
        rc = self.rc
        if not rc.has_valid_input or self.failsafe_rc or rc.throttle > 0.05:
            self._stick_arm_timer_s = 0.0
            return
        if (rc.yaw > 0.9 and not self.armed) or (rc.yaw < -0.9 and self.armed):
            self._stick_arm_timer_s += 0.1
        else:
            self._stick_arm_timer_s = 0.0
            return
        if self._stick_arm_timer_s >= 2.0 - 1e-9:
            self._stick_arm_timer_s = 0.0
            if not self.armed:
                self.arm(force=False)
            elif self.landed:
                self.disarm(force=False)

    # ------------------------------------------------------------------ modes
    def _run_mode(self) -> None:
        self.mode.run(self.dt_s)

    def set_mode(self, number: int, reason: ModeReason | str = ModeReason.GCS_COMMAND) -> tuple[bool, str]:
        """Change mode; returns (accepted, message)."""
        reason = _mode_reason(reason)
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
        self.on_mode_change(mode, reason)
        return True, text

    def on_mode_change(self, mode: Mode, reason: ModeReason) -> None:
        """Log the change."""
        self._log_mode(reason)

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
        out = self.rolling_ctrl.update(speed_mps, turn_radps, pitch_ceiling_rad, self.odometry.speed_mps,
                                       ahrs.theta_rad, ahrs.theta_rate_radps, ahrs.yaw_rate_world_radps, dt_s)
        self.thrust_cmd_n = out.thrust_n
        self.hal.motors.pwm_us[:] = self.mixer.pwm_us

    def enter_ground_config(self, text: str) -> None:
        """The rolling controller takes the motors (after touchdown, or armed on the ground)."""
        self.rolling_config = True
        self.landed = True
        self.rolling_ctrl.reset(self.odometry.speed_mps, self.ahrs.theta_rad)
        self.send_text_info(text)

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
        self.send_text_info(f"{self.mode.name}: stopped and level, flight control active")
        return True

    # ----------------------------------------------------------- pilot input
    def pilot_lean_targets(self) -> tuple[float, float]:
        """Roll and pitch targets (rad, aviation) from the sticks, up to ANGLE_MAX."""
        if self.failsafe_rc:
            return 0.0, 0.0
        angle_max = math.radians(self.params.values["ANGLE_MAX"] * 0.01)
        return self.rc.roll * angle_max, -self.rc.pitch * angle_max

    def pilot_yaw_rate(self) -> float:
        """Yaw rate target (rad/s) from the yaw stick."""
        if self.failsafe_rc:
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
        if self.failsafe_rc:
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
        if not self.armed or self.rolling_config:
            self._land_timer_s = 0.0
            self.landed = True if not self.armed else self.landed
            self._auto_disarm()
            return
        hover = self.mixer.hover_thrust_n()
        if self.landed:
            if self.thrust_cmd_n > 1.05 * hover:
                self.landed = False
                self._land_timer_s = 0.0
        else:
            still = abs(self.altitude.climb_mps) < 0.3
            if self.thrust_cmd_n < 0.8 * hover and still:
                self._land_timer_s += self.dt_s
                if self._land_timer_s >= 1.0:
                    self.landed = True
                    self._land_timer_s = 0.0
            else:
                self._land_timer_s = 0.0
        self._auto_disarm()

    def _auto_disarm(self) -> None:
        delay = self.params.values["DISARM_DELAY"]
        # As ArduCopter: the throttle stick at zero, not merely the motors idling.
        idle = self.armed and self.landed and not self.rolling_config and self.mode.domain == "flight" \
            and self.rc.throttle <= 0.02
        if not idle or delay <= 0:
            self._disarm_timer_s = 0.0
            return
        self._disarm_timer_s += self.dt_s
        if self._disarm_timer_s >= delay:
            self._disarm_timer_s = 0.0
            self.disarm(force=True, reason="auto-disarm: landed with throttle down")

    # ---------------------------------------------------------------- arming
    def prearm_failures(self) -> list[str]:
        """Why arming would be refused (empty when the checks pass)."""
        fails = []
        v = self.params.values
        if not self.ahrs.healthy:
            fails.append("AHRS not healthy")
        if not self.altitude.calibrated:
            fails.append("Baro not calibrated")
        if v["BATT_MONITOR"] and v["BATT_LOW_VOLT"] > 0 and self.battery.voltage_v < v["BATT_LOW_VOLT"]:
            fails.append(f"Battery below minimum arming voltage {v['BATT_LOW_VOLT']:.1f} V")
        if self.failsafe_battery:
            fails.append("Battery failsafe")
        if v["FS_THR_ENABLE"] and not self.rc.has_valid_input:
            fails.append("RC not found")
        if self.failsafe_rc:
            fails.append("Radio failsafe")
        if self.failsafe_gcs:
            fails.append("GCS failsafe")
        return fails

    def arm(self, force: bool = False) -> tuple[bool, str]:
        """Arm the motors; returns (accepted, message). ``force`` skips the checks."""
        if self.armed:
            return True, "Already armed"
        if not force:
            if not self.mode.armable:
                return self._refuse_arming(f"Mode {self.mode.name} not armable")
            if self.params.values["ARMING_CHECK"]:
                fails = self.prearm_failures()
                if fails:
                    return self._refuse_arming(fails[0])
            if not self.mode.throttle_low_for_arming(self.rc.throttle):
                return self._refuse_arming("Throttle too high")
        self.armed = True
        self.landed = True
        self.attitude.reset()
        self.altitude_ctrl.reset(self.altitude.alt_m)
        self.rolling_ctrl.reset(self.odometry.speed_mps, self.ahrs.theta_rad)
        pos = self.position
        if pos.home is not None or self.hal.gps.fix_type >= 3:
            pos.set_home(self.hal.gps.lat_deg, self.hal.gps.lon_deg, self.hal.gps.alt_msl_m)
        self.send_text(Severity.INFO, "Arming motors")
        return True, "Arming motors"

    def _refuse_arming(self, reason: str) -> tuple[bool, str]:
        text = f"PreArm: {reason}"
        self.send_text(Severity.CRITICAL, text)
        return False, text

    def disarm(self, force: bool = False, reason: str = "") -> tuple[bool, str]:
        """Disarm; refused in the air unless forced."""
        if not self.armed:
            return True, "Already disarmed"
        if not force and not self.landed:
            text = "Disarm refused: vehicle is airborne"
            self.send_text(Severity.WARNING, text)
            return False, text
        self.armed = False
        self.rolling_config = False
        self.motors_off()
        text = "Disarming motors" + (f" ({reason})" if reason else "")
        self.send_text(Severity.INFO, text)
        return True, text

    # ------------------------------------------------------------- failsafes
    @property
    def failsafe_active(self) -> bool:
        """Any failsafe in force (HEARTBEAT system_status CRITICAL)."""
        return self.failsafe_rc or self.failsafe_gcs or self.failsafe_battery > BatteryLevel.OK

    def _failsafe_check(self) -> None:
        v = self.params.values
        now = self.time_us()
        rc = self.rc
        # RC: no input for RC_FS_TIMEOUT, or the receiver's throttle below FS_THR_VALUE.
        if rc.has_valid_input:
            self._rc_lost_since_us = None
        elif self._rc_lost_since_us is None:
            self._rc_lost_since_us = now
        lost = self._rc_lost_since_us is not None and now - self._rc_lost_since_us >= v["RC_FS_TIMEOUT"] * 1e6
        low_throttle = rc.receiver_ok and not rc.override_active and 0 < rc.throttle_us < v["FS_THR_VALUE"]
        rc_failed = bool(v["FS_THR_ENABLE"]) and (lost or low_throttle)
        if rc_failed and not self.failsafe_rc:
            self.failsafe_rc = True
            self.send_text(Severity.CRITICAL, "Radio failsafe")
            self._failsafe_action(v["FS_THR_ENABLE"], ModeReason.RADIO_FAILSAFE)
        elif not rc_failed and self.failsafe_rc:
            self.failsafe_rc = False
            self._switch_position = rc.mode_switch_position()
            self.send_text(Severity.INFO, "Radio failsafe cleared")
        # GCS: heartbeats stopped for FS_GCS_TIMEOUT after one was seen.
        seen = self._last_gcs_heartbeat_us
        gcs_failed = bool(v["FS_GCS_ENABLE"]) and seen is not None and now - seen >= v["FS_GCS_TIMEOUT"] * 1e6
        if gcs_failed and not self.failsafe_gcs:
            self.failsafe_gcs = True
            self.send_text(Severity.CRITICAL, "GCS failsafe")
            self._failsafe_action(v["FS_GCS_ENABLE"], ModeReason.GCS_FAILSAFE)
        elif not gcs_failed and self.failsafe_gcs:
            self.failsafe_gcs = False
            self.send_text(Severity.INFO, "GCS failsafe cleared")

    def _failsafe_action(self, action: int, reason: ModeReason) -> None:
        """Land (or stop when rolling), brake, or terminate; nothing when disarmed."""
        if not self.armed or action == 0:
            return
        if action == 5:
            self.disarm(force=True, reason="failsafe terminate")
        elif action == 2 or self.rolling_config or self.mode.domain == "ground":
            self.set_mode(ModeNumber.BRAKE, reason)
        elif self.landed:
            self.disarm(force=True, reason="failsafe on the ground")
        else:
            self.set_mode(ModeNumber.LAND, reason)

    def gcs_heartbeat(self, now_us: int) -> None:
        """A ground station is alive."""
        self._last_gcs_heartbeat_us = now_us

    # ------------------------------------------------------------- messages
    def send_text(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every ground station (and the log)."""
        now = self.time_us()
        self.messages.append((now, int(severity), text))
        self.gcs.send_text(int(severity), text)
        if self.logger is not None:
            self.logger.write_msg(now, text)

    def send_text_info(self, text: str) -> None:
        """An informational STATUSTEXT."""
        self.send_text(Severity.INFO, text)

    # ------------------------------------------------- ground-station facade
    @property
    def modes(self) -> dict[int, str]:
        """Mode numbers and names this vehicle has."""
        return {number: mode.name for number, mode in self._modes.items()}

    @property
    def system_status(self) -> int:
        """MAV_STATE: CRITICAL under a failsafe, ACTIVE armed, STANDBY otherwise."""
        if self.failsafe_active:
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
        present = SENSORS_PRESENT
        healthy = present
        if not self.ahrs.healthy:
            healthy &= ~(SENSOR_AHRS)
        if not self.rc.has_valid_input:
            healthy &= ~SENSOR_RC_RECEIVER
        if self.hal.gps.fix_type < 3:
            healthy &= ~SENSOR_GPS
        if self.failsafe_battery:
            healthy &= ~SENSOR_BATTERY
        if not self.prearm_failures():
            present |= SENSOR_PREARM_CHECK
            healthy |= SENSOR_PREARM_CHECK
        else:
            present |= SENSOR_PREARM_CHECK
        return present, present, healthy

    @property
    def load_permille(self) -> int:
        """Main-loop load (0.1 %), host CPU time per loop period."""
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
        if self.logger is not None:
            self.logger.write_parm(self.time_us(), name, float(value), float(self.params.default(name)))

    def shutdown(self) -> None:
        """Save the parameters and close the log (exit, reboot)."""
        self.param_store.flush()
        if self.logger is not None:
            self.logger.close()

    # ---------------------------------------------------------------- radio
    def _send_radio_record(self) -> None:
        """The sensor record of XBEE.md at XBEE_RATE, to the radio's UART."""
        port = self.hal.radio_port
        rate = self.params.values["XBEE_RATE"]
        if port is None or rate <= 0:
            return
        self._xbee_accum_us += 20_000
        period_us = 1_000_000 // rate
        if self._xbee_accum_us < period_us:
            return
        self._xbee_accum_us -= period_us
        if self._xbee_accum_us > period_us:
            self._xbee_accum_us = 0
        flags = (1 if self.armed else 0) | (2 if self.landed else 0) | (4 if self.failsafe_active else 0)
        t = self.telemetry
        b = self.battery
        out = self.rolling_ctrl.out if self.rolling_config else None
        f1 = out.f1_n if out else self.mixer.rear_pair_n
        f2 = out.f2_n if out else self.mixer.front_pair_n
        port.write(pack_record(
            seq=self._xbee_seq, time_boot_ms=self.time_us() // 1000, custom_mode=self.mode_number,
            flags=flags, roll_cd=math.degrees(t.roll_rad) * 100, pitch_cd=math.degrees(t.pitch_rad) * 100,
            yaw_cd=t.heading_deg * 100, ground_speed_mmps=self.odometry.speed_mps * 1000,
            encoder_count=self.odometry.count, voltage_mv=b.voltage_v * 1000, current_ca=b.current_a * 100,
            power_dw=b.power_w * 10, consumed_mah=b.consumed_mah, f1_mn=f1 * 1000, f2_mn=f2 * 1000,
            alt_cm=self.altitude.alt_m * 100))
        self._xbee_seq = (self._xbee_seq + 1) & 0xFFFF

    # -------------------------------------------------------------- logging
    def _log_parameters(self) -> None:
        params = self.params
        for name in params.names:
            self.logger.write_parm(0, name, float(params.values[name]), float(params.default(name)))

    def _log_mode(self, reason: ModeReason) -> None:
        if self.logger is not None:
            self.logger.write("MODE", self.time_us(), int(self.mode.number), int(self.mode.number), int(reason))

    def _log_fast(self) -> None:
        """GRND at the loop rate while rolling."""
        if self.logger is None or not self.rolling_config or not self.armed:
            return
        o = self.rolling_ctrl.out
        self.logger.write("GRND", self.time_us(), o.target_speed_mps, o.speed_mps,
                          math.degrees(o.target_theta_rad), math.degrees(o.theta_rad),
                          o.thrust_n, o.theta_moment_nm, o.f1_n, o.f2_n)

    def _log_25hz(self) -> None:
        log = self.logger
        if log is None:
            return
        now = self.time_us()
        a = self.ahrs
        att = self.attitude
        log.write("ATT", now, math.degrees(att.target_roll_rad), math.degrees(a.roll_rad),
                  math.degrees(att.target_pitch_rad), math.degrees(a.pitch_rad),
                  math.degrees(att.target_yaw_rad) % 360.0, math.degrees(a.yaw_rad) % 360.0)
        pwm = self.hal.motors.pwm_us
        log.write("RCOU", now, pwm[0], pwm[1], pwm[2], pwm[3])
        alt = self.altitude
        ctl = self.altitude_ctrl
        hover = self.mixer.hover_thrust_n()
        log.write("CTUN", now, self.rc.throttle, self.thrust_cmd_n / self.mixer.max_total_thrust_n(),
                  hover / self.mixer.max_total_thrust_n(), ctl.target_alt_m, alt.alt_m, alt.baro_alt_m,
                  ctl.target_climb_mps, alt.climb_mps)
        imu = self.hal.imu
        log.write("IMU", now, 0, imu.gyro_x, imu.gyro_y, imu.gyro_z, imu.accel_x, imu.accel_y, imu.accel_z)
        if self.rolling_config and self.armed:
            rc = self.rolling_ctrl
            self._log_pid("PIDS", now, rc.speed_pid.terms, self.mixer.limited)
            self._log_pid("PIDT", now, rc.pitch_pid.terms, self.mixer.limited)

    def _log_pid(self, name: str, now: int, t, limited: bool) -> None:
        self.logger.write(name, now, t.target, t.actual, t.error, t.p, t.i, t.d, t.ff, 1.0, 0.0, int(limited))

    def _log_10hz(self) -> None:
        log = self.logger
        if log is None:
            return
        now = self.time_us()
        b = self.battery
        log.write("BAT", now, 0, b.voltage_v, b.voltage_v + b.current_a * 0.05, b.current_a, b.consumed_mah,
                  b.consumed_wh, 0.05, max(0, b.remaining_pct))
        log.write("PWR", now, b.power_w, b.consumed_wh, self.odometry.distance_m)
        ch = self.rc.channels_us
        log.write("RCIN", now, *ch[:14])
        odo = self.odometry
        log.write("WENC", now, odo.distance_m, 100, odo.count, 0.0, odo.speed_mps)
        log.write("BARO", now, 0, self.altitude.baro_alt_m, self.hal.baro.pressure_pa,
                  self.hal.baro.temperature_c, self.altitude.climb_mps)

    def _log_performance(self) -> None:
        """PM once a second; SCHED_DEBUG reports, and host timing if asked for."""
        stats = self.scheduler.take_period_stats()
        self._last_load_pct = stats.load_pct
        debug = self.params.values["SCHED_DEBUG"]
        if debug and self.time_us() % 10_000_000 < 1_000_000:
            self.send_text(Severity.DEBUG, f"Sched: load {stats.load_pct:.1f}% max {stats.max_loop_us:.0f}us "
                                           f"long {stats.long_loops} slips {stats.slips} ovr {stats.overruns}")
            if debug >= 2:
                for name, ts in self.scheduler.task_stats().items():
                    if ts.overruns:
                        self.send_text(Severity.DEBUG, f"Sched: {name} over budget {ts.overruns}x max {ts.max_us:.0f}us")
        if self.logger is None:
            return
        host = debug >= 3
        self.logger.write("PM", self.time_us(), self.loop_rate_hz, stats.long_loops if host else 0, stats.loops,
                          int(stats.max_loop_us) if host else 0, int(stats.load_pct * 10) if host else 0,
                          stats.slips, stats.overruns if host else 0)

    def _log_flush(self) -> None:
        log = self.logger
        if log is None:
            return
        was_active = log.active
        log.flush()
        if was_active and not log.active:
            self.send_text(Severity.ERROR, f"Logging stopped: {log.stopped_reason}")


_REASONS_BY_NAME = {
    "rc": ModeReason.RC_COMMAND,
    "gcs": ModeReason.GCS_COMMAND,
}


def _mode_reason(reason: ModeReason | str) -> ModeReason:
    if isinstance(reason, ModeReason):
        return reason
    return _REASONS_BY_NAME.get(str(reason).lower(), ModeReason.GCS_COMMAND)
