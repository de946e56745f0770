"""`hytaq-sitl`: the emulator process (SPEC §3).

Parses and checks every argument and input file first (exit code 2 with a
one-line ``file:line: reason`` before anything is written), opens the
endpoints, prints the READY line, then runs the simulation until
``--duration`` or SIGINT/SIGTERM, and exits 0 after flushing the log and
saving the parameters.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from hytaq_fw.params import ParamFileError, ParamTable, parse_param_file
from hytaq_fw.vehicle import all_param_defs
from sitl.endpoints import open_endpoint
from sitl.plant import PlantModel
from sitl.radio import XbeeLink, open_station_port
from sitl.rcfile import RcFileError, load_rc_file
from sitl.sim_params import SIM_PARAMS
from sitl.simulation import SimOptions, Simulation

DEFAULT_PARAMS = Path(__file__).resolve().parent.parent / "params" / "hytaq.parm"
SURFACES = ("linoleum", "carpet", "turf")


class UsageError(Exception):
    """A bad argument or input file: one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        raise UsageError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hytaq-sitl", description="HyTAQ firmware emulator (software in the loop)")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated seconds per wall second; 0 = as fast as possible")
    p.add_argument("-I", "--instance", type=int, default=0, help="instance number: ports +10*N, SYSID_THISMAV N+1")
    p.add_argument("--tcp", default=None, metavar="HOST:PORT", help="MAVLink TCP server (default 127.0.0.1:5760)")
    p.add_argument("--out", action="append", default=[], metavar="URL", help="extra MAVLink endpoint (udpout:H:P, udpin:H:P, tcpin:H:P)")
    p.add_argument("--no-out", action="store_true", help="no default UDP output to 14550")
    p.add_argument("--defaults", action="append", default=[], metavar="FILE", help="parameter defaults file (.parm/.param), repeatable")
    p.add_argument("--state-dir", default=".", metavar="DIR", help="where eeprom.parm and logs/ live")
    p.add_argument("-w", "--wipe", action="store_true", help="erase the stored parameters first")
    p.add_argument("--surface", default=None, metavar="NAME|CRR", help="linoleum, carpet, turf or a rolling-resistance coefficient")
    p.add_argument("--xbee", default="pty", metavar="SPEC", help="pty, pty:LINK, tcp:HOST:PORT or none")
    p.add_argument("--rc-file", default=None, metavar="FILE", help="RC command file (CSV) or .tlog")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="exit after S simulated seconds")
    p.add_argument("--seed", type=int, default=0, help="seed of every noise source")
    p.add_argument("--home", default="41.8349,-87.6270,180,0", metavar="LAT,LON,ALT,HDG", help="home location")
    p.add_argument("--no-log", action="store_true", help="no DataFlash log")
    return p


def _host_port(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or int(port) > 65535:
        raise UsageError(f"{what} {text!r}: expected HOST:PORT")
    return host or "127.0.0.1", int(port)


def _offset(url: str, offset: int) -> str:
    """Add 10*N to the port of a default endpoint."""
    head, _, port = url.rpartition(":")
    return f"{head}:{int(port) + offset}"


def _surface(text: str | None, model: PlantModel) -> float | None:
    if text is None:
        return None
    if text in SURFACES:
        return model.crr_for(text)
    try:
        crr = float(text)
    except ValueError:
        raise UsageError(f"--surface {text!r}: expected {', '.join(SURFACES)} or a number") from None
    if not 0.0 <= crr <= 0.5:
        raise UsageError(f"--surface {text!r}: rolling-resistance coefficient must be within 0..0.5")
    return crr


def _home(text: str) -> tuple[float, float, float, float]:
    parts = text.split(",")
    try:
        lat, lon, alt, hdg = (float(p) for p in parts)
    except ValueError:
        raise UsageError(f"--home {text!r}: expected LAT,LON,ALT,HDG") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise UsageError(f"--home {text!r}: latitude or longitude out of range")
    return lat, lon, alt, hdg


def _check_defaults(paths: list[Path]) -> None:
    """Parse every defaults file against the real table, before anything is written."""
    table = ParamTable(all_param_defs(SIM_PARAMS))
    for path in paths:
        if not path.is_file():
            raise UsageError(f"{path}:0: no such parameter file")
        try:
            parse_param_file(path)
            table.load_defaults(path)
        except ParamFileError as exc:
            raise UsageError(str(exc)) from None


def build(argv: list[str]) -> tuple[Simulation, dict[str, list[str]], float | None]:
    """Check the arguments, open everything; returns the simulation, READY fields and duration."""
    args = _parser().parse_args(argv)
    if args.instance < 0:
        raise UsageError("--instance must be >= 0")
    if args.speedup < 0:
        raise UsageError("--speedup must be >= 0")
    if args.duration is not None and args.duration < 0:
        raise UsageError("--duration must be >= 0")
    offset = 10 * args.instance
    model = PlantModel.load()
    crr = _surface(args.surface, model)
    home = _home(args.home)
    defaults = [Path(p) for p in args.defaults] or [DEFAULT_PARAMS]
    _check_defaults(defaults)
    rc_script = None
    if args.rc_file:
        try:
            rc_script = load_rc_file(args.rc_file)
        except RcFileError as exc:
            raise UsageError(str(exc)) from None
    tcp_url = "tcp:" + ("{}:{}".format(*_host_port(args.tcp, "--tcp")) if args.tcp else _offset("127.0.0.1:5760", offset))
    out_urls = ([] if args.no_out else [_offset("udpout:127.0.0.1:14550", offset)]) + list(args.out)
    state_dir = Path(args.state_dir)
    state_dir.mkdir(parents=True, exist_ok=True)

    endpoints = []
    try:
        for url in [tcp_url, *out_urls]:
            endpoints.append(open_endpoint(url))
        station = open_station_port(args.xbee)
    except (ValueError, OSError) as exc:
        for ep in endpoints:
            ep.close()
        raise UsageError(str(exc)) from None
    radio = None if station.name == "none" else XbeeLink(station, seed=args.seed)
    if args.wipe:
        (state_dir / "eeprom.parm").unlink(missing_ok=True)
    options = SimOptions(state_dir=state_dir, defaults_files=defaults, instance=args.instance, seed=args.seed,
                         surface_crr=crr, home=home, rc_script=rc_script, log=not args.no_log,
                         speedup=args.speedup)
    sim = Simulation(options, endpoints, radio)
    ready = {
        "tcp": [endpoints[0].url.partition(":")[2]],
        "out": [ep.url for ep in endpoints[1:]],
        "xbee": [station.name],
    }
    return sim, ready, args.duration


def main(argv: list[str] | None = None) -> int:
    """Entry point of `hytaq-sitl`."""
    try:
        sim, ready, duration = build(sys.argv[1:] if argv is None else argv)
    except UsageError as exc:
        print(f"hytaq-sitl: error: {exc}", file=sys.stderr)
        return 2
    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    fields = [f"{key}={value}" for key, values in ready.items() for value in values]
    print("READY " + " ".join(fields), flush=True)
    print(f"hytaq-sitl: SYSID {sim.firmware.params.values['SYSID_THISMAV']}, "
          f"speedup {sim.firmware.params.values['SIM_SPEEDUP']:g}, state in {sim.options.state_dir}", file=sys.stderr)
    try:
        sim.run(duration, should_stop=lambda: stop["flag"])
    finally:
        sim.close()
        for endpoint in sim.hal.gcs_ports:
            endpoint.close()
        if sim.radio is not None:
            sim.radio.port.close()
        print(_summary(sim), file=sys.stderr)
    return 0


def _summary(sim: Simulation) -> str:
    """What the links carried and dropped, for the operator (stderr, at exit)."""
    lines = [f"hytaq-sitl: stopped at {sim.time_s:.2f} simulated s"]
    for n, st in enumerate(sim.firmware.gcs.stats):
        dropped = ", ".join(f"{k} {v}" for k, v in st.dropped.items() if v) or "none"
        lines.append(f"  mavlink channel {n}: {st.rx_frames} frames in, {st.tx_frames} out "
                     f"({st.tx_dropped} not sent); input dropped: {dropped}")
    if sim.radio is not None:
        r = sim.radio.stats
        bad = ", ".join(f"{k} {v}" for k, v in r["bad_frames"].items() if v) or "none"
        lines.append(f"  radio: {r['records_sent']} records sent, {r['records_dropped_full']} dropped (link full), "
                     f"{r['records_lost']} lost on the air; {r['tx_requests']} station transmit requests, "
                     f"{r['at_commands']} AT commands; bad input: {bad}")
    return "\n".join(lines)
