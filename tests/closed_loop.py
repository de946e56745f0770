"""Closed-loop runs of the real firmware over the real plant, in simulated time.

`fly(csv, ...)` builds an in-process :class:`Simulation` driven by an RC
command file given as text, so the tests read like the files users replay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from sitl.rcfile import parse_rc_csv
from sitl.simulation import SimOptions, Simulation

ROOT = Path(__file__).resolve().parent.parent
VEHICLE_DEFAULTS = ROOT / "params" / "hytaq.parm"

#: Arm with the rudder (throttle down, yaw right for 2 s) from t = 3 s.
ARM = "3.0,,,1000,2000,\n6.0,,,1000,1500,\n"


@dataclass
class Sample:
    """One row of a run's history (plant truth and firmware outputs)."""

    t: float
    mode: str
    armed: bool
    height_m: float
    theta_deg: float
    speed_mps: float
    yaw_deg: float
    on_ground: bool
    f1_n: float
    f2_n: float
    uf_n: float
    ut_nm: float
    turn_dps: float
    target_turn_dps: float
    att_pitch_deg: float


@dataclass
class Run:
    """A simulation plus the history sampled while it ran."""

    sim: Simulation
    history: list[Sample] = field(default_factory=list)

    @property
    def fw(self):
        return self.sim.firmware

    sticks: dict[int, int] = field(default_factory=dict)

    def advance(self, until_s: float, every_s: float = 0.1, stop=None) -> None:
        """Step until ``until_s`` of simulated time (or ``stop(sample)``), sampling every ``every_s``.

        ``sticks`` ({channel: PWM}) are held as ground-station overrides.
        """
        next_sample = self.history[-1].t + every_s if self.history else 0.0
        while self.sim.time_s < until_s - 1e-9:
            now_us = self.fw.time_us()
            for ch, pwm in self.sticks.items():
                self.fw.rc.set_override(ch - 1, pwm, now_us)
            self.sim.step()
            if self.sim.time_s >= next_sample - 1e-9:
                next_sample += every_s
                self.history.append(self._sample())
                if stop is not None and stop(self.history[-1]):
                    return

    def _sample(self) -> Sample:
        s = self.sim.plant.state
        fw = self.fw
        o = fw.rolling_ctrl.out
        return Sample(
            t=self.sim.time_s, mode=fw.mode.name, armed=fw.armed, height_m=-s.pd_m,
            theta_deg=math.degrees(s.theta_rad), speed_mps=s.ground_speed_mps, yaw_deg=math.degrees(s.yaw_rad),
            on_ground=s.on_ground, f1_n=o.f1_n, f2_n=o.f2_n, uf_n=o.thrust_n, ut_nm=o.theta_moment_nm,
            turn_dps=math.degrees(fw.ahrs.yaw_rate_world_radps), target_turn_dps=math.degrees(o.target_turn_radps),
            att_pitch_deg=math.degrees(fw.telemetry.pitch_rad),
        )

    def between(self, t0: float, t1: float) -> list[Sample]:
        """Samples with t0 <= t < t1."""
        return [x for x in self.history if t0 <= x.t < t1]

    def texts(self) -> list[str]:
        """Every STATUSTEXT the firmware sent."""
        return [text for _, _, text in self.fw.messages]


def fly(tmp_path: Path, csv_rows: str, *, seed: int = 0, surface_crr: float | None = None,
        params: dict | None = None, header: str = "time_s,ch1,ch2,ch3,ch4,ch5") -> Run:
    """A run of the RC rows (``time_s`` first; the header is added)."""
    script = parse_rc_csv(f"{header}\n{csv_rows}".encode(), "<test>")
    parm = tmp_path / "test.parm"
    parm.write_text("".join(f"{k} {v}\n" for k, v in (params or {}).items()))
    options = SimOptions(state_dir=tmp_path, defaults_files=[VEHICLE_DEFAULTS, parm], seed=seed,
                         surface_crr=surface_crr, rc_script=script, speedup=0.0)
    return Run(Simulation(options))


def mean(values) -> float:
    values = list(values)
    return sum(values) / len(values)
