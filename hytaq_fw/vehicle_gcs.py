"""What the ground-station library reads of the vehicle and asks of it (ArduCopter's GCS_Mavlink.cpp).

A mixin of :class:`~hytaq_fw.vehicle.Copter`: MAV_STATE, MAV_LANDED_STATE,
the SYS_STATUS sensor bits, the mode list, RC overrides and MANUAL_CONTROL.
"""

from __future__ import annotations

from .ahrs import Ahrs
from .arming import Arming
from .failsafe import Failsafes
from .hal import Hal
from .modes import Mode
from .params import ParamTable
from .rc import NUM_CHANNELS, RcInput
from .scheduler import LoadReport
from .transition import Transition

MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_IN_AIR, MAV_LANDED_STATE_LANDING = 1, 2, 4
SENSOR_GYRO, SENSOR_ACCEL, SENSOR_MAG, SENSOR_BARO, SENSOR_GPS = 0x1, 0x2, 0x4, 0x8, 0x20
SENSOR_MOTORS, SENSOR_RC_RECEIVER, SENSOR_AHRS, SENSOR_BATTERY = 0x8000, 0x10000, 0x200000, 0x2000000
SENSOR_PREARM_CHECK = 0x10000000
SENSORS_PRESENT = (SENSOR_GYRO | SENSOR_ACCEL | SENSOR_MAG | SENSOR_BARO | SENSOR_GPS | SENSOR_MOTORS
                   | SENSOR_RC_RECEIVER | SENSOR_AHRS | SENSOR_BATTERY | SENSOR_PREARM_CHECK)


class GroundStationFacade:
    """The vehicle as the ground-station library sees it."""

    hal: Hal
    params: ParamTable
    ahrs: Ahrs
    rc: RcInput
    arming: Arming
    failsafes: Failsafes
    transition: Transition
    load_report: LoadReport
    armed: bool
    mode: Mode
    reboot_requested: bool
    _modes: dict[int, Mode]

    @property
    def modes(self) -> dict[int, str]:
        """Mode numbers and names this vehicle has."""
        return {number: mode.name for number, mode in self._modes.items()}

    @property
    def mode_number(self) -> int:
        """The current mode's number (HEARTBEAT custom_mode)."""
        return int(self.mode.number)

    @property
    def system_status(self) -> int:
        """MAV_STATE: CRITICAL under a failsafe, ACTIVE armed, STANDBY otherwise."""
        if self.failsafes.active:
            return MAV_STATE_CRITICAL
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if self.transition.on_ground:
            return MAV_LANDED_STATE_ON_GROUND
        return MAV_LANDED_STATE_LANDING if self.mode.is_landing() else MAV_LANDED_STATE_IN_AIR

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
        return int(min(1000.0, self.load_report.load_pct * 10.0))

    def gcs_heartbeat(self, now_us: int) -> None:
        """A ground station is alive (the GCS failsafe)."""
        self.failsafes.gcs_heartbeat(now_us)

    def rc_override(self, channels: list[int | None], now_us: int) -> None:
        """RC_CHANNELS_OVERRIDE: a PWM overrides, 0 releases, None leaves a channel."""
        for i, pwm in enumerate(channels[:NUM_CHANNELS]):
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
