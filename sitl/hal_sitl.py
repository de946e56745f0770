"""The simulated APM2.5 board: the firmware's HAL over the plant.

The simulator refreshes the sample objects from `sitl.sensors` before each
main loop and reads the motor outputs after it; the clock is simulated time
since the firmware's (last) boot.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from hytaq_fw.hal import (
    BaroSample,
    BatterySample,
    CompassSample,
    GpsSample,
    Hal,
    ImuSample,
    MotorOutputs,
    RcInputSample,
    SerialPort,
    WheelEncoderSample,
)


class SimClock:
    """Microseconds since boot, advanced only by the simulation loop."""

    def __init__(self) -> None:
        self.sim_us = 0
        self.boot_us = 0

    def micros(self) -> int:
        """Time since the firmware booted (us)."""
        return self.sim_us - self.boot_us

    def reboot(self) -> None:
        """The firmware restarts: its clock starts again from zero."""
        self.boot_us = self.sim_us


class SitlHal:
    """Implements :class:`hytaq_fw.hal.Hal` for the simulator."""

    def __init__(self, state_dir: Path, gcs_ports: list[SerialPort], radio_port: SerialPort | None,
                 log_dir: Path | None) -> None:
        self.clock = SimClock()
        self.imu = ImuSample()
        self.baro = BaroSample()
        self.gps = GpsSample()
        self.compass = CompassSample()
        self.wheel_encoder = WheelEncoderSample()
        self.battery = BatterySample()
        self.rc = RcInputSample()
        self.motors = MotorOutputs()
        self.gcs_ports = gcs_ports
        self.radio_port = radio_port
        self.state_dir = state_dir
        self.log_dir = log_dir


if TYPE_CHECKING:
    def _implements_hal(board: SitlHal) -> Hal:
        """Where mypy checks that the simulated board is a `Hal`."""
        return board
