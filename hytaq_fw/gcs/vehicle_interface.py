"""What the ground-station library needs of the vehicle, as typing protocols.

`GCS(vehicle, ports)` and the message senders see the vehicle only through
`GcsVehicle`; the vehicle's telemetry view is a `GcsTelemetry`. Any object
with these members will do (mypy checks the vehicle against them where it
builds its `GCS`). Quantities are SI unless a name says otherwise; the
members the library only reads are properties, so plain attributes satisfy
them.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from hytaq_fw.enums import ModeReason
from hytaq_fw.params import ParamTable

__all__ = ["GcsTelemetry", "GcsVehicle"]

#: Six PID_TUNING fields: desired, achieved, FF, P, I, D.
PidTerms = tuple[float, float, float, float, float, float]


class GcsTelemetry(Protocol):
    """The vehicle's state as the telemetry messages report it."""

    # attitude (aviation angles) and rates
    @property
    def roll_rad(self) -> float:
        """Roll angle."""

    @property
    def pitch_rad(self) -> float:
        """Pitch angle."""

    @property
    def yaw_rad(self) -> float:
        """Yaw angle."""

    @property
    def rollspeed_radps(self) -> float:
        """Body roll rate."""

    @property
    def pitchspeed_radps(self) -> float:
        """Body pitch rate."""

    @property
    def yawspeed_radps(self) -> float:
        """Body yaw rate."""

    @property
    def heading_deg(self) -> float:
        """Heading, 0 .. 360."""

    # position and velocity
    @property
    def home(self) -> tuple[float, float, float] | None:
        """Home as (latitude deg, longitude deg, altitude MSL m), None until set."""

    @property
    def lat_deg(self) -> float:
        """Estimated latitude."""

    @property
    def lon_deg(self) -> float:
        """Estimated longitude."""

    @property
    def alt_msl_m(self) -> float:
        """Estimated altitude above mean sea level."""

    @property
    def rel_alt_m(self) -> float:
        """Estimated altitude above home."""

    @property
    def pn_m(self) -> float:
        """Local position north of home."""

    @property
    def pe_m(self) -> float:
        """Local position east of home."""

    @property
    def pd_m(self) -> float:
        """Local position down from home."""

    @property
    def vn_mps(self) -> float:
        """Velocity north."""

    @property
    def ve_mps(self) -> float:
        """Velocity east."""

    @property
    def vd_mps(self) -> float:
        """Velocity down."""

    @property
    def groundspeed_mps(self) -> float:
        """Ground speed (the cage's when rolling)."""

    @property
    def airspeed_mps(self) -> float:
        """Airspeed (no sensor: the ground speed)."""

    @property
    def climb_mps(self) -> float:
        """Climb rate."""

    @property
    def throttle_pct(self) -> int:
        """Collective thrust command as a percentage of the maximum."""

    # raw sensors
    @property
    def imu_gyro(self) -> tuple[float, float, float]:
        """Gyro rates (rad/s), body FRD."""

    @property
    def imu_accel(self) -> tuple[float, float, float]:
        """Accelerometer specific force (m/s^2), body FRD."""

    @property
    def compass_field(self) -> tuple[float, float, float]:
        """Magnetic field (gauss), body FRD."""

    @property
    def baro_pressure_pa(self) -> float:
        """Static pressure."""

    @property
    def baro_temperature_c(self) -> float:
        """Barometer temperature (degC)."""

    @property
    def gps_fix_type(self) -> int:
        """GPS_FIX_TYPE of the latest fix."""

    @property
    def gps_lat_deg(self) -> float:
        """GPS latitude."""

    @property
    def gps_lon_deg(self) -> float:
        """GPS longitude."""

    @property
    def gps_alt_msl_m(self) -> float:
        """GPS altitude above mean sea level."""

    @property
    def gps_eph_cm(self) -> int:
        """GPS horizontal dilution of precision, times 100."""

    @property
    def gps_vel_mps(self) -> float:
        """GPS ground speed."""

    @property
    def gps_cog_deg(self) -> float:
        """GPS course over ground, 0 .. 360."""

    @property
    def gps_num_sats(self) -> int:
        """Satellites in the GPS fix."""

    # power
    @property
    def battery_voltage_v(self) -> float:
        """Pack voltage."""

    @property
    def battery_current_a(self) -> float:
        """Pack current."""

    @property
    def battery_consumed_mah(self) -> float:
        """Charge drawn since boot (mAh)."""

    @property
    def battery_energy_wh(self) -> float:
        """Energy drawn since boot (Wh)."""

    @property
    def battery_remaining_pct(self) -> int:
        """Remaining charge (%), -1 when unknown."""

    # radio, outputs, the cage, controllers
    @property
    def rc_channels_us(self) -> Sequence[int]:
        """RC channel PWM (us, 0 = not received), 16 channels."""

    @property
    def rc_rssi(self) -> int:
        """Receiver signal strength, 0 .. 255 (0 without a receiver)."""

    @property
    def servo_pwm_us(self) -> Sequence[int]:
        """PWM (us) of motors 1 .. 4."""

    @property
    def wheel_distance_m(self) -> float:
        """Distance rolled on the cage since boot."""

    @property
    def pid_speed(self) -> PidTerms:
        """The rolling speed loop's PID_TUNING terms."""

    @property
    def pid_pitch(self) -> PidTerms:
        """The rolling pitch hold's PID_TUNING terms."""


class GcsVehicle(Protocol):
    """The vehicle as the ground-station library drives and reports it.

    Methods take their arguments by position only, so an implementation may
    name them as it likes.
    """

    @property
    def params(self) -> ParamTable:
        """The parameter table (the parameter protocol and the stream rates)."""

    @property
    def telemetry(self) -> GcsTelemetry:
        """What the telemetry streams report."""

    @property
    def firmware_version(self) -> tuple[int, int, int]:
        """Major, minor, patch (AUTOPILOT_VERSION)."""

    @property
    def armed(self) -> bool:
        """Whether the motors are armed."""

    @property
    def mode_number(self) -> int:
        """The current mode's number (HEARTBEAT custom_mode)."""

    @property
    def modes(self) -> dict[int, str]:
        """Every mode's number and name."""

    @property
    def system_status(self) -> int:
        """MAV_STATE for HEARTBEAT."""

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""

    @property
    def sensors_health(self) -> tuple[int, int, int]:
        """SYS_STATUS sensor bitmasks: present, enabled, healthy."""

    @property
    def load_permille(self) -> int:
        """Main-loop load in 0.1 % (SYS_STATUS load)."""

    def time_us(self) -> int:
        """Microseconds since boot, the clock every rate and timestamp uses."""

    def arm(self, force: bool, /) -> tuple[bool, str]:
        """Arm (forced: skip the checks); returns (accepted, message)."""

    def disarm(self, force: bool, /) -> tuple[bool, str]:
        """Disarm (forced: even in the air); returns (accepted, message)."""

    def set_mode(self, number: int, reason: ModeReason, /) -> tuple[bool, str]:
        """Change to mode `number`; returns (accepted, message)."""

    def rc_override(self, channels: list[int | None], now_us: int, /) -> None:
        """RC_CHANNELS_OVERRIDE: per channel a PWM, 0 to release, None to leave it."""

    def manual_control(self, x: int, y: int, z: int, r: int, now_us: int, /) -> None:
        """MANUAL_CONTROL: x pitch, y roll, r yaw in -1000 .. 1000, z throttle 0 .. 1000."""

    def gcs_heartbeat(self, now_us: int, /) -> None:
        """A ground station is alive (for the GCS failsafe)."""

    def send_banner(self) -> None:
        """Send the firmware version and frame as STATUSTEXT."""

    def request_reboot(self) -> None:
        """Ask the board to restart the firmware."""

    @property
    def log_dir(self) -> Path | None:
        """The board's DataFlash log directory, None without logs."""

    def flush_log(self) -> Path | None:
        """Flush the log being written to its file; that file, None if none is written."""


if TYPE_CHECKING:
    from hytaq_fw.vehicle import Copter

    def _copter_is_a_gcs_vehicle(copter: Copter) -> GcsVehicle:
        """Where mypy checks the firmware's vehicle against `GcsVehicle`."""
        return copter
