#!/usr/bin/env python3
"""Rolling endurance: roll from a full battery until the critical battery failsafe.

The firmware rolls at SPEED (default 3 m/s) and GRND_PITCH (90 deg) on a
surface until the critical battery failsafe stops it; the distance covered
(plant truth) is compared with what the range model (eq. 38) predicts for
that speed and pitch, and with the paper's Table I row.

    python tools/endurance.py [--surface linoleum] [--speed 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

from hytaq_fw.battery import BatteryLevel
from sitl import range_model
from sitl.main import DEFAULT_PARAMS
from sitl.plant import PlantModel
from sitl.rcfile import parse_rc_csv
from sitl.simulation import SimOptions, Simulation

PAPER_KM = {"linoleum": 9.0, "carpet": 8.5, "turf": 5.2}


def run(surface: str, speed_mps: float, limit_s: float = 7200.0) -> dict:
    """Roll until the critical failsafe; returns the figures."""
    model = PlantModel.load()
    crr = model.crr_for(surface)
    with tempfile.TemporaryDirectory() as tmp:
        params = Path(tmp) / "endurance.parm"
        params.write_text("BATT_FS_LOW_ACT 0\nBATT_FS_CRT_ACT 1\n")
        throttle = 1100 + round(800 * speed_mps / 6.0)
        csv = f"time_s,ch3,ch4,ch5\n0,1000,1500,1550\n3,1000,2000,\n6,1000,1500,\n8,{throttle},1500,\n"
        options = SimOptions(state_dir=Path(tmp), defaults_files=[DEFAULT_PARAMS, params],
                             surface_crr=crr, rc_script=parse_rc_csv(csv.encode(), "endurance"), log=False,
                             speedup=0.0)
        sim = Simulation(options)
        fw = sim.firmware
        cpu0 = time.process_time()
        last_pn = last_pe = 0.0
        distance_m = 0.0
        while sim.time_s < limit_s and fw.failsafes.battery < BatteryLevel.CRITICAL:
            sim.step()
            s = sim.plant.state
            distance_m += math.hypot(s.pn_m - last_pn, s.pe_m - last_pe)
            last_pn, last_pe = s.pn_m, s.pe_m
        cpu = time.process_time() - cpu0
        state = sim.plant.state
        predicted_km = range_model.ground_range_km(model, crr, speed_mps, math.radians(fw.params.values["GRND_PITCH"]))
        return {
            "surface": surface,
            "speed_mps": speed_mps,
            "distance_km": distance_m / 1000.0,
            "time_min": sim.time_s / 60.0,
            "energy_j": state.consumed_energy_j,
            "voltage_at_failsafe_v": fw.battery.voltage_v,
            "predicted_km": predicted_km,
            "error_vs_prediction": distance_m / 1000.0 / predicted_km - 1.0,
            "paper_km": PAPER_KM.get(surface),
            "sim_s_per_cpu_s": sim.time_s / cpu,
        }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--surface", default="linoleum", choices=sorted(PAPER_KM))
    parser.add_argument("--speed", type=float, default=3.0, help="rolling speed (m/s)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    r = run(args.surface, args.speed)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"{r['surface']} at {r['speed_mps']:.1f} m/s: rolled {r['distance_km']:.2f} km in {r['time_min']:.1f} min "
          f"({r['energy_j'] / 1000:.1f} kJ, failsafe at {r['voltage_at_failsafe_v']:.2f} V)")
    print(f"range model at this speed and pitch: {r['predicted_km']:.2f} km ({100 * r['error_vs_prediction']:+.1f} %); "
          f"paper Table I: {r['paper_km']} km")
    print(f"{r['sim_s_per_cpu_s']:.0f} simulated s per CPU s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
