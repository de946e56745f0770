"""Attitude and heading estimate: a quaternion complementary filter.

The gyro is integrated as a quaternion (no Euler angles inside, so the
estimate is valid at and through +/-90 deg of pitch, where the vehicle
rolls); the accelerometer pulls the estimate towards gravity and the
compass towards magnetic north, both weakly, and an integral term learns
the gyro bias. Known linear accelerations (the rolling cage's, from the
encoder) are removed from the accelerometer before it is used.

Frames: body FRD, world NED; the quaternion maps body to world.
"""

from __future__ import annotations

import math

from .constants import GRAVITY_MPS2
from .params import ParamType, param

PARAMS = [
    param("AHRS_RP_P", ParamType.REAL32, 0.4, 0.05, 2.0, "1/s",
          "Accelerometer (gravity) correction gain of roll and pitch"),
    param("AHRS_YAW_P", ParamType.REAL32, 0.3, 0.05, 2.0, "1/s",
          "Compass correction gain of yaw"),
    param("AHRS_GYRO_I", ParamType.REAL32, 0.01, 0.0, 0.5, "1/s^2",
          "Gyro bias learning gain"),
]

_MAX_BIAS_RADPS = math.radians(5.0)


class Ahrs:
    """Attitude estimator fed with IMU and compass samples each loop."""

    def __init__(self, values: dict[str, float | int]):
        self._values = values
        self.qw, self.qx, self.qy, self.qz = 1.0, 0.0, 0.0, 0.0
        self.bias_x = self.bias_y = self.bias_z = 0.0
        # Rotation matrix rows (body -> NED), refreshed after every update.
        self.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        self.roll_rad = self.pitch_rad = self.yaw_rad = 0.0
        self.theta_rad = 0.0
        self.heading_rad = 0.0
        self.rate_x = self.rate_y = self.rate_z = 0.0
        self.initialised = False
        self.time_since_init_s = 0.0
        self.accel_error_rad = 0.0
        self.healthy = False

    def initialise(self, accel: tuple[float, float, float], field: tuple[float, float, float],
                   earth_field_ned: tuple[float, float, float]) -> None:
        """Level from the accelerometer, heading from the compass (at rest)."""
        ax, ay, az = accel
        roll = math.atan2(-ay, -az)
        pitch = math.atan2(ax, math.hypot(ay, az))
        self._set_euler(roll, pitch, 0.0)
        yaw = self._field_heading_error(field, earth_field_ned)
        self._set_euler(roll, pitch, yaw)
        self.initialised = True
        self.time_since_init_s = 0.0

    def _set_euler(self, roll: float, pitch: float, yaw: float) -> None:
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        self.qw = cr * cp * cy + sr * sp * sy
        self.qx = sr * cp * cy - cr * sp * sy
        self.qy = cr * sp * cy + sr * cp * sy
        self.qz = cr * cp * sy - sr * sp * cy
        self._refresh()

    def _field_heading_error(self, field: tuple[float, float, float],
                             earth_field_ned: tuple[float, float, float]) -> float:
        """Angle (rad, about world down) that takes the measured field to the earth's."""
        r = self.r
        fx, fy, fz = field
        wn = r[0] * fx + r[1] * fy + r[2] * fz
        we = r[3] * fx + r[4] * fy + r[5] * fz
        en, ee, _ = earth_field_ned
        return math.atan2(wn * ee - we * en, wn * en + we * ee)

    def update(self, gyro: tuple[float, float, float], accel: tuple[float, float, float],
               field: tuple[float, float, float] | None, earth_field_ned: tuple[float, float, float],
               linear_accel_ned: tuple[float, float, float], dt_s: float, field_dt_s: float = 0.0) -> None:
        """One filter step.

        Parameters
        ----------
        gyro: body rates (rad/s). accel: specific force (m/s^2), body.
        field: a new compass sample (any unit), or None between samples.
        earth_field_ned: the expected field in NED (same unit).
        linear_accel_ned: known acceleration of the vehicle (m/s^2, NED),
            removed from the accelerometer before the gravity correction.
        field_dt_s: time since the previous compass sample: its yaw
            correction covers that whole interval (as DCM does at the
            compass rate).
        """
        v = self._values
        r = self.r
        gx, gy, gz = gyro
        ax, ay, az = accel
        # Expected specific force in body: R^T (a_lin - g), g = (0, 0, G).
        lx, ly, lz = linear_accel_ned
        lz -= GRAVITY_MPS2
        ex_b = r[0] * lx + r[3] * ly + r[6] * lz
        ey_b = r[1] * lx + r[4] * ly + r[7] * lz
        ez_b = r[2] * lx + r[5] * ly + r[8] * lz
        cx = cy = cz = 0.0
        norm_m = math.sqrt(ax * ax + ay * ay + az * az)
        norm_e = math.sqrt(ex_b * ex_b + ey_b * ey_b + ez_b * ez_b)
        if norm_m > 1e-3 and norm_e > 1e-3 and 0.5 < norm_m / GRAVITY_MPS2 < 1.5:
            inv = 1.0 / (norm_m * norm_e)
            # Rotation taking the expected direction to the measured one.
            ex = (ey_b * az - ez_b * ay) * inv
            ey = (ez_b * ax - ex_b * az) * inv
            ez = (ex_b * ay - ey_b * ax) * inv
            self.accel_error_rad = math.asin(min(1.0, math.sqrt(ex * ex + ey * ey + ez * ez)))
            kp = v["AHRS_RP_P"]
            cx, cy, cz = -kp * ex, -kp * ey, -kp * ez
            ki = v["AHRS_GYRO_I"] * dt_s
            self.bias_x = _clamp(self.bias_x + ki * ex, _MAX_BIAS_RADPS)
            self.bias_y = _clamp(self.bias_y + ki * ey, _MAX_BIAS_RADPS)
        if field is not None:
            err = self._field_heading_error(field, earth_field_ned) * (max(field_dt_s, dt_s) / dt_s)
            k = v["AHRS_YAW_P"] * err
            # A rotation about world down, expressed in body axes.
            cx += k * r[6]
            cy += k * r[7]
            cz += k * r[8]
            kb = v["AHRS_GYRO_I"] * dt_s * err
            self.bias_x = _clamp(self.bias_x - kb * r[6], _MAX_BIAS_RADPS)
            self.bias_y = _clamp(self.bias_y - kb * r[7], _MAX_BIAS_RADPS)
            self.bias_z = _clamp(self.bias_z - kb * r[8], _MAX_BIAS_RADPS)
        wx = gx - self.bias_x
        wy = gy - self.bias_y
        wz = gz - self.bias_z
        self.rate_x, self.rate_y, self.rate_z = wx, wy, wz
        wx += cx
        wy += cy
        wz += cz
        h = 0.5 * dt_s
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        nw = qw + h * (-qx * wx - qy * wy - qz * wz)
        nx = qx + h * (qw * wx + qy * wz - qz * wy)
        ny = qy + h * (qw * wy - qx * wz + qz * wx)
        nz = qz + h * (qw * wz + qx * wy - qy * wx)
        inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        self.qw, self.qx, self.qy, self.qz = nw * inv, nx * inv, ny * inv, nz * inv
        self._refresh()
        self.time_since_init_s += dt_s
        self.healthy = self.initialised and self.time_since_init_s > 1.0 and self.accel_error_rad < 0.3

    def _refresh(self) -> None:
        """Rotation matrix, reporting Euler angles, and the rolling angles."""
        w, x, y, z = self.qw, self.qx, self.qy, self.qz
        r = self.r
        r[0] = 1 - 2 * (y * y + z * z)
        r[1] = 2 * (x * y - w * z)
        r[2] = 2 * (x * z + w * y)
        r[3] = 2 * (x * y + w * z)
        r[4] = 1 - 2 * (x * x + z * z)
        r[5] = 2 * (y * z - w * x)
        r[6] = 2 * (x * z - w * y)
        r[7] = 2 * (y * z + w * x)
        r[8] = 1 - 2 * (x * x + y * y)
        self.roll_rad = math.atan2(r[7], r[8])
        self.pitch_rad = math.asin(max(-1.0, min(1.0, -r[6])))
        self.yaw_rad = math.atan2(r[3], r[0])
        # Heading from the hinge axis (body y, horizontal on the ground): valid
        # at any pitch, unlike the Euler yaw at +/-90 deg.
        self.heading_rad = math.atan2(-r[1], r[4])
        ch, sh = math.cos(self.heading_rad), math.sin(self.heading_rad)
        self.theta_rad = math.atan2(r[6], r[0] * ch + r[3] * sh)

    @property
    def yaw_rate_world_radps(self) -> float:
        """Rotation rate about world down (rad/s): the turn rate, at any pitch."""
        r = self.r
        return r[6] * self.rate_x + r[7] * self.rate_y + r[8] * self.rate_z

    @property
    def theta_rate_radps(self) -> float:
        """Rate of the paper's pitch theta (rad/s): minus the body y rate."""
        return -self.rate_y


def _clamp(value: float, limit: float) -> float:
    return limit if value > limit else -limit if value < -limit else value
