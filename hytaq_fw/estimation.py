"""The estimators' step: AHRS, cage odometry and altitude from one loop's HAL samples."""

from __future__ import annotations

import math

from .ahrs import Ahrs
from .constants import GRAVITY_MPS2
from .hal import Hal
from .nav import AltitudeEstimator, WheelOdometry
from .params import ParamDef, ParamType, param
from .transition import Transition

PARAMS: list[ParamDef] = [
    param("COMPASS_DEC", ParamType.REAL32, 0.0, -3.142, 3.142, "rad", "Magnetic declination"),
]


class SensorReader:
    """Feeds the HAL's samples to the estimators once per loop (the read_sensors task).

    On the ground the cage's own acceleration (from the encoder) is removed
    from the accelerometer, so that the AHRS does not take it for tilt.
    """

    def __init__(self, hal: Hal, values: dict[str, float | int], ahrs: Ahrs, odometry: WheelOdometry,
                 altitude: AltitudeEstimator, transition: Transition, loop_rate_hz: int) -> None:
        self._hal = hal
        self._values = values
        self._ahrs = ahrs
        self._odometry = odometry
        self._altitude = altitude
        self._transition = transition
        self._loop_rate_hz = loop_rate_hz
        self._dt_s = 1.0 / loop_rate_hz
        self._ahrs_started = False
        self._compass_time_us = 0

    def read(self) -> None:
        """The every-loop task."""
        hal = self._hal
        imu = hal.imu
        gyro = (imu.gyro_x, imu.gyro_y, imu.gyro_z)
        accel = (imu.accel_x, imu.accel_y, imu.accel_z)
        comp = hal.compass
        dec = self._values["COMPASS_DEC"]
        earth = (math.cos(dec), math.sin(dec), 0.0)
        ahrs = self._ahrs
        odo = self._odometry
        field: tuple[float, float, float] | None = None
        field_dt_s = 0.0
        if comp.time_us != self._compass_time_us:
            field = (comp.field_x, comp.field_y, comp.field_z)
            field_dt_s = (comp.time_us - self._compass_time_us) * 1e-6
            self._compass_time_us = comp.time_us
        if not self._ahrs_started:
            ahrs.initialise(accel, (comp.field_x, comp.field_y, comp.field_z), earth)
            self._ahrs_started = True
            field = None
        lin = (0.0, 0.0, 0.0)
        if self._transition.on_ground:
            ch, sh = math.cos(ahrs.heading_rad), math.sin(ahrs.heading_rad)
            a_fwd, a_lat = odo.accel_mps2, odo.speed_mps * ahrs.yaw_rate_world_radps
            lin = (a_fwd * ch - a_lat * sh, a_fwd * sh + a_lat * ch, 0.0)
        ahrs.update(gyro, accel, field, earth, lin, self._dt_s, field_dt_s)
        odo.update(hal.wheel_encoder, ahrs.rate_y)
        alt = self._altitude
        if not alt.calibrated:
            alt.calibrate(hal.baro, self._loop_rate_hz)
            return
        r = ahrs.r
        accel_down = r[6] * accel[0] + r[7] * accel[1] + r[8] * accel[2] + GRAVITY_MPS2
        alt.update(hal.baro, -accel_down, self._dt_s)
