"""A read-only view of the vehicle for the ground-station link (SI units).

Each attribute is computed when read, so telemetry costs nothing until a
stream sends it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .vehicle import Copter


class Telemetry:
    """What MAVLink messages report, from the estimators and outputs."""

    def __init__(self, copter: Copter) -> None:
        self._c = copter

    # attitude (aviation angles; rolling at 90 deg shows pitch -pi/2)
    @property
    def roll_rad(self) -> float:
        return self._c.ahrs.roll_rad

    @property
    def pitch_rad(self) -> float:
        return self._c.ahrs.pitch_rad

    @property
    def yaw_rad(self) -> float:
        a = self._c.ahrs
        # At steep pitch the Euler yaw is ill-defined: report the hinge heading.
        return a.heading_rad if abs(a.pitch_rad) > math.radians(60.0) else a.yaw_rad

    @property
    def rollspeed_radps(self) -> float:
        return self._c.ahrs.rate_x

    @property
    def pitchspeed_radps(self) -> float:
        return self._c.ahrs.rate_y

    @property
    def yawspeed_radps(self) -> float:
        return self._c.ahrs.rate_z

    # position
    @property
    def lat_deg(self) -> float:
        return self._c.position.lat_deg

    @property
    def lon_deg(self) -> float:
        return self._c.position.lon_deg

    @property
    def home(self) -> tuple[float, float, float] | None:
        return self._c.position.home

    @property
    def rel_alt_m(self) -> float:
        return self._c.altitude.alt_m

    @property
    def alt_msl_m(self) -> float:
        home = self._c.position.home
        base = home[2] if home else self._c.position.alt_msl_m
        return base + self._c.altitude.alt_m

    @property
    def pn_m(self) -> float:
        return self._c.position.pn_m

    @property
    def pe_m(self) -> float:
        return self._c.position.pe_m

    @property
    def pd_m(self) -> float:
        return -self._c.altitude.alt_m

    @property
    def vn_mps(self) -> float:
        return self._c.position.vn_mps

    @property
    def ve_mps(self) -> float:
        return self._c.position.ve_mps

    @property
    def vd_mps(self) -> float:
        return -self._c.altitude.climb_mps

    @property
    def heading_deg(self) -> float:
        return math.degrees(self.yaw_rad) % 360.0

    @property
    def groundspeed_mps(self) -> float:
        c = self._c
        if c.transition.on_ground:
            return abs(c.odometry.speed_mps)
        return math.hypot(c.position.vn_mps, c.position.ve_mps)

    @property
    def airspeed_mps(self) -> float:
        return self.groundspeed_mps

    @property
    def climb_mps(self) -> float:
        return self._c.altitude.climb_mps

    @property
    def throttle_pct(self) -> int:
        c = self._c
        return int(round(100.0 * min(1.0, c.motor_cmd.thrust_n / c.mixer.max_total_thrust_n())))

    # sensors
    @property
    def gps_fix_type(self) -> int:
        return self._c.hal.gps.fix_type

    @property
    def gps_lat_deg(self) -> float:
        return self._c.hal.gps.lat_deg

    @property
    def gps_lon_deg(self) -> float:
        return self._c.hal.gps.lon_deg

    @property
    def gps_alt_msl_m(self) -> float:
        return self._c.hal.gps.alt_msl_m

    @property
    def gps_vel_mps(self) -> float:
        g = self._c.hal.gps
        return math.hypot(g.vn_mps, g.ve_mps)

    @property
    def gps_cog_deg(self) -> float:
        g = self._c.hal.gps
        return math.degrees(math.atan2(g.ve_mps, g.vn_mps)) % 360.0

    @property
    def gps_num_sats(self) -> int:
        return self._c.hal.gps.num_sats

    @property
    def gps_eph_cm(self) -> int:
        return int(self._c.hal.gps.hdop * 100)

    @property
    def imu_gyro(self) -> tuple[float, float, float]:
        i = self._c.hal.imu
        return i.gyro_x, i.gyro_y, i.gyro_z

    @property
    def imu_accel(self) -> tuple[float, float, float]:
        i = self._c.hal.imu
        return i.accel_x, i.accel_y, i.accel_z

    @property
    def compass_field(self) -> tuple[float, float, float]:
        m = self._c.hal.compass
        return m.field_x, m.field_y, m.field_z

    @property
    def baro_pressure_pa(self) -> float:
        return self._c.hal.baro.pressure_pa

    @property
    def baro_temperature_c(self) -> float:
        return self._c.hal.baro.temperature_c

    # power
    @property
    def battery_voltage_v(self) -> float:
        return self._c.battery.voltage_v

    @property
    def battery_current_a(self) -> float:
        return self._c.battery.current_a

    @property
    def battery_consumed_mah(self) -> float:
        return self._c.battery.consumed_mah

    @property
    def battery_energy_wh(self) -> float:
        return self._c.battery.consumed_wh

    @property
    def battery_remaining_pct(self) -> int:
        return self._c.battery.remaining_pct

    # rc and outputs
    @property
    def rc_channels_us(self) -> list[int]:
        return self._c.rc.channels_us

    @property
    def rc_rssi(self) -> int:
        return self._c.hal.rc.rssi if self._c.rc.receiver_ok else 0

    @property
    def servo_pwm_us(self) -> list[int]:
        return self._c.hal.motors.pwm_us

    # the cage
    @property
    def wheel_distance_m(self) -> float:
        return self._c.odometry.distance_m

    @property
    def pid_speed(self) -> tuple[float, float, float, float, float, float]:
        t = self._c.rolling_ctrl.speed_pid.terms
        return t.target, t.actual, self._c.rolling_ctrl.out.thrust_n - t.p - t.i - t.d, t.p, t.i, t.d

    @property
    def pid_pitch(self) -> tuple[float, float, float, float, float, float]:
        c = self._c
        t = c.rolling_ctrl.pitch_pid.terms
        # Pitch in degrees (the paper's theta), moments in N·m.
        return (math.degrees(t.target), math.degrees(t.actual), c.rolling_ctrl.hold_moment_nm(t.actual),
                t.p, t.i, t.d)
