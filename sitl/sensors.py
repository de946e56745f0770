"""Simulated sensors of the APM2.5 board and the cage encoder.

Each sensor reads the plant's truth and writes the HAL sample the firmware
sees, with its own seeded noise source, so that a seed reproduces every
reading exactly. Noise is drawn in blocks from a numpy Generator (one call
per few thousand samples) and consumed as plain floats.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.plant import PlantState

EARTH_RADIUS_M = 6378137.0
SEA_LEVEL_PRESSURE_PA = 101325.0
#: The earth's field at the default home (gauss, NED), declination 0.
EARTH_FIELD_NED_G = (0.19, 0.0, 0.52)


class NoiseSource:
    """Standard normal samples from one seeded generator, drawn in blocks."""

    BLOCK = 4096

    def __init__(self, seed: int, stream: int):
        self._rng = np.random.Generator(np.random.PCG64([seed, stream]))
        self._block: list[float] = []
        self._i = 0

    def gauss(self) -> float:
        """One N(0, 1) sample."""
        if self._i >= len(self._block):
            self._block = self._rng.standard_normal(self.BLOCK).tolist()
            self._i = 0
        x = self._block[self._i]
        self._i += 1
        return x


class Sensors:
    """Fills the HAL's samples from the plant state.

    Noise figures are typical of the APM2.5's parts (MPU-6000, MS5611,
    u-blox LEA-6, HMC5883L) and of its analog power module.
    """

    GYRO_NOISE_RADPS = 0.003
    ACCEL_NOISE_MPS2 = 0.05
    BARO_NOISE_PA = 1.0
    GPS_POS_NOISE_M = 0.3
    GPS_VEL_NOISE_MPS = 0.05
    GPS_PERIOD_US = 200_000
    COMPASS_NOISE_G = 0.002
    COMPASS_PERIOD_US = 100_000  # new compass samples at 10 Hz
    VOLT_NOISE_V = 0.01
    VOLT_STEP_V = 0.01
    CURR_NOISE_A = 0.02
    CURR_STEP_A = 0.01

    def __init__(self, hal, seed: int, home: tuple[float, float, float, float], cage_radius_m: float):
        self.hal = hal
        self.home_lat_deg, self.home_lon_deg, self.home_alt_m, _ = home
        self._cos_lat = math.cos(math.radians(self.home_lat_deg))
        self._radius_m = cage_radius_m
        self._imu = NoiseSource(seed, 1)
        self._baro = NoiseSource(seed, 2)
        self._gps = NoiseSource(seed, 3)
        self._mag = NoiseSource(seed, 4)
        self._batt = NoiseSource(seed, 5)
        biases = NoiseSource(seed, 6)
        self.gyro_bias = tuple(0.002 * biases.gauss() for _ in range(3))
        self.accel_bias = tuple(0.03 * biases.gauss() for _ in range(3))
        self._next_gps_us = 0
        self._next_compass_us = 0

    def update(self, s: PlantState, now_us: int, cpr: int) -> None:
        """Refresh every sample for the loop that starts at ``now_us``."""
        hal = self.hal
        n = self._imu.gauss
        imu = hal.imu
        gb, ab = self.gyro_bias, self.accel_bias
        imu.gyro_x = s.p_radps + gb[0] + self.GYRO_NOISE_RADPS * n()
        imu.gyro_y = s.q_radps + gb[1] + self.GYRO_NOISE_RADPS * n()
        imu.gyro_z = s.r_radps + gb[2] + self.GYRO_NOISE_RADPS * n()
        imu.accel_x = s.ax_mps2 + ab[0] + self.ACCEL_NOISE_MPS2 * n()
        imu.accel_y = s.ay_mps2 + ab[1] + self.ACCEL_NOISE_MPS2 * n()
        imu.accel_z = s.az_mps2 + ab[2] + self.ACCEL_NOISE_MPS2 * n()

        height_msl = self.home_alt_m - s.pd_m
        hal.baro.pressure_pa = SEA_LEVEL_PRESSURE_PA * (1.0 - 2.25577e-5 * height_msl) ** 5.25588 \
            + self.BARO_NOISE_PA * self._baro.gauss()

        if now_us >= self._next_compass_us:
            self._next_compass_us = now_us + self.COMPASS_PERIOD_US
            self._update_compass(s, now_us)
        self._update_battery(s)
        enc = hal.wheel_encoder
        enc.count = math.floor(s.cage_rel_angle_rad / (2.0 * math.pi) * cpr)
        enc.time_us = now_us
        if now_us >= self._next_gps_us:
            self._next_gps_us = now_us + self.GPS_PERIOD_US
            self._update_gps(s, now_us)

    def _update_compass(self, s: PlantState, now_us: int) -> None:
        # Body field = R^T * earth field, R from the plant's quaternion.
        w, x, y, z = s.qw, s.qx, s.qy, s.qz
        en, ee, ed = EARTH_FIELD_NED_G
        r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        n = self._mag.gauss
        c = self.hal.compass
        c.field_x = r00 * en + r10 * ee + r20 * ed + self.COMPASS_NOISE_G * n()
        c.field_y = r01 * en + r11 * ee + r21 * ed + self.COMPASS_NOISE_G * n()
        c.field_z = r02 * en + r12 * ee + r22 * ed + self.COMPASS_NOISE_G * n()
        c.time_us = now_us

    def _update_battery(self, s: PlantState) -> None:
        n = self._batt.gauss
        b = self.hal.battery
        volts = s.battery_voltage_v + self.VOLT_NOISE_V * n()
        amps = s.battery_current_a + self.CURR_NOISE_A * n()
        b.voltage_v = round(volts / self.VOLT_STEP_V) * self.VOLT_STEP_V
        b.current_a = max(0.0, round(amps / self.CURR_STEP_A) * self.CURR_STEP_A)

    def _update_gps(self, s: PlantState, now_us: int) -> None:
        n = self._gps.gauss
        g = self.hal.gps
        pn = s.pn_m + self.GPS_POS_NOISE_M * n()
        pe = s.pe_m + self.GPS_POS_NOISE_M * n()
        g.fix_type = 3
        g.lat_deg = self.home_lat_deg + math.degrees(pn / EARTH_RADIUS_M)
        g.lon_deg = self.home_lon_deg + math.degrees(pe / (EARTH_RADIUS_M * self._cos_lat))
        g.alt_msl_m = self.home_alt_m - s.pd_m + 2.0 * self.GPS_POS_NOISE_M * n()
        g.vn_mps = s.vn_mps + self.GPS_VEL_NOISE_MPS * n()
        g.ve_mps = s.ve_mps + self.GPS_VEL_NOISE_MPS * n()
        g.vd_mps = s.vd_mps + self.GPS_VEL_NOISE_MPS * n()
        g.num_sats = 12
        g.hdop = 0.9
        g.fix_time_us = now_us
