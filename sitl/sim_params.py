"""The simulator's own parameters (SIM_*), as ArduPilot's SITL declares them.

They live in the firmware's parameter table (so a ground station can set
them, and fault injection is a parameter), but only the simulator reads them.
"""

from __future__ import annotations

from hytaq_fw.params import ParamDef, ParamError, ParamType, param

#: Slowest pacing SIM_SPEEDUP accepts besides 0: at 0.01 one 20 ms loop (the
#: slowest SCHED_LOOP_RATE) takes 2 s of wall time, still answering the
#: ground station within a few seconds; slower than that a vehicle only looks
#: dead.
SPEEDUP_MIN = 0.01
SPEEDUP_MAX = 1000.0


class SpeedupParamDef(ParamDef):
    """SIM_SPEEDUP: 0 (as fast as possible) or SPEEDUP_MIN .. SPEEDUP_MAX, nothing between."""

    __slots__ = ()

    def coerce(self, value: object, source: str = "") -> float | int:
        """As :meth:`ParamDef.coerce`, also refusing 0 < value < SPEEDUP_MIN."""
        result = ParamDef.coerce(self, value, source)
        if 0.0 < result < SPEEDUP_MIN:
            origin = f" (from {source})" if source else ""
            raise ParamError(f"{self.name}: {result:g} is out of range "
                             f"(0 or {SPEEDUP_MIN:g} .. {SPEEDUP_MAX:g}){origin}")
        return result


SPEEDUP_PARAM = SpeedupParamDef(
    "SIM_SPEEDUP", ParamType.REAL32, 1.0, 0.0, SPEEDUP_MAX, "",
    f"Simulated seconds per wall second: 0 as fast as possible, else {SPEEDUP_MIN:g} .. {SPEEDUP_MAX:g}")

SIM_PARAMS = [
    param("SIM_RATE_HZ", ParamType.INT16, 400, 50, 4000, "Hz", "Physics rate (an integer multiple of SCHED_LOOP_RATE; takes effect at start)",
          reboot_required=True),
    param("SIM_RC_FAIL", ParamType.INT8, 0, 0, 1, "", "Simulated RC receiver failure", ((0, "Receiver OK"), (1, "No signal"))),
    param("SIM_CRR", ParamType.REAL32, 0.015, 0.0, 0.5, "", "Rolling-resistance coefficient of the ground"),
    param("SIM_WIND_SPD", ParamType.REAL32, 0.0, 0.0, 40.0, "m/s", "Steady wind speed"),
    param("SIM_WIND_DIR", ParamType.REAL32, 0.0, 0.0, 360.0, "deg", "Direction the wind blows from"),
    SPEEDUP_PARAM,
    param("SIM_XBEE_LOSS", ParamType.REAL32, 0.0, 0.0, 100.0, "%", "Radio frames lost at random"),
    param("SIM_RADIO_PORT", ParamType.INT8, -1, -1, 3, "", "MAVLink channel whose serial port (--out pty) has a "
          "simulated SiK telemetry radio (-1: none)"),
    param("SIM_RADIO_LOSS", ParamType.REAL32, 0.0, 0.0, 100.0, "%", "Telemetry radio frames lost at random, "
          "each direction"),
    param("SIM_RADIO_LAT_MS", ParamType.INT16, 0, 0, 5000, "ms", "Telemetry radio latency, each direction"),
    param("SIM_RADIO_AIR", ParamType.INT16, 64, 2, 250, "kbit/s", "Telemetry radio air data rate (SiK AIR_SPEED), "
          "half to each direction"),
]

#: Parameters about the wall clock only: kept out of the log, so that a run
#: logs the same bytes at any speedup.
WALL_CLOCK_PARAMS = ("SIM_SPEEDUP",)

#: The telemetry radio's parameters (`sitl.serial_endpoint.TelemetryRadio`).
RADIO_PARAMS = ("SIM_RADIO_PORT", "SIM_RADIO_LOSS", "SIM_RADIO_LAT_MS", "SIM_RADIO_AIR")
