"""Navigation estimates: altitude, ground speed from the cage, position.

- Altitude above the boot point: barometric altitude blended with the
  accelerometer (a second-order complementary filter, as ArduPilot's
  inertial navigation does, so climb rate is smooth and barely lags).
- Rolling speed: the cage encoder measures the cage's angle relative to the
  body; adding the body's pitch rotation (from the gyro) gives the cage's
  rotation over the ground, and times the radius the speed (no slip).
- Horizontal position and velocity: the GPS, relative to home.
"""

from __future__ import annotations

import math

from .hal import BaroSample, GpsSample, WheelEncoderSample
from .params import ParamType, param

PARAMS = [
    param("WENC_CPR", ParamType.INT16, 1024, 1, 32767, "counts", "Encoder counts per cage revolution"),
    param("WENC_RADIUS", ParamType.REAL32, 0.162, 0.01, 1.0, "m", "Cage radius"),
    param("WENC_SPD_FLT", ParamType.REAL32, 8.0, 0.5, 50.0, "Hz", "Low-pass filter of the encoder speed"),
    param("INAV_ALT_TC", ParamType.REAL32, 1.0, 0.2, 10.0, "s", "Time constant of the barometer/accelerometer altitude blend"),
]

EARTH_RADIUS_M = 6378137.0


def pressure_altitude_m(pressure_pa: float, ground_pressure_pa: float, ground_temp_c: float) -> float:
    """Altitude above the point where ``ground_pressure_pa`` was read (m)."""
    scale = (ground_temp_c + 273.15) / 0.0065
    return scale * (1.0 - float((pressure_pa / ground_pressure_pa) ** 0.190263))


class AltitudeEstimator:
    """Height above the boot point (m, up) and climb rate (m/s, up)."""

    def __init__(self, values: dict[str, float | int]):
        self._values = values
        self.ground_pressure_pa = 0.0
        self.ground_temp_c = 15.0
        self._calib_sum = 0.0
        self._calib_n = 0
        self.alt_m = 0.0
        self.climb_mps = 0.0
        self.baro_alt_m = 0.0

    @property
    def calibrated(self) -> bool:
        """True once the ground pressure has been averaged."""
        return self.ground_pressure_pa > 0.0

    def calibrate(self, baro: BaroSample, samples_needed: int) -> None:
        """Average the pressure at rest to define altitude zero."""
        self._calib_sum += baro.pressure_pa
        self._calib_n += 1
        self.ground_temp_c = baro.temperature_c
        if self._calib_n >= samples_needed:
            self.ground_pressure_pa = self._calib_sum / self._calib_n

    def update(self, baro: BaroSample, accel_up_mps2: float, dt_s: float) -> None:
        """Predict with the vertical acceleration (m/s^2, up, gravity removed); correct with the baro."""
        self.baro_alt_m = pressure_altitude_m(baro.pressure_pa, self.ground_pressure_pa, self.ground_temp_c)
        omega = 1.0 / self._values["INAV_ALT_TC"]
        err = self.baro_alt_m - self.alt_m
        self.alt_m += (self.climb_mps + 2.0 * omega * err) * dt_s
        self.climb_mps += (accel_up_mps2 + omega * omega * err) * dt_s


class WheelOdometry:
    """Rolling speed (m/s, forward) and distance (m) from the cage encoder."""

    def __init__(self, values: dict[str, float | int]):
        self._values = values
        self._last_count: int | None = None
        self._last_time_us = 0
        self.speed_mps = 0.0
        self.cage_rate_radps = 0.0
        self.distance_m = 0.0
        self.accel_mps2 = 0.0
        self.count = 0

    def update(self, enc: WheelEncoderSample, body_rate_y_radps: float) -> None:
        """New encoder sample plus the gyro's body y rate."""
        self.count = enc.count
        if self._last_count is None or enc.time_us <= self._last_time_us:
            self._last_count, self._last_time_us = enc.count, enc.time_us
            return
        v = self._values
        dt_s = (enc.time_us - self._last_time_us) * 1e-6
        rad_per_count = 2.0 * math.pi / v["WENC_CPR"]
        rel_rate = (enc.count - self._last_count) * rad_per_count / dt_s
        # The cage turns over the ground at rel_rate + theta_dot, theta_dot = -q.
        self.cage_rate_radps = rel_rate - body_rate_y_radps
        raw = v["WENC_RADIUS"] * self.cage_rate_radps
        rc = 1.0 / (2.0 * math.pi * v["WENC_SPD_FLT"])
        alpha = dt_s / (dt_s + rc)
        previous = self.speed_mps
        self.speed_mps += alpha * (raw - self.speed_mps)
        self.accel_mps2 += alpha * ((self.speed_mps - previous) / dt_s - self.accel_mps2)
        self.distance_m += raw * dt_s
        self._last_count, self._last_time_us = enc.count, enc.time_us


class Position:
    """Home and the GPS position relative to it (NED, m)."""

    def __init__(self) -> None:
        self.home: tuple[float, float, float] | None = None
        self.lat_deg = self.lon_deg = self.alt_msl_m = 0.0
        self.pn_m = self.pe_m = 0.0
        self.vn_mps = self.ve_mps = self.vd_mps = 0.0
        self._fix_time_us = -1

    def set_home_here(self, gps: GpsSample) -> None:
        """Home where the GPS says the vehicle is (at arming), when it has a 3D fix."""
        if gps.fix_type >= 3:
            self.set_home(gps.lat_deg, gps.lon_deg, gps.alt_msl_m)

    def set_home(self, lat_deg: float, lon_deg: float, alt_msl_m: float) -> None:
        """Home, the origin of local positions."""
        self.home = (lat_deg, lon_deg, alt_msl_m)

    def update(self, gps: GpsSample) -> bool:
        """Take a new fix, if any; returns whether there was one."""
        if gps.fix_time_us == self._fix_time_us or gps.fix_type < 3:
            return False
        self._fix_time_us = gps.fix_time_us
        self.lat_deg, self.lon_deg, self.alt_msl_m = gps.lat_deg, gps.lon_deg, gps.alt_msl_m
        self.vn_mps, self.ve_mps, self.vd_mps = gps.vn_mps, gps.ve_mps, gps.vd_mps
        if self.home is None:
            self.home = (gps.lat_deg, gps.lon_deg, gps.alt_msl_m)
        lat0, lon0, _ = self.home
        self.pn_m = math.radians(gps.lat_deg - lat0) * EARTH_RADIUS_M
        self.pe_m = math.radians(gps.lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        return True
