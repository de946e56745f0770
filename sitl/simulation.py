"""The lockstep simulation: plant, sensors, firmware, radio and ground-station I/O.

One :meth:`Simulation.step` is one firmware main loop: the plant integrates
SIM_RATE_HZ / SCHED_LOOP_RATE fixed steps with the motor outputs of the
previous loop, the sensors refresh the HAL, the RC script sets the receiver,
the radio moves bytes, and the firmware runs its scheduler once. Simulated
time advances only here; the wall clock is used only to pace
:meth:`Simulation.run` at ``--speedup``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from hytaq_fw.enums import Severity
from hytaq_fw.hal import SerialPort
from hytaq_fw.vehicle import Copter
from sitl.endpoints import MAX_TCP_CLIENTS, TcpServerEndpoint
from sitl.hal_sitl import SitlHal
from sitl.plant import Plant, PlantModel
from sitl.radio import XbeeLink
from sitl.rcfile import RcScript
from sitl.sensors import Sensors
from sitl.serial_endpoint import PtyEndpoint, place_radio
from sitl.sim_params import RADIO_PARAMS, SIM_PARAMS, WALL_CLOCK_PARAMS

if TYPE_CHECKING:
    from sitl.web import WebServer

#: The receiver with no script: sticks centred, throttle down, mode switch low.
NEUTRAL_RC_US = [1500, 1500, 1000, 1500, 1000, 1500, 1500, 1500] + [0] * 8
SIM_LOG_PERIOD_US = 40_000
#: Longest single sleep of the wall-clock pacing (s): how long a signal may wait.
PACING_SLICE_S = 0.05


@dataclass
class SimOptions:
    """Everything a simulation needs; the CLI fills it from the command line."""

    state_dir: Path = Path(".")
    defaults_files: list[Path] = field(default_factory=list)
    instance: int = 0
    seed: int = 0
    surface_crr: float | None = None
    home: tuple[float, float, float, float] = (41.8349, -87.6270, 180.0, 0.0)
    rc_script: RcScript | None = None
    log: bool = True
    speedup: float | None = None
    model_path: Path | None = None


class Simulation:
    """The whole emulator without its process concerns (arguments, signals, READY)."""

    def __init__(self, options: SimOptions, gcs_ports: Sequence[SerialPort] | None = None,
                 radio: XbeeLink | None = None):
        self.options = options
        self.model = PlantModel.load(options.model_path)
        self.radio = radio
        log_dir = Path(options.state_dir) / "logs" if options.log else None
        self.hal = SitlHal(Path(options.state_dir), list(gcs_ports or []),
                           radio.vehicle_uart if radio else None, log_dir)
        self.serial_ports = [p for p in self.hal.gcs_ports if isinstance(p, PtyEndpoint)]
        self._tcp_servers = [p for p in self.hal.gcs_ports if isinstance(p, TcpServerEndpoint)]
        self._refused_reported = 0
        self._next_refused_check_us = 0
        self._next_sim_log_us = 0
        self.web: WebServer | None = None  # the live view (--web), fed once a loop
        self.plant = Plant(self.model)
        self.plant.reset_on_ground(math.radians(options.home[3]))
        self._boot()

    # ------------------------------------------------------------ firmware
    def _boot(self) -> None:
        """Everything a boot builds from the stored parameters: the firmware, the loop and
        physics rates, the board's sensors (their clocks start with the firmware's), the world's
        parameters. At start and at every reboot alike."""
        self.firmware = self._boot_firmware()
        v = self.firmware.params.values
        self.plant.set_surface(v["SIM_CRR"])
        self.plant.set_wind(v["SIM_WIND_SPD"], v["SIM_WIND_DIR"])
        self.sensors = Sensors(self.hal, self.options.seed, self.options.home, self.model.cage.radius_m)
        self.loop_rate_hz = self.firmware.loop_rate_hz
        self.loop_us = 1_000_000 // self.loop_rate_hz
        self.substeps = max(1, round(v["SIM_RATE_HZ"] / self.loop_rate_hz))
        self.physics_dt_s = 1.0 / (self.loop_rate_hz * self.substeps)
        if self.substeps * self.loop_rate_hz != v["SIM_RATE_HZ"]:
            self.firmware.send_text(Severity.WARNING, f"SIM_RATE_HZ {v['SIM_RATE_HZ']} is not a multiple of "
                                    f"SCHED_LOOP_RATE {self.loop_rate_hz}: physics at "
                                    f"{self.substeps * self.loop_rate_hz} Hz")
        self._last_rc_row: list[int] | None = None
        self.sensors.update(self.plant.state, self.hal.clock.micros(), int(v["WENC_CPR"]))
        self._apply_rc(self.hal.clock.sim_us)

    def _boot_firmware(self) -> Copter:
        o = self.options
        overrides: dict[str, float] = {"SYSID_THISMAV": o.instance + 1}
        if o.surface_crr is not None:
            overrides["SIM_CRR"] = o.surface_crr
        if o.speedup is not None:
            overrides["SIM_SPEEDUP"] = o.speedup
        fw = Copter(self.hal, SIM_PARAMS, o.defaults_files, overrides, unlogged_params=WALL_CLOCK_PARAMS)
        if o.surface_crr is not None:
            fw.params.set("SIM_CRR", o.surface_crr, source="--surface")
        if o.speedup is not None:
            fw.params.set("SIM_SPEEDUP", o.speedup, source="--speedup")
        fw.params.add_listener(self._on_param_change)
        if self.radio is not None:
            v = fw.params.values
            self.radio.set_config(api_mode=int(v["XBEE_API"]), protocol=int(v["XBEE_PROTO"]),
                                  baud=int(v["XBEE_BAUD"]), loss_percent=v["SIM_XBEE_LOSS"])
        self._place_radio(fw)
        return fw

    def _place_radio(self, fw: Copter) -> None:
        """The telemetry radio where SIM_RADIO_PORT says, as SIM_RADIO_* configure it."""
        v = fw.params.values
        warning = place_radio(self.hal.gcs_ports, int(v["SIM_RADIO_PORT"]), self.options.seed,
                              v["SIM_RADIO_LOSS"], int(v["SIM_RADIO_LAT_MS"]), int(v["SIM_RADIO_AIR"]))
        if warning:
            fw.send_text(Severity.WARNING, warning)

    def _on_param_change(self, name: str, value: float) -> None:
        v = self.firmware.params.values
        if name == "SIM_CRR":
            self.plant.set_surface(value)
        elif name in ("SIM_WIND_SPD", "SIM_WIND_DIR"):
            self.plant.set_wind(v["SIM_WIND_SPD"], v["SIM_WIND_DIR"])
        elif name in RADIO_PARAMS:
            self._place_radio(self.firmware)
        elif self.radio is not None and name in ("XBEE_API", "XBEE_PROTO", "XBEE_BAUD", "SIM_XBEE_LOSS"):
            self.radio.set_config(api_mode=int(v["XBEE_API"]), protocol=int(v["XBEE_PROTO"]),
                                  baud=int(v["XBEE_BAUD"]), loss_percent=v["SIM_XBEE_LOSS"])

    def reboot(self) -> None:
        """Restart the firmware with its stored parameters; the world goes on."""
        self.firmware.shutdown()
        self.hal.clock.reboot()
        self._boot()

    # ---------------------------------------------------------------- loop
    @property
    def time_s(self) -> float:
        """Simulated time since the simulation started (s)."""
        return self.hal.clock.sim_us * 1e-6

    def _apply_rc(self, now_us: int) -> None:
        rx = self.hal.rc
        rx.signal_ok = not self.firmware.params.values["SIM_RC_FAIL"]
        script = self.options.rc_script
        if script is None:
            rx.channels_us[:] = NEUTRAL_RC_US
            return
        chans = script.channels_at(now_us * 1e-6)
        if chans != self._last_rc_row:
            self._last_rc_row = chans
            rx.channels_us[:] = [pwm or neutral for pwm, neutral in zip(chans, NEUTRAL_RC_US)]

    def step(self) -> None:
        """One main loop of simulated time."""
        hal = self.hal
        plant = self.plant
        pwm = hal.motors.pwm_us
        dt = self.physics_dt_s
        for _ in range(self.substeps - 1):
            plant.step(pwm, dt, publish=False)
        plant.step(pwm, dt)
        clock = hal.clock
        clock.sim_us += self.loop_us
        now_us = clock.sim_us
        fw = self.firmware
        self.sensors.update(plant.state, clock.micros(), int(fw.params.values["WENC_CPR"]))
        self._apply_rc(now_us)
        if self.radio is not None:
            self.radio.update(now_us * 1e-6)
        for port in self.serial_ports:
            port.update(now_us)
        fw.update()
        if now_us >= self._next_sim_log_us:
            self._next_sim_log_us = now_us + SIM_LOG_PERIOD_US
            self._log_sim(plant.state, clock.micros())
        if now_us >= self._next_refused_check_us:
            self._next_refused_check_us = now_us + 1_000_000
            self._report_refused_clients()
        if self.web is not None:
            self.web.feed.publish(self)
        if fw.reboot_requested:
            self.reboot()

    def _report_refused_clients(self) -> None:
        """A STATUSTEXT when TCP connections were refused (the client cap) since the last one."""
        refused = sum(server.refused_clients for server in self._tcp_servers)
        if refused != self._refused_reported:
            self.firmware.send_text(Severity.WARNING, f"TCP: {refused - self._refused_reported} client(s) "
                                    f"refused, {MAX_TCP_CLIENTS} at most")
            self._refused_reported = refused

    def _log_sim(self, s, now_us: int) -> None:
        """The SIM log message: plant truth, beside the firmware's own estimates."""
        logger = self.firmware.logger
        if logger is None:
            return
        logger.write("SIM", now_us, math.degrees(s.roll_rad), math.degrees(s.pitch_rad),
                     math.degrees(s.yaw_rad) % 360.0, s.pn_m, s.pe_m, s.pd_m, s.vn_mps, s.ve_mps, s.vd_mps,
                     1 if s.on_ground else 0)

    def run(self, duration_s: float | None = None, should_stop=lambda: False) -> None:
        """Step until ``duration_s`` of simulated time, paced at SIM_SPEEDUP.

        When ahead of the wall clock it sleeps in slices of at most
        PACING_SLICE_S, asking ``should_stop`` after each, so that a signal
        stops it at once whatever the speedup.
        """
        end_us = None if duration_s is None else self.hal.clock.sim_us + int(round(duration_s * 1e6))
        wall0 = time.monotonic()
        sim0 = self.hal.clock.sim_us
        speedup = self.firmware.params.values["SIM_SPEEDUP"]
        while not should_stop():
            if end_us is not None and self.hal.clock.sim_us >= end_us:
                break
            self.step()
            current = self.firmware.params.values["SIM_SPEEDUP"]
            if current != speedup:
                speedup, wall0, sim0 = current, time.monotonic(), self.hal.clock.sim_us
            if speedup > 0:
                due_s = wall0 + (self.hal.clock.sim_us - sim0) * 1e-6 / speedup
                while (ahead_s := due_s - time.monotonic()) > 0 and not should_stop():
                    time.sleep(min(ahead_s, PACING_SLICE_S))

    def close(self) -> None:
        """Flush the log and the parameter store."""
        self.firmware.shutdown()
