"""`hytaq-sitl`: the emulator process (SPEC §3).

Parses and checks every argument and input file first (exit code 2 with a
one-line ``file:line: reason`` before anything is written), opens the
endpoints, prints the READY line, then runs the simulation until
``--duration`` or SIGINT/SIGTERM, and exits 0 after flushing the log and
saving the parameters.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from hytaq_fw.gcs.signing import KEY_FILE, SigningKeyError, SigningStore, StoredKey, read_key_file
from hytaq_fw.params import ParamError, ParamFileError, ParamTable, parse_param_file
from hytaq_fw.vehicle import all_param_checks, all_param_defs
from sitl.endpoints import Endpoint, open_endpoint, parse_host_port
from sitl.plant import PlantModel
from sitl.radio import StationPort, XbeeLink, open_station_port
from sitl.rcfile import RcFileError, load_rc_file
from sitl.resources import PARAMS, data_path
from sitl.sim_params import SIM_PARAMS, SPEEDUP_MAX, SPEEDUP_MIN, SPEEDUP_PARAM
from sitl.simulation import SimOptions, Simulation

if TYPE_CHECKING:
    from sitl.web import WebServer

DEFAULT_PARAMS = data_path(PARAMS, "hytaq.parm")
SURFACES = ("linoleum", "carpet", "turf")
#: SYSID_THISMAV (at most 255) is the instance + 1.
MAX_INSTANCE = 254
#: Home: off the poles (the GPS longitude is not wrapped there), and on the
#: ground of the Earth, where the barometer's standard atmosphere holds.
HOME_LAT_MAX_DEG = 89.0
HOME_ALT_RANGE_M = (-500.0, 9000.0)


class UsageError(Exception):
    """A bad argument or input file: one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2
        raise UsageError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hytaq-sitl", description="HyTAQ firmware emulator (software in the loop)")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated seconds per wall second; 0 = as fast as possible")
    p.add_argument("-I", "--instance", type=int, default=0, help="instance number: ports +10*N, SYSID_THISMAV N+1")
    p.add_argument("--tcp", default=None, metavar="HOST:PORT", help="MAVLink TCP server (default 127.0.0.1:5760)")
    p.add_argument("--out", action="append", default=[], metavar="URL", help="extra MAVLink endpoint (udpout:H:P, udpin:H:P, tcpin:H:P, pty[:LINK][,BAUD])")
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
    p.add_argument("--web", default=None, metavar="HOST:PORT", help="serve the live view of the run (HOST defaults to 127.0.0.1)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key: 32 raw bytes, 64 hex digits or a passphrase (as MAVProxy's)")
    return p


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
    if not (-HOME_LAT_MAX_DEG <= lat <= HOME_LAT_MAX_DEG and -180 <= lon <= 180):
        raise UsageError(f"--home {text!r}: latitude must be within +-{HOME_LAT_MAX_DEG:g} "
                         "and longitude within +-180 degrees")
    if not HOME_ALT_RANGE_M[0] <= alt <= HOME_ALT_RANGE_M[1]:
        raise UsageError(f"--home {text!r}: altitude must be within {HOME_ALT_RANGE_M[0]:g} .. "
                         f"{HOME_ALT_RANGE_M[1]:g} m")
    if not -360 <= hdg <= 360:
        raise UsageError(f"--home {text!r}: heading must be within -360 .. 360 degrees")
    return lat, lon, alt, hdg


def _check_numbers(args: argparse.Namespace) -> None:
    """Ranges of the numeric options (NaN and infinities fail every comparison)."""
    try:
        SPEEDUP_PARAM.coerce(args.speedup)
    except ParamError:
        raise UsageError(f"--speedup {args.speedup:g}: expected 0 (as fast as possible) or "
                         f"{SPEEDUP_MIN:g} .. {SPEEDUP_MAX:g}") from None
    if not 0 <= args.instance <= MAX_INSTANCE:
        raise UsageError(f"--instance {args.instance}: expected 0 .. {MAX_INSTANCE} "
                         "(SYSID_THISMAV is the instance + 1)")
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed}: expected an integer >= 0")
    if args.duration is not None and not 0 <= args.duration < math.inf:
        raise UsageError(f"--duration {args.duration:g}: expected a finite number of seconds >= 0")


def _check_state_dir(state_dir: Path) -> None:
    """The state directory is a directory we can write (tried with a scratch file)."""
    if state_dir.exists() and not state_dir.is_dir():
        raise UsageError(f"--state-dir {state_dir}: not a directory")
    for name, want_dir in (("eeprom.parm", False), ("logs", True)):
        entry = state_dir / name
        if entry.exists() and entry.is_dir() != want_dir:
            raise UsageError(f"--state-dir {state_dir}: {entry} is not a "
                             f"{'directory' if want_dir else 'regular file'}")
    try:
        state_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=state_dir):
            pass
    except OSError as exc:
        raise UsageError(f"--state-dir {state_dir}: cannot write there ({exc.strerror or exc})") from None


def _check_defaults(paths: list[Path]) -> None:
    """Parse every defaults file against the real table, before anything is written."""
    table = ParamTable(all_param_defs(SIM_PARAMS))
    table.add_checks(all_param_checks())
    for path in paths:
        if not path.is_file():
            raise UsageError(f"{path}:0: no such parameter file")
        try:
            parse_param_file(path)
            table.load_defaults(path)
        except ParamFileError as exc:
            raise UsageError(str(exc)) from None


def _signing_key(state_dir: Path, key_file: str | None) -> tuple[SigningStore, StoredKey | None]:
    """The store, and the key to write to it (from ``--signing-key``), checked before anything is written.

    Without ``--signing-key`` the stored key must be readable: a vehicle must
    not start unlocked because its key file was damaged.
    """
    store = SigningStore(state_dir / KEY_FILE)
    try:
        stored = store.load()
    except SigningKeyError as exc:
        if key_file is None:
            raise UsageError(f"{exc} (remove it, or give --signing-key)") from None
        stored = None
    if key_file is None:
        return store, None
    try:
        key = read_key_file(Path(key_file))
    except SigningKeyError as exc:
        raise UsageError(f"--signing-key {exc}") from None
    return store, StoredKey(key, 0 if stored is None else stored.timestamp)


def build(argv: list[str]) -> tuple[Simulation, dict[str, list[str]], float | None]:
    """Check the arguments, open everything; returns the simulation, READY fields and duration."""
    args = _parser().parse_args(argv)
    _check_numbers(args)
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
    try:
        tcp_host, tcp_port = parse_host_port(args.tcp or _offset("127.0.0.1:5760", offset), f"--tcp {args.tcp!r}")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    tcp_url = f"tcp:{tcp_host}:{tcp_port}"
    out_urls = ([] if args.no_out else [_offset("udpout:127.0.0.1:14550", offset)]) + list(args.out)
    state_dir = Path(args.state_dir)
    _check_state_dir(state_dir)
    signing_store, new_key = _signing_key(state_dir, args.signing_key)

    web = _start_web(args.web) if args.web is not None else None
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
    if new_key is not None:
        try:
            signing_store.save(new_key)
        except OSError as exc:
            for ep in endpoints:
                ep.close()
            station.close()
            raise UsageError(f"{signing_store.path}: cannot store the signing key ({exc.strerror or exc})") from None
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
    if web is not None:
        sim.web = web
        ready["web"] = [web.address]
    return sim, ready, args.duration


def _start_web(text: str) -> WebServer:
    """The live view's server (sitl/web.py; plotly from the `web` extra), listening."""
    try:
        host, port = parse_host_port(text, f"--web {text!r}")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        from sitl.web import LiveFeed, WebServer
        return WebServer(host, port, LiveFeed())
    except (OSError, ImportError) as exc:
        raise UsageError(f"--web {text!r}: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    """Entry point of `hytaq-sitl`."""
    try:
        sim, ready, duration = build(sys.argv[1:] if argv is None else argv)
    except UsageError as exc:
        # One line, whatever the arguments hold (one may contain a newline).
        print(f"hytaq-sitl: error: {exc}".replace("\n", "\\n"), file=sys.stderr)
        return 2
    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    fields = [f"{key}={value}" for key, values in ready.items() for value in values]
    print("READY " + " ".join(fields), flush=True)
    _say(f"hytaq-sitl: SYSID {sim.firmware.params.values['SYSID_THISMAV']}, "
         f"speedup {sim.firmware.params.values['SIM_SPEEDUP']:g}, state in {sim.options.state_dir}")
    try:
        sim.run(duration, should_stop=lambda: stop["flag"])
    finally:
        _shut_down(sim)
    return 0


def _say(text: str) -> None:
    """A line on stderr for the operator; a stderr that cannot be written (full disk) is not fatal."""
    try:
        print(text, file=sys.stderr, flush=True)
    except OSError:
        pass


def _shut_down(sim: Simulation) -> None:
    """Flush the log, save the parameters and close the links; the exit stays clean whatever the disk does."""
    sim.close()
    if sim.web is not None:
        sim.web.close()
    ports: list[Endpoint | StationPort] = [port for port in sim.hal.gcs_ports if isinstance(port, Endpoint)]
    if sim.radio is not None:
        ports.append(sim.radio.port)
    for port in ports:
        try:
            port.close()
        except OSError:
            pass
    error = sim.firmware.param_store.error
    if error is not None:
        _say(f"hytaq-sitl: parameters not saved: {error}")
    _say(_summary(sim))


def _summary(sim: Simulation) -> str:
    """What the links carried and dropped, for the operator (stderr, at exit)."""
    lines = [f"hytaq-sitl: stopped at {sim.time_s:.2f} simulated s"]
    gcs = sim.firmware.gcs
    for n, st in enumerate(gcs.stats):
        dropped = ", ".join(f"{k} {v}" for k, v in st.dropped.items() if v) or "none"
        thinned = gcs.schedule(gcs.channels[n]).thinned
        lines.append(f"  mavlink channel {n}: {st.rx_frames} frames in, {st.tx_frames} out "
                     f"({st.tx_dropped} not sent, {thinned} stream messages thinned); input dropped: {dropped}")
    lines += [f"  channel {sim.hal.gcs_ports.index(port)} {port.summary()}" for port in sim.serial_ports]
    if sim.radio is not None:
        r = sim.radio.stats
        bad = ", ".join(f"{k} {v}" for k, v in r["bad_frames"].items() if v) or "none"
        lines.append(f"  radio: {r['records_sent']} records sent, {r['records_dropped_full']} dropped (link full), "
                     f"{r['records_lost']} lost on the air; {r['tx_requests']} station transmit requests "
                     f"({r['to_vehicle_dropped_bytes']} bytes dropped, vehicle buffer full), "
                     f"{r['at_commands']} AT commands, {r['replies_dropped']} replies dropped (link full); "
                     f"bad input: {bad}")
    return "\n".join(lines)
