"""What the vehicle writes to its DataFlash log, and when (ArduCopter's Log.cpp).

PARM at boot and on every change, MSG for every STATUSTEXT, MODE, ARM and HYB
(the transition's state) on every change, ERR when a failsafe starts or
clears, EV on arming, disarming, touchdown and lift-off; GRND at the loop
rate while the rolling controller drives the motors; ATT, RCOU, CTUN, IMU
and the rolling PIDs at 25 Hz; BAT, PWR, RCIN, WENC and BARO at 10 Hz; PM
once a second. The simulator adds its own SIM message through the same
logger.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

from .enums import ModeReason, Severity
from .log_structures import VEHICLE_MESSAGES, ErrorCode, ErrorSubsystem, LogEvent
from .logger import DataFlashLogger
from .motors import OutputKind
from .pid import PidTerms
from .scheduler import PeriodStats, Task
from .transition import HybridState

if TYPE_CHECKING:
    from .vehicle import Copter


class VehicleLog:
    """The vehicle's log writers; each task method is one row of the task table."""

    def __init__(self, copter: Copter, log_dir: Path, firmware_string: str, unlogged: frozenset[str]) -> None:
        self._c = copter
        self._unlogged = unlogged
        self.logger = DataFlashLogger(log_dir, VEHICLE_MESSAGES, firmware_string)
        self.parameters()

    def tasks(self) -> list[Task]:
        """The log's rows of the task table (priorities after the control and link tasks)."""
        return [
            Task(self.fast, "log_fast", 0, 60, 25),
            Task(self.at_25hz, "log_25hz", 25, 150, 26),
            Task(self.at_10hz, "log_10hz", 10, 150, 27),
            Task(self._flush_task, "log_flush", 10, 2000, 29),
        ]

    def parameters(self) -> None:
        """Every parameter, with its default (at boot)."""
        params = self._c.params
        write = self.logger.write_parm
        for name in params.names:
            if name not in self._unlogged:
                write(0, name, float(params.values[name]), float(params.default(name)))

    def param_changed(self, name: str, value: float) -> None:
        """A PARM for a change at run time."""
        c = self._c
        if name not in self._unlogged:
            self.logger.write_parm(c.time_us(), name, float(value), float(c.params.default(name)))

    def text(self, time_us: int, text: str) -> None:
        """A MSG."""
        self.logger.write_msg(time_us, text)

    def arm_state(self, armed: bool, forced: bool, method: int) -> None:
        """An ARM: the new state, whether the checks were skipped, and how."""
        c = self._c
        checks = c.params.values["ARMING_CHECK"]
        now = c.time_us()
        self.logger.write("ARM", now, int(armed), checks, int(forced), method)
        self.logger.write("EV", now, LogEvent.ARMED if armed else LogEvent.DISARMED)

    def hybrid_state(self, state: HybridState, prev: HybridState) -> None:
        """A HYB, and EV LAND_COMPLETE or NOT_LANDED when the cage touches down or lifts off."""
        now = self._c.time_us()
        self.logger.write("HYB", now, int(state), int(prev))
        if prev is HybridState.TAKEOFF and state is HybridState.FLYING:
            self.logger.write("EV", now, LogEvent.NOT_LANDED)
        elif prev in (HybridState.FLYING, HybridState.TOUCHDOWN) and state is not HybridState.TAKEOFF \
                and state is not HybridState.FLYING:
            self.logger.write("EV", now, LogEvent.LAND_COMPLETE)

    def failsafe(self, subsystem: ErrorSubsystem, occurred: bool) -> None:
        """An ERR: a failsafe started (ECode 1) or cleared (0)."""
        code = ErrorCode.FAILSAFE_OCCURRED if occurred else ErrorCode.FAILSAFE_RESOLVED
        self.logger.write("ERR", self._c.time_us(), int(subsystem), int(code))

    def mode(self, reason: ModeReason) -> None:
        """A MODE."""
        c = self._c
        number = c.mode_number
        self.logger.write("MODE", c.time_us(), number, number, int(reason))

    def fast(self) -> None:
        """GRND at the loop rate while the rolling controller drives the motors (F1, F2 as mixed)."""
        c = self._c
        if c.motor_cmd.kind is not OutputKind.PAIRS:
            return
        o = c.rolling_ctrl.out
        m = c.mixer
        self.logger.write("GRND", c.time_us(), o.target_speed_mps, o.speed_mps,
                          math.degrees(o.target_theta_rad), math.degrees(o.theta_rad),
                          o.thrust_n, o.theta_moment_nm, m.rear_pair_n, m.front_pair_n)

    def at_25hz(self) -> None:
        """Attitude, outputs, altitude control, IMU, rolling PIDs."""
        c = self._c
        log = self.logger
        now = c.time_us()
        a = c.ahrs
        att = c.attitude
        log.write("ATT", now, math.degrees(att.target_roll_rad), math.degrees(a.roll_rad),
                  math.degrees(att.target_pitch_rad), math.degrees(a.pitch_rad),
                  math.degrees(att.target_yaw_rad) % 360.0, math.degrees(a.yaw_rad) % 360.0)
        pwm = c.hal.motors.pwm_us
        log.write("RCOU", now, pwm[0], pwm[1], pwm[2], pwm[3])
        alt = c.altitude
        ctl = c.altitude_ctrl
        total = c.mixer.max_total_thrust_n()
        log.write("CTUN", now, c.rc.throttle, c.motor_cmd.thrust_n / total, c.mixer.hover_thrust_n() / total,
                  ctl.target_alt_m, alt.alt_m, alt.baro_alt_m, ctl.target_climb_mps, alt.climb_mps)
        imu = c.hal.imu
        log.write("IMU", now, 0, imu.gyro_x, imu.gyro_y, imu.gyro_z, imu.accel_x, imu.accel_y, imu.accel_z)
        if c.motor_cmd.kind is OutputKind.PAIRS:
            limited = c.mixer.limited
            self._pid("PIDS", now, c.rolling_ctrl.speed_pid.terms, limited)
            self._pid("PIDT", now, c.rolling_ctrl.pitch_pid.terms, limited)

    def _pid(self, name: str, now: int, t: PidTerms, limited: bool) -> None:
        self.logger.write(name, now, t.target, t.actual, t.error, t.p, t.i, t.d, t.ff, 1.0, 0.0, int(limited))

    def at_10hz(self) -> None:
        """Battery, power, receiver, cage encoder, barometer."""
        c = self._c
        log = self.logger
        now = c.time_us()
        b = c.battery
        # No resistance estimate: VoltR is the measured voltage and Res 0.
        log.write("BAT", now, 0, b.voltage_v, b.voltage_v, b.current_a, b.consumed_mah, b.consumed_wh, 0.0,
                  max(0, b.remaining_pct))
        odo = c.odometry
        log.write("PWR", now, b.power_w, b.consumed_wh, odo.distance_m)
        log.write("RCIN", now, *c.rc.channels_us[:14])
        log.write("WENC", now, odo.distance_m, 100, odo.count, math.degrees(odo.cage_rate_radps), odo.speed_mps)
        baro = c.hal.baro
        log.write("BARO", now, 0, c.altitude.baro_alt_m, baro.pressure_pa, baro.temperature_c, c.altitude.climb_mps)

    def performance(self, stats: PeriodStats, host_timing: bool) -> None:
        """PM: loop rate, loops and slips; host timing only when asked (it differs run to run)."""
        c = self._c
        self.logger.write("PM", c.time_us(), c.loop_rate_hz, stats.long_loops if host_timing else 0, stats.loops,
                          int(stats.max_loop_us) if host_timing else 0,
                          int(stats.load_pct * 10) if host_timing else 0, stats.slips,
                          stats.overruns if host_timing else 0)

    def _flush_task(self) -> None:
        reason = self.flush()
        if reason:
            self._c.send_text(Severity.ERROR, f"Logging stopped: {reason}")

    def flush(self) -> str | None:
        """Write the buffer; returns the reason if logging just stopped."""
        log = self.logger
        was_active = log.active
        log.flush()
        if was_active and not log.active:
            return log.stopped_reason
        return None

    def close(self) -> None:
        """Flush and close the file."""
        self.logger.close()
