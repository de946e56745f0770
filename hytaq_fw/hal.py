"""Hardware abstraction: the firmware's only view of the world.

The real firmware sees the APM2.5 board through drivers; this one sees plain
sample objects that a board implementation (the simulator, for instance)
refreshes before each scheduler tick, and a few output objects it writes.
Frames: body FRD, world NED. Units: SI unless a name says otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol


@dataclass(slots=True)
class ImuSample:
    """Gyro (rad/s) and accelerometer specific force (m/s^2), body FRD."""

    gyro_x: float = 0.0
    gyro_y: float = 0.0
    gyro_z: float = 0.0
    accel_x: float = 0.0
    accel_y: float = 0.0
    accel_z: float = -9.81
    temperature_c: float = 25.0


@dataclass(slots=True)
class BaroSample:
    """Static pressure (Pa) and temperature (degC); updated at the loop rate."""

    pressure_pa: float = 101325.0
    temperature_c: float = 25.0


@dataclass(slots=True)
class GpsSample:
    """A GPS fix; `fix_time_us` changes only when a new fix arrives (5 Hz)."""

    fix_type: int = 0  # 0 none, 3 3D fix (GPS_FIX_TYPE)
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_msl_m: float = 0.0
    vn_mps: float = 0.0
    ve_mps: float = 0.0
    vd_mps: float = 0.0
    num_sats: int = 0
    hdop: float = 99.99
    fix_time_us: int = 0


@dataclass(slots=True)
class CompassSample:
    """Magnetic field, body FRD (gauss); `time_us` changes with each new sample."""

    field_x: float = 0.0
    field_y: float = 0.0
    field_z: float = 0.0
    time_us: int = 0


@dataclass(slots=True)
class WheelEncoderSample:
    """The cage encoder: cage angle relative to the body, in counts.

    Positive counts roll the vehicle forward. `time_us` is the sample time.
    """

    count: int = 0
    time_us: int = 0


@dataclass(slots=True)
class BatterySample:
    """The power module's readings: pack voltage (V) and current (A)."""

    voltage_v: float = 12.6
    current_a: float = 0.0


@dataclass(slots=True)
class RcInputSample:
    """The receiver: PWM per channel (us, 0 = not sent) and signal presence."""

    channels_us: list[int] = field(default_factory=lambda: [0] * 16)
    signal_ok: bool = True
    rssi: int = 255


@dataclass(slots=True)
class MotorOutputs:
    """PWM (us) to motors 1..4, ArduCopter order, written by the firmware."""

    pwm_us: list[int] = field(default_factory=lambda: [1000, 1000, 1000, 1000])


class SerialPort(Protocol):
    """A byte stream (UART). Non-blocking: read what is there, write what fits.

    A port with a finite transmit buffer (a UART at a baud rate) also has
    ``tx_space() -> int``, the bytes it can take now; read it through
    `port_tx_space`, which gives `UNBOUNDED_TX_SPACE` for ports without one.
    """

    def read(self) -> bytes:
        """All bytes received since the last call (may be empty)."""

    def write(self, data: bytes) -> int:
        """Queue bytes for sending; returns how many were accepted."""


#: `port_tx_space` of a port that takes whatever it is given (a socket).
UNBOUNDED_TX_SPACE = 1 << 30


def port_tx_space(port: SerialPort) -> int:
    """Bytes `port` can take now (ArduPilot's ``txspace()``)."""
    tx_space = getattr(port, "tx_space", None)
    return UNBOUNDED_TX_SPACE if tx_space is None else tx_space()


class Clock(Protocol):
    """Time since boot; the only clock the firmware may use."""

    def micros(self) -> int:
        """Microseconds since boot."""


class Hal(Protocol):
    """The board: sensors in, actuators out, serial ports, storage, clock.

    The firmware reads these objects (and writes `motors`' PWM values) but
    never replaces them, so a board may hold them as plain attributes.
    """

    @property
    def clock(self) -> Clock:
        """Time since boot."""

    @property
    def imu(self) -> ImuSample:
        """The gyro and accelerometer, refreshed every main loop."""

    @property
    def baro(self) -> BaroSample:
        """The barometer, refreshed every main loop."""

    @property
    def gps(self) -> GpsSample:
        """The latest GPS fix."""

    @property
    def compass(self) -> CompassSample:
        """The latest magnetometer sample."""

    @property
    def wheel_encoder(self) -> WheelEncoderSample:
        """The cage encoder."""

    @property
    def battery(self) -> BatterySample:
        """The power module."""

    @property
    def rc(self) -> RcInputSample:
        """The RC receiver."""

    @property
    def motors(self) -> MotorOutputs:
        """The motor outputs the firmware writes."""

    @property
    def gcs_ports(self) -> Sequence[SerialPort]:
        """MAVLink channels: index n is channel n (SRn_* stream rates)."""

    @property
    def radio_port(self) -> SerialPort | None:
        """The on-board radio's UART (XBee), or None when there is no radio."""

    @property
    def state_dir(self) -> Path:
        """The board's filesystem (ArduPilot's AP_Filesystem): the parameter
        store (eeprom.parm), the logs, and the files MAVFTP serves.

        The firmware does its file I/O with Python's file functions, and only
        on paths inside this directory.
        """

    @property
    def log_dir(self) -> Path | None:
        """Where DataFlash logs go, or None for no log."""
