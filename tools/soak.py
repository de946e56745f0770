#!/usr/bin/env python3
"""Soak: the real hytaq-sitl for a long simulated time with clients attached.

The emulator runs ``--duration`` simulated seconds (default one hour) at
``--speedup`` (default 0, as fast as it goes) flying and rolling an RC file
looped end to end (default ``examples/demo_mission.csv``: take off, hold,
land into rolling, turn, brake, disarm, again and again; the battery
failsafes are off so that every cycle flies). Attached all the time:

- a MAVLink TCP client (pymavlink encoding) that, by the vehicle's clock,
  sends a HEARTBEAT and asks for all streams at 10 Hz every second, reads
  a parameter every 2 s and the whole parameter list every 60 s;
- a UDP listener the emulator sends to (``--out udpout``);
- the XBee station port over TCP (``--xbee tcp:127.0.0.1:0``), its API
  frames parsed.

Measured: the resident set size (VmRSS in /proc/PID/status) over simulated
time; from the DataFlash log (pymavlink's DFReader), the PM messages (one
per simulated second, loops counted) and the SIM messages (every 40 ms).
Checks: RSS flat (the last quarter's mean within ``--rss-tolerance`` of the
second quarter's), the loops equal to simulated time x SCHED_LOOP_RATE, no
PM missing and no gap in the SIM messages, exit code 0, every client served
(replies to each parameter request, UDP datagrams and radio frames seen).

    python tools/soak.py [--duration 3600] [--speedup 0] [--rc-file FILE]
                         [--param 'SCHED_LOOP_RATE 400'] [--keep DIR]

Prints a JSON summary; exit 0 if every check passed, 1 if one failed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pymavlink import DFReader  # type: ignore[import-untyped]
from pymavlink.dialects.v20 import ardupilotmega as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hytaq_fw.gcs.channel import DROP_REASONS, FrameParser  # noqa: E402
from sitl.main import DEFAULT_PARAMS  # noqa: E402
from sitl.radio.api_frames import FrameParser as XbeeParser  # noqa: E402
from sitl.resources import EXAMPLES, data_path  # noqa: E402
from sitl.simulation import SIM_LOG_PERIOD_US  # noqa: E402
from sitl.vehicle_handle import SitlProcess  # noqa: E402

HYTAQ_SITL = Path(sys.executable).with_name("hytaq-sitl")
PM_PERIOD_US = 1_000_000
#: Seconds of simulated time between the end of the RC file and its next loop.
LOOP_PAUSE_S = 4.0
#: The battery failsafes and the arming voltage off: every cycle of the hour arms and flies.
SOAK_PARAMS = "BATT_FS_LOW_ACT 0\nBATT_FS_CRT_ACT 0\nBATT_LOW_VOLT 0\nBATT_CRT_VOLT 0\n"
M = mavlink


@dataclass
class Clients:
    """What the attached clients saw."""

    tcp_messages: int = 0
    param_requests: int = 0
    param_replies: int = 0
    param_list_requests: int = 0
    udp_datagrams: int = 0
    xbee_frames: int = 0
    last_sim_s: float = 0.0
    rss_samples: list[tuple[float, int]] = field(default_factory=list)  # (simulated s, kB)


def looped_rc(source: Path, duration_s: float) -> str:
    """The CSV file `source` repeated end to end until `duration_s` (times offset)."""
    lines = source.read_text().splitlines()
    header_at = next(i for i, line in enumerate(lines) if line.startswith("time_s"))
    rows = [line for line in lines[header_at + 1:] if line.strip() and not line.lstrip().startswith("#")]
    period_s = float(rows[-1].split(",", 1)[0]) + LOOP_PAUSE_S
    out = [lines[header_at]]
    k = 0
    while k * period_s < duration_s:
        for row in rows:
            t, rest = row.split(",", 1)
            out.append(f"{float(t) + k * period_s:.3f},{rest}")
        k += 1
    return "\n".join(out) + "\n"


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


class TcpClient:
    """A ground station on the MAVLink TCP port: heartbeats, stream and parameter requests."""

    def __init__(self, address: tuple[str, int], seen: Clients) -> None:
        self.sock = socket.create_connection(address, timeout=10.0)
        self.sock.setblocking(False)
        self.mav = M.MAVLink(None, 255, M.MAV_COMP_ID_MISSIONPLANNER)
        self.parser = FrameParser(M.MAVLink(None, 255, M.MAV_COMP_ID_MISSIONPLANNER), dict.fromkeys(DROP_REASONS, 0))
        self.seen = seen
        self.next_heartbeat = self.next_param = self.next_list = 0.0
        self.closed = False

    def send(self, msg: Any) -> None:
        try:
            self.sock.sendall(msg.pack(self.mav))
        except (BlockingIOError, InterruptedError):
            pass  # the vehicle is not reading: it will hear the next one
        except OSError:
            self.closed = True  # the vehicle stopped (its --duration is over)

    def poll(self) -> None:
        """Send what is due by the vehicle's clock (its latest time_boot_ms), read what came."""
        now = self.seen.last_sim_s
        if self.closed:
            return
        if now >= self.next_heartbeat:
            self.next_heartbeat = now + 1.0
            self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
            self.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1))
        if now >= self.next_param:
            self.next_param = now + 2.0
            self.send(M.MAVLink_param_request_read_message(1, 1, b"SCHED_LOOP_RATE", -1))
            self.seen.param_requests += 1
        if now >= self.next_list:
            self.next_list = now + 60.0
            self.send(M.MAVLink_param_request_list_message(1, 1))
            self.seen.param_list_requests += 1
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                data = b""
            if not data:
                self.closed = True
                return
            for msg in self.parser.feed(data):
                self.seen.tcp_messages += 1
                kind = msg.get_type()
                if kind == "PARAM_VALUE" and getattr(msg, "param_id", "") == "SCHED_LOOP_RATE":
                    self.seen.param_replies += 1
                boot_ms = getattr(msg, "time_boot_ms", None)
                if boot_ms is not None:
                    self.seen.last_sim_s = max(self.seen.last_sim_s, boot_ms / 1000.0)


def drain_udp(sock: socket.socket, seen: Clients) -> None:
    while True:
        try:
            sock.recv(65536)
        except (BlockingIOError, InterruptedError, ConnectionError):
            return
        seen.udp_datagrams += 1


def drain_xbee(sock: socket.socket, parser: XbeeParser, seen: Clients) -> None:
    while True:
        try:
            data = sock.recv(65536)
        except (BlockingIOError, InterruptedError, ConnectionError):
            return
        if not data:
            return
        seen.xbee_frames += len(parser.feed(data, time.monotonic()))


def read_log(path: Path) -> dict[str, Any]:
    """PM and SIM figures of the DataFlash log."""
    log = DFReader.DFReader_binary(str(path), zero_time_base=True)
    pm_times: list[int] = []
    loops = 0
    rates: set[int] = set()
    sim_times: list[int] = []
    arms = 0
    top_m = rolling_s = 0.0
    while True:
        msg = log.recv_match(type=["PM", "SIM", "ARM"])
        if msg is None:
            break
        kind = msg.get_type()
        if kind == "PM":
            pm_times.append(msg.TimeUS)
            loops += msg.NL
            rates.add(msg.LR)
        elif kind == "SIM":
            sim_times.append(msg.TimeUS)
            top_m = max(top_m, -msg.PD)
            if msg.Gnd and math.hypot(msg.VN, msg.VE) > 0.5:
                rolling_s += SIM_LOG_PERIOD_US / 1e6
        elif msg.ArmState:
            arms += 1
    pm_gaps = [b - a for a, b in zip(pm_times, pm_times[1:]) if b - a != PM_PERIOD_US]
    sim_gaps = [b - a for a, b in zip(sim_times, sim_times[1:]) if b - a != SIM_LOG_PERIOD_US]
    return {
        "pm_count": len(pm_times), "pm_first_us": pm_times[0] if pm_times else None,
        "pm_last_us": pm_times[-1] if pm_times else None, "pm_irregular_gaps_us": pm_gaps[:10],
        "loops_logged": loops, "loop_rates_hz": sorted(rates),
        "sim_count": len(sim_times), "sim_irregular_gaps_us": sim_gaps[:10],
        "arms": arms, "highest_m": round(top_m, 2), "rolling_s": round(rolling_s, 1),
    }


def quarter_means(samples: list[tuple[float, int]], duration_s: float) -> list[float | None]:
    """Mean RSS (kB) of each quarter of the simulated time."""
    out: list[float | None] = []
    for q in range(4):
        inside = [kb for t, kb in samples if q * duration_s / 4 <= t < (q + 1) * duration_s / 4]
        out.append(sum(inside) / len(inside) if inside else None)
    return out


def soak(duration_s: float, speedup: float, rc_file: Path, state_dir: Path, rss_tolerance: float,
         params: tuple[str, ...] = ()) -> dict[str, Any]:
    """Run the soak in `state_dir` (`params`: extra ``NAME VALUE`` defaults lines); the summary."""
    seen = Clients()
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    udp.setblocking(False)
    state_dir.mkdir(parents=True, exist_ok=True)
    (state_dir / "rc.csv").write_text(looped_rc(rc_file, duration_s))
    (state_dir / "soak.parm").write_text(SOAK_PARAMS + "".join(f"{line}\n" for line in params))
    args = ["--speedup", f"{speedup:g}", "--duration", f"{duration_s:g}", "--tcp", "127.0.0.1:0", "--no-out",
            "--out", f"udpout:127.0.0.1:{udp.getsockname()[1]}", "--xbee", "tcp:127.0.0.1:0",
            "--rc-file", str(state_dir / "rc.csv"), "--defaults", str(DEFAULT_PARAMS),
            "--defaults", str(state_dir / "soak.parm")]
    started = time.monotonic()
    proc = SitlProcess(args, state_dir, command=[str(HYTAQ_SITL)])
    xbee = xbee_parser = None
    try:
        host, port = proc.ready["tcp"][0].rsplit(":", 1)
        tcp = TcpClient((host, int(port)), seen)
        xbee_host, xbee_port = proc.ready["xbee"][0].removeprefix("tcp:").rsplit(":", 1)
        xbee = socket.create_connection((xbee_host, int(xbee_port)), timeout=10.0)
        xbee.setblocking(False)
        xbee_parser = XbeeParser(escaped=True)
        next_rss = 0.0
        while proc.alive():
            now = time.monotonic()
            tcp.poll()
            drain_udp(udp, seen)
            drain_xbee(xbee, xbee_parser, seen)
            if now >= next_rss:
                next_rss = now + 0.25
                kb = rss_kb(proc.proc.pid)
                if kb is not None:
                    seen.rss_samples.append((seen.last_sim_s, kb))
            time.sleep(0.01)  # the clients' own pace, in wall time: nothing here waits on the vehicle
        code = proc.wait(30.0)
    finally:
        proc.kill()
        udp.close()
        if xbee is not None:
            xbee.close()
    wall_s = time.monotonic() - started
    log_path = proc.log_path
    figures = read_log(log_path) if log_path is not None and log_path.exists() else {}
    loop_rate = figures.get("loop_rates_hz", [0])[-1] if figures.get("loop_rates_hz") else 0
    pm_last_s = (figures.get("pm_last_us") or 0) / 1e6
    quarters = quarter_means(seen.rss_samples, duration_s)
    rss_change = (quarters[3] / quarters[1] - 1.0) if quarters[1] and quarters[3] else None
    checks = {
        "exit_code_0": code == 0,
        "rss_flat": rss_change is not None and abs(rss_change) <= rss_tolerance,
        "one_loop_rate": len(figures.get("loop_rates_hz", [])) == 1,
        # The clock steps before each loop, so T x rate loops have run by the PM
        # at time T; each PM counts the loops before its own tick (the next one counts it).
        "loops_equal_time_x_rate": figures.get("loops_logged") == round(pm_last_s * loop_rate) - 1,
        "every_pm_present": figures.get("pm_count") == int(duration_s) and not figures.get("pm_irregular_gaps_us"),
        "sim_messages_without_gaps": (figures.get("sim_count", 0) >= int(duration_s * 1e6 / SIM_LOG_PERIOD_US) - 1
                                      and not figures.get("sim_irregular_gaps_us")),
        # The last request may reach the vehicle just as it stops.
        "param_requests_answered": seen.param_requests > 0 and seen.param_replies >= seen.param_requests - 1,
        "udp_listener_fed": seen.udp_datagrams > 0,
        "xbee_frames_received": seen.xbee_frames > 0,
        "flew_and_rolled": figures.get("highest_m", 0) > 1.0 and figures.get("rolling_s", 0) > 0,
    }
    return {
        "simulated_s": duration_s, "speedup": speedup, "wall_s": round(wall_s, 1),
        "rss_kb_quarter_means": [None if q is None else round(q) for q in quarters],
        "rss_kb_min_max": [min(kb for _, kb in seen.rss_samples), max(kb for _, kb in seen.rss_samples)]
        if seen.rss_samples else None,
        "rss_change_last_vs_second_quarter": None if rss_change is None else round(rss_change, 4),
        "loop_rate_hz": loop_rate, "log": figures,
        "clients": {k: v for k, v in asdict(seen).items() if k != "rss_samples"},
        "rss_samples": len(seen.rss_samples), "checks": checks, "ok": all(checks.values()),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=3600.0, help="simulated seconds (default 3600)")
    p.add_argument("--speedup", type=float, default=0.0, help="hytaq-sitl --speedup (default 0)")
    p.add_argument("--rc-file", type=Path, default=data_path(EXAMPLES, "demo_mission.csv"),
                   help="CSV RC file looped end to end (default examples/demo_mission.csv)")
    p.add_argument("--rss-tolerance", type=float, default=0.05, help="allowed RSS change, a fraction (default 0.05)")
    p.add_argument("--param", action="append", default=[], metavar="'NAME VALUE'",
                   help="an extra parameter default, e.g. 'SCHED_LOOP_RATE 400' (repeatable)")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR", help="state directory to keep (log, stderr)")
    args = p.parse_args(argv)
    if not (args.duration >= 8 and args.duration < float("inf")):
        p.error("--duration must be a finite number of seconds >= 8")
    if args.keep is not None:
        summary = soak(args.duration, args.speedup, args.rc_file, args.keep, args.rss_tolerance, tuple(args.param))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            summary = soak(args.duration, args.speedup, args.rc_file, Path(tmp), args.rss_tolerance,
                           tuple(args.param))
    print(json.dumps(summary, indent=2))
    return 0 if summary["ok"] else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
