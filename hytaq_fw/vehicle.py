"""The vehicle: HyTAQ's firmware, in the shape of ArduCopter's Copter class.

A wiring class: it owns the parameter table, the estimators, the
controllers, the flight <-> rolling transition, the modes, the arming and
failsafe logic, the ground-station link and the log, and runs them from one
task table at SCHED_LOOP_RATE. Each loop the mode sets a motor command and
one ``motors_output`` step mixes it to the HAL (`hal.py`), the only way to
the world.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from pathlib import Path

from . import (
    ahrs,
    altitude_control,
    arming,
    attitude_control,
    battery,
    estimation,
    failsafe,
    modes,
    motors,
    nav,
    radio_record,
    rc,
    rolling_control,
    scheduler,
)
from .arming import ArmingMethod
from .enums import ModeReason, Severity
from .gcs import GCS, gcs_param_defs
from .gcs.signing import KEY_FILE, SigningStore
from .hal import Hal
from .land_detector import LandDetector
from .log_structures import ErrorSubsystem
from .logger import DataFlashLogger
from .modes import ALL_MODES, Mode, ModeNumber
from .modes.switch import ModeSwitch
from .param_checks import ParamCheck
from .params import ParamDef, ParamStore, ParamTable
from .scheduler import LoadReport, Scheduler, Task
from .telemetry import Telemetry
from .transition import Domain, HybridState, Transition, describe
from .vehicle_gcs import GroundStationFacade
from .vehicle_log import VehicleLog

FIRMWARE_NAME = "HyTAQ"
FIRMWARE_VERSION = (0, 1, 0)
FRAME_NAME = "QUAD/X caged hybrid (HyTAQ)"
MAX_GCS_CHANNELS = 4
_LEVELLING_SUFFIX = ": stopping and levelling first"


def all_param_defs(board_defs: Iterable[ParamDef] = ()) -> list[ParamDef]:
    """Every parameter of the firmware, plus the board's (the simulator's SIM_*)."""
    return [
        *scheduler.PARAMS, *modes.PARAMS, *estimation.PARAMS, *radio_record.PARAMS, *arming.PARAMS, *failsafe.PARAMS,
        *ahrs.PARAMS, *nav.PARAMS, *battery.PARAMS, *rc.PARAMS, *motors.PARAMS,
        *attitude_control.PARAMS, *altitude_control.PARAMS, *rolling_control.PARAMS,
        *gcs_param_defs(MAX_GCS_CHANNELS), *board_defs,
    ]


def all_param_checks() -> list[ParamCheck]:
    """Every rule between parameters, from their owners; FLTMODEn against the modes this vehicle has."""
    return [*motors.CHECKS, *rc.CHECKS, *battery.CHECKS,
            *rc.mode_checks(cls.number for cls in ALL_MODES)]


class Copter(GroundStationFacade):
    """The firmware. Call :meth:`update` once per main loop, after the HAL's samples are fresh.

    ``hal`` is the board, ``board_param_defs`` the parameters it adds (SIM_* in
    simulation); ``defaults_files`` (``.parm``/``.param``) apply over the declared
    defaults in order, after ``default_overrides`` (``SYSID_THISMAV`` per
    instance, say); ``unlogged_params`` are kept out of the log (wall-clock
    pacing, which must not make two runs' logs differ).
    """

    firmware_name = FIRMWARE_NAME
    firmware_version = FIRMWARE_VERSION

    def __init__(self, hal: Hal, board_param_defs: Iterable[ParamDef] = (),
                 defaults_files: Iterable[Path] = (), default_overrides: dict[str, float] | None = None,
                 unlogged_params: Iterable[str] = ()) -> None:
        self.hal = hal
        self.params = ParamTable(all_param_defs(board_param_defs))
        self.params.add_checks(all_param_checks())
        boot_warnings: list[str] = []
        for name, value in (default_overrides or {}).items():
            self.params.set_default(name, value)
        for path in defaults_files:
            boot_warnings += self.params.load_defaults(path)
        signing_store = SigningStore(Path(hal.state_dir) / KEY_FILE)
        signing_store.read_at_boot()  # before the parameter store takes its reserve descriptor
        self.param_store = ParamStore(self.params, Path(hal.state_dir) / "eeprom.parm")
        boot_warnings += self.param_store.load()
        v = self.params.values
        self.loop_rate_hz = int(v["SCHED_LOOP_RATE"])
        self.dt_s = 1.0 / self.loop_rate_hz

        self.ahrs = ahrs.Ahrs(v)
        self.altitude = nav.AltitudeEstimator(v)
        self.odometry = nav.WheelOdometry(v)
        self.position = nav.Position()
        self.battery = battery.BatteryMonitor(v)
        self.rc = rc.RcInput(v)
        self.mixer = motors.Mixer(v)
        self.motor_cmd = motors.MotorCommand()
        self.attitude = attitude_control.AttitudeController(v, self.ahrs)
        self.altitude_ctrl = altitude_control.AltitudeController(v)
        self.rolling_ctrl = rolling_control.RollingController(v)
        self.transition = Transition(lambda: self.odometry.speed_mps, lambda: self.ahrs.theta_rad,
                                     self._on_transition)
        self.land_detector = LandDetector(self.transition)
        self.arming = arming.Arming(self)
        self.failsafes = failsafe.Failsafes(self)
        self._modes: dict[int, Mode] = {cls.number: cls(self) for cls in ALL_MODES}
        self.mode: Mode = self._modes[ModeNumber.STABILIZE]

        self.armed = False
        self.reboot_requested = False
        self.messages: deque[tuple[int, int, str]] = deque(maxlen=200)
        self._entering_mode = False
        self._mode_text_suffix = ""
        self.mode_switch = ModeSwitch(self.rc, v, self.set_mode)
        self.sensors = estimation.SensorReader(hal, v, self.ahrs, self.odometry, self.altitude, self.transition,
                                    self.loop_rate_hz)

        self.telemetry = Telemetry(self)
        self.radio = radio_record.RadioRecord(self)
        self.gcs = GCS(self, hal.gcs_ports[:MAX_GCS_CHANNELS], Path(hal.state_dir), signing_store)
        self._log = None if hal.log_dir is None else VehicleLog(
            self, Path(hal.log_dir), f"{FIRMWARE_NAME} Copter {self.version_string}", frozenset(unlogged_params))
        self.params.add_listener(self._on_param_change)
        self.scheduler = Scheduler(self._task_table(), self.loop_rate_hz, measure_host_time=v["SCHED_DEBUG"] > 0)
        self.load_report = LoadReport(self.scheduler, v, self.time_us, self.send_text,
                                      None if self._log is None else self._log.performance)
        self.send_banner()
        for warning in boot_warnings:
            self.send_text(Severity.WARNING, warning)
        if self.logger is not None and self.logger.stopped_reason:
            self.send_text(Severity.ERROR, f"Logging stopped: {self.logger.stopped_reason}")
        if self._log is not None:
            self._log.mode(ModeReason.INITIALISED)

    def send_banner(self) -> None:
        """The firmware version and frame, as STATUSTEXT (at boot and on a parameter download)."""
        for text in (f"{FIRMWARE_NAME} {self.version_string}", f"Frame: {FRAME_NAME}"):
            self.send_text(Severity.INFO, text)

    version_string = "V" + ".".join(map(str, FIRMWARE_VERSION))  # V0.1.0

    @property
    def logger(self) -> DataFlashLogger | None:
        """The DataFlash logger, or None without a log (the board may add its own messages)."""
        return None if self._log is None else self._log.logger

    @property
    def log_dir(self) -> Path | None:
        """The board's DataFlash log directory (the log download's)."""
        return None if self.hal.log_dir is None else Path(self.hal.log_dir)

    def flush_log(self) -> Path | None:
        """Flush the log being written; its file, None when none is being written."""
        logger = self.logger
        if logger is None or not logger.active:
            return None
        logger.flush()
        return logger.path if logger.active else None

    # ------------------------------------------------------------------ tasks
    def _task_table(self) -> list[Task]:
        """Every periodic task, once: function, name, rate (Hz, 0 = every loop), budget (us), priority."""
        return [
            *([] if self._log is None else self._log.tasks()),
            Task(self.sensors.read, "read_sensors", 0, 120, 0),
            Task(self._rc_update, "rc_update", 0, 40, 1),
            Task(self._run_mode, "run_mode", 0, 150, 2),
            Task(self._motors_output, "motors_output", 0, 30, 2),
            Task(self._update_land_detector, "land_detector", 0, 20, 3),
            Task(self.arming.stick_check, "arm_stick_check", 10, 20, 10),
            Task(self.failsafes.check, "failsafe_check", 10, 40, 11),
            Task(self.failsafes.battery_update, "battery_update", 10, 40, 12),
            Task(lambda: self.position.update(self.hal.gps), "gps_update", 10, 30, 13),
            Task(self.gcs.update, "gcs_update", 50, 1500, 20),
            Task(self.radio.send, "radio_record", 0, 100, 21),
            Task(lambda: self.load_report.run(), "scheduler_report", 1, 100, 28),
            Task(self._param_store_poll, "param_store", 2, 500, 30),
        ]

    def update(self) -> None:
        """One main-loop iteration."""
        self.scheduler.tick(self.hal.clock.micros())

    def time_us(self) -> int:
        """Microseconds since boot (simulated time in SITL)."""
        return self.hal.clock.micros()

    def _param_store_poll(self) -> None:
        notice = self.param_store.poll(self.time_us() * 1e-6)
        if notice is not None:
            self.send_text(*notice)

    def _rc_update(self) -> None:
        """Receiver and overrides; the mode switch acts when it moves to another band."""
        self.rc.update(self.hal.rc, self.time_us())
        if self.rc.has_valid_input and not self.failsafes.rc:
            self.mode_switch.update()

    def _run_mode(self) -> None:
        """The transition's timers, then the mode: it sets this loop's motor command."""
        self.transition.update(self.dt_s)
        self.mode.run(self.dt_s)

    def _motors_output(self) -> None:
        """The one motor-output step: mix this loop's command and write the HAL."""
        self.hal.motors.pwm_us[:] = self.mixer.output_command(self.motor_cmd)

    def _update_land_detector(self) -> None:
        self.land_detector.update(self.armed, self.motor_cmd.thrust_n, self.mixer.hover_thrust_n(),
                                  self.altitude.climb_mps, self.dt_s)
        self.arming.auto_disarm(self.dt_s)

    # ------------------------------------------------------------------ modes
    def set_mode(self, number: int, reason: ModeReason | str = ModeReason.GCS_COMMAND) -> tuple[bool, str]:
        """Change mode; returns (accepted, message). A text reason is a ground station's."""
        if not isinstance(reason, ModeReason):
            reason = ModeReason.GCS_COMMAND
        mode = self._modes.get(int(number))
        refusal = ""
        if mode is None:
            refusal = f"No such mode {int(number)}"
        elif mode.requires_position() and self.hal.gps.fix_type < 3:
            refusal = f"Mode {mode.name} requires position"
        if mode is None or refusal:
            self.send_text(Severity.WARNING, refusal)
            return False, refusal
        if mode is self.mode:
            return True, f"Mode {mode.name}"
        self.mode.exit()
        self.mode = mode
        self._entering_mode, self._mode_text_suffix = True, ""
        mode.enter()
        self._entering_mode = False
        if self.transition.state is HybridState.LEVELLING and mode.domain is Domain.FLIGHT:
            self._mode_text_suffix = _LEVELLING_SUFFIX
        text = f"Mode {mode.name}{self._mode_text_suffix}"
        self.send_text(Severity.INFO, text)
        if self._log is not None:
            self._log.mode(reason)
        return True, text

    def _on_transition(self, state: HybridState, prev: HybridState) -> None:
        """Each change of the transition's state: HYB, controllers restarted, one STATUSTEXT."""
        if self._log is not None:
            self._log.hybrid_state(state, prev)
        if prev is HybridState.LEVELLING and state is HybridState.ON_GROUND:
            self.attitude.reset()
            self.altitude_ctrl.reset(self.altitude.alt_m)
        if self._entering_mode and state is HybridState.LEVELLING:
            self._mode_text_suffix = _LEVELLING_SUFFIX  # the mode change's text says it
        else:
            self.send_text(Severity.INFO, f"{self.mode.name}: {describe(prev, state)}")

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
        self.transition.armed()
        self.attitude.reset()
        self.altitude_ctrl.reset(self.altitude.alt_m)
        self.rolling_ctrl.reset(self.odometry.speed_mps, self.ahrs.theta_rad)
        self.position.set_home_here(self.hal.gps)

    def on_disarm(self, forced: bool, method: int) -> None:
        """Motors stop at once (not at the next loop); the body sags back to level inside the cage."""
        if self._log is not None:
            self._log.arm_state(False, forced, method)
        self.armed = False
        self.transition.disarmed()
        self.motor_cmd.off()
        self._motors_output()

    def log_failsafe(self, subsystem: ErrorSubsystem, occurred: bool) -> None:
        """ERR for a failsafe that started or cleared."""
        if self._log is not None:
            self._log.failsafe(subsystem, occurred)

    def send_text(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every ground station, and a MSG in the log."""
        now = self.time_us()
        self.messages.append((now, int(severity), text))
        self.gcs.send_text(int(severity), text)
        if self._log is not None:
            self._log.text(now, text)

    def _on_param_change(self, name: str, value: float) -> None:
        if self.params.definition(name).reboot_required:
            self.send_text(Severity.INFO, f"{name} takes effect after a reboot")
        if self._log is not None:
            self._log.param_changed(name, value)

    def shutdown(self) -> None:
        """Save the parameters and close the log (exit, reboot)."""
        self.param_store.close()
        self.gcs.close()
        if self._log is not None:
            self._log.close()
