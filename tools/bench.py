#!/usr/bin/env python3
"""Speed of the emulator in simulated seconds per CPU second (SPEC §14).

Three figures, each on a rolling run at 3 m/s (the vehicle's usual work) and
a hover at 2 m, at the default rates (100 Hz loop, physics 400 Hz):

- plant alone: one integration step's cost and what it allows;
- firmware + plant, no I/O (no endpoints, radio or log);
- full stack: MAVLink TCP server with a connected client, the UDP output,
  the XBee link on a TCP station port with a reader (both clients in
  another process), and DataFlash logging; with ``--signing``, also with a
  MAVLink 2 signing key set (every frame sent is signed).

    python tools/bench.py [--seconds S] [--repeats N] [--json] [--signing]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

from hytaq_fw.gcs.signing import KEY_FILE, SigningStore, StoredKey
from sitl.endpoints import open_endpoint
from sitl.main import DEFAULT_PARAMS
from sitl.plant import Plant, PlantModel
from sitl.radio import XbeeLink, open_station_port
from sitl.rcfile import parse_rc_csv
from sitl.simulation import SimOptions, Simulation

ROLLING = b"time_s,ch3,ch4,ch5\n0,1000,1500,1550\n3,1000,2000,\n6,1000,1500,\n8,1500,1500,\n"
HOVER = b"time_s,ch3,ch4,ch5\n0,1000,1500,1300\n3,1000,2000,\n6,1000,1500,\n7,1700,1500,\n9,1500,1500,\n"


def plant_step_us() -> dict[str, float]:
    """Cost of one plant step (us), flying and rolling."""
    model = PlantModel.load()
    prop = model.propulsion
    out = {}
    plant = Plant(model)
    plant.reset_airborne(2.0)
    hover = [prop.pwm_for_thrust(model.total_mass_kg * model.gravity_mps2 / 4.0)] * 4
    n = 20000
    out["aerial"] = timeit.timeit(lambda: plant.step(hover, 0.0025), number=n) / n * 1e6
    plant = Plant(model)
    plant.reset_rolling(3.0, 1.5707963)
    rolling = [prop.pwm_for_thrust(0.03), prop.pwm_for_thrust(0.31), prop.pwm_for_thrust(0.03),
               prop.pwm_for_thrust(0.31)]
    out["ground"] = timeit.timeit(lambda: plant.step(rolling, 0.0025), number=n) / n * 1e6
    return out


def _run(sim: Simulation, seconds: float) -> float:
    """Simulated seconds per CPU second over ``seconds`` of simulated time."""
    warm_end = sim.time_s + 8.0
    while sim.time_s < warm_end:
        sim.step()
    start_cpu = time.process_time()
    end = sim.time_s + seconds
    while sim.time_s < end:
        sim.step()
    return seconds / (time.process_time() - start_cpu)


def firmware_and_plant(csv: bytes, seconds: float) -> float:
    """Firmware + plant without I/O."""
    with tempfile.TemporaryDirectory() as tmp:
        options = SimOptions(state_dir=Path(tmp), defaults_files=[DEFAULT_PARAMS],
                             rc_script=parse_rc_csv(csv, "bench"), log=False, speedup=0.0)
        return _run(Simulation(options), seconds)


_DRAINER = """
import select, socket, sys
udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
udp.bind(("127.0.0.1", 0))
print(udp.getsockname()[1], flush=True)
socks = [udp] + [socket.create_connection(("127.0.0.1", int(p))) for p in sys.argv[1:]]
while True:
    for s in select.select(socks, [], [])[0]:
        if not s.recv(65536) and s is not udp:
            sys.exit(0)
"""


def full_stack(csv: bytes, seconds: float, signing: bool = False) -> float:
    """Firmware + plant + MAVLink (TCP client + UDP out) + XBee + DataFlash log.

    The ground station and the radio's host are another process, which reads
    everything the emulator sends, so only the emulator's own CPU is counted.
    """
    with tempfile.TemporaryDirectory() as tmp:
        if signing:
            SigningStore(Path(tmp) / KEY_FILE).save(StoredKey(bytes(range(1, 33)), 0))
        tcp = open_endpoint("tcp:127.0.0.1:0")
        station = open_station_port("tcp:127.0.0.1:0")
        drainer = subprocess.Popen([sys.executable, "-c", _DRAINER, tcp.url.split(":")[2], station.name.split(":")[2]],
                                   stdout=subprocess.PIPE, text=True)
        try:
            assert drainer.stdout is not None
            out = open_endpoint(f"udpout:127.0.0.1:{int(drainer.stdout.readline())}")
            options = SimOptions(state_dir=Path(tmp), defaults_files=[DEFAULT_PARAMS],
                                 rc_script=parse_rc_csv(csv, "bench"), log=True, speedup=0.0)
            sim = Simulation(options, [tcp, out], XbeeLink(station))
            try:
                return _run(sim, seconds)
            finally:
                sim.close()
                out.close()
        finally:
            tcp.close()
            station.close()
            drainer.kill()
            drainer.wait()


def best_of(repeats: int, measure) -> float:
    """The best of several runs: a shared machine only ever makes a run slower."""
    return max(measure() for _ in range(repeats))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="runs per figure; the best is reported")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--signing", action="store_true", help="full stack also with MAVLink 2 signing on")
    args = parser.parse_args(argv)
    runs = [plant_step_us() for _ in range(args.repeats)]
    step = {k: min(r[k] for r in runs) for k in runs[0]}
    result = {
        "plant_step_us": step,
        "plant_only_sim_s_per_cpu_s": {k: 1e6 / (400.0 * v) for k, v in step.items()},
        "firmware_plant_sim_s_per_cpu_s": {
            "rolling": best_of(args.repeats, lambda: firmware_and_plant(ROLLING, args.seconds)),
            "hover": best_of(args.repeats, lambda: firmware_and_plant(HOVER, args.seconds)),
        },
        "full_stack_sim_s_per_cpu_s": {
            "rolling": best_of(args.repeats, lambda: full_stack(ROLLING, args.seconds)),
            "hover": best_of(args.repeats, lambda: full_stack(HOVER, args.seconds)),
        },
    }
    if args.signing:
        result["full_stack_signed_sim_s_per_cpu_s"] = {
            "rolling": best_of(args.repeats, lambda: full_stack(ROLLING, args.seconds, signing=True)),
            "hover": best_of(args.repeats, lambda: full_stack(HOVER, args.seconds, signing=True)),
        }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"plant step (us):          aerial {step['aerial']:.1f}   ground {step['ground']:.1f}")
    for key, label in (("plant_only_sim_s_per_cpu_s", "plant alone"),
                       ("firmware_plant_sim_s_per_cpu_s", "firmware + plant"),
                       ("full_stack_sim_s_per_cpu_s", "full stack"),
                       ("full_stack_signed_sim_s_per_cpu_s", "full stack, signed")):
        if key not in result:
            continue
        figures = "   ".join(f"{k} {v:6.1f}" for k, v in result[key].items())
        print(f"{label + ' (sim s / CPU s):':34s}{figures}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
