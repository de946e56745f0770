"""Typed contracts: mypy checks the vehicle and the simulated board against the
protocols the firmware's parts are written against (`GcsVehicle`, `Hal`)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Modules that are strict-clean, with the two checks: `vehicle_interface`
# checks `Copter` against `GcsVehicle`, `hal_sitl` checks `SitlHal` against `Hal`.
CONTRACT_MODULES = (
    "hytaq_fw/hal.py",
    "hytaq_fw/params.py",
    "hytaq_fw/enums.py",
    "hytaq_fw/battery.py",
    "hytaq_fw/rc.py",
    "hytaq_fw/logger.py",
    "hytaq_fw/xbee_record.py",
    "hytaq_fw/gcs/__init__.py",
    "hytaq_fw/gcs/vehicle_interface.py",
    "hytaq_fw/gcs/gcs.py",
    "hytaq_fw/gcs/commands.py",
    "hytaq_fw/gcs/params_protocol.py",
    "hytaq_fw/gcs/streams.py",
    "sitl/hal_sitl.py",
)


def _mypy(*files: str | Path) -> subprocess.CompletedProcess[str]:
    """mypy on `files` with the project's configuration; errors in the modules
    they import are not reported (those are checked on their own)."""
    env = {**os.environ, "MYPYPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "mypy", "--follow-imports=silent", *map(str, files)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)


def _mypy_on(tmp_path: Path, code: str) -> subprocess.CompletedProcess[str]:
    path = tmp_path / "snippet.py"
    path.write_text(textwrap.dedent(code))
    return _mypy(path)


def test_contracts_hold_under_strict_mypy():
    result = _mypy(*CONTRACT_MODULES)
    assert result.returncode == 0, result.stdout + result.stderr


def test_a_board_without_a_barometer_is_not_a_hal(tmp_path):
    code = textwrap.dedent("""
        from pathlib import Path
        from hytaq_fw.hal import (BatterySample, CompassSample, GpsSample, Hal, ImuSample,
                                  MotorOutputs, RcInputSample, SerialPort, WheelEncoderSample)

        class Clock:
            def micros(self) -> int:
                return 0

        class Board:
            def __init__(self) -> None:
                self.clock = Clock()
                self.imu = ImuSample()
                self.gps = GpsSample()
                self.compass = CompassSample()
                self.wheel_encoder = WheelEncoderSample()
                self.battery = BatterySample()
                self.rc = RcInputSample()
                self.motors = MotorOutputs()
                self.gcs_ports: list[SerialPort] = []
                self.radio_port: SerialPort | None = None
                self.state_dir = Path(".")
                self.log_dir: Path | None = None

        def board_is_a_hal(board: Board) -> Hal:
            return board
    """)
    result = _mypy_on(tmp_path, code)
    assert result.returncode == 1, result.stdout
    assert 'missing following "Hal" protocol member' in result.stdout
    assert "baro" in result.stdout
    # The same board with its barometer passes.
    fixed = code.replace("self.imu = ImuSample()",
                         "self.imu = ImuSample()\n        self.baro = BaroSample()")
    fixed = fixed.replace("(BatterySample,", "(BaroSample, BatterySample,")
    result = _mypy_on(tmp_path, fixed)
    assert result.returncode == 0, result.stdout


def test_a_vehicle_with_a_mistyped_member_is_not_a_gcs_vehicle(tmp_path):
    code = """
        from hytaq_fw.gcs.vehicle_interface import GcsVehicle
        from hytaq_fw.vehicle import Copter

        class Vehicle(Copter):
            @property
            def modes(self) -> dict[str, int]:  # name -> number, the wrong way round
                return {}

        def vehicle_is_a_gcs_vehicle(vehicle: Vehicle) -> GcsVehicle:
            return vehicle
    """
    result = _mypy_on(tmp_path, code)
    assert result.returncode == 1, result.stdout
    assert 'expected "dict[int, str]", got "dict[str, int]"' in result.stdout
