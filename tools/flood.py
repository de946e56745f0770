#!/usr/bin/env python3
"""Flood a running hytaq-sitl with hostile MAVLink input and measure what it costs.

A monitor connects to the vehicle's TCP server and records every HEARTBEAT
(wall time, and simulated time from the latest ``time_boot_ms`` the vehicle
sent). Each flood is then sent from its own socket, as fast as the kernel
takes it, bounded in bytes and in seconds:

- ``tcp-fe``: 1 MiB of 0xFE bytes over TCP;
- ``tcp-fdff00``: 3 MB of ``FD FF 00`` over TCP;
- ``tcp-fe83``: 1 MiB of ``FE 83`` (a checksum to compute at every other byte);
- ``tcp-absurd``: 2 MB of checksum-valid frames of no use (ENCAPSULATED_DATA,
  an unknown command, a request for a parameter that does not exist);
- ``udp-burst``: 2 MB of 0xFE and random bytes in 1400-byte datagrams to the
  vehicle's ``udpin`` endpoint (start it with ``--out udpin:127.0.0.1:PORT``).

After each flood a PARAM_REQUEST_READ goes out on the monitor link (a ground
station beside the flood) and, for TCP, on the flooding connection itself
(behind whatever of the flood the vehicle has not read yet); the reply time
is reported. Per flood: bytes sent, the longest HEARTBEAT gap from the
flood's start until two seconds after the replies, in wall and simulated
seconds. Traffic goes only to 127.0.0.1.

    python tools/flood.py --tcp 127.0.0.1:5760 [--udp 127.0.0.1:14560] [--json]

Exit codes: 0 done; 1 a criterion failed (a heartbeat gap over 1.5 s of wall
time, or a request unanswered within 1 s on the monitor link); 2 the vehicle
cannot be reached.
"""

from __future__ import annotations

import argparse
import json
import random
import select
import socket
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sitl.endpoints import parse_host_port  # noqa: E402

M = mavlink
#: Each link asks for its own parameter: every TCP client sees every reply.
MONITOR_PARAM = "SYSID_THISMAV"
FLOOD_LINK_PARAM = "SCHED_LOOP_RATE"
MAX_FLOOD_BYTES = 8 * 1024 * 1024
MAX_GAP_WALL_S = 1.5
MAX_REPLY_S = 1.0


@dataclass
class Figures:
    """What one flood cost the vehicle."""

    flood: str
    bytes_sent: int = 0
    send_wall_s: float = 0.0
    max_heartbeat_gap_wall_s: float = 0.0
    max_heartbeat_gap_sim_s: float = 0.0
    heartbeats: int = 0
    window_wall_s: float = 0.0
    window_sim_s: float = 0.0
    reply_monitor_s: float | None = None
    reply_flood_link_s: float | None = None
    notes: list[str] = field(default_factory=list)


class Link:
    """A MAVLink connection read without blocking, timing what arrives."""

    def __init__(self, sock: socket.socket, sysid: int, param: str) -> None:
        self.sock = sock
        self.param = param
        sock.setblocking(False)
        self.mav = M.MAVLink(None, sysid, 190)
        self.mav.robust_parsing = True
        self.sim_ms = 0
        self.heartbeats: list[tuple[float, int]] = []  # (wall s, simulated ms)
        self.param_values: list[float] = []  # wall times of PARAM_VALUE for `param`

    def poll(self) -> None:
        """Take what the socket has."""
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            if not data:
                raise ConnectionError("the vehicle closed the connection")
            now = time.monotonic()
            for msg in self.mav.parse_buffer(data) or []:
                kind = msg.get_type()
                if kind == "BAD_DATA":
                    continue
                stamp = getattr(msg, "time_boot_ms", None)
                if isinstance(stamp, int):
                    self.sim_ms = max(self.sim_ms, stamp)
                if (isinstance(msg, M.MAVLink_heartbeat_message) and msg.get_srcComponent() == 1
                        and msg.type != M.MAV_TYPE_GCS):
                    self.heartbeats.append((now, self.sim_ms))
                elif isinstance(msg, M.MAVLink_param_value_message) and msg.param_id == self.param:
                    self.param_values.append(now)

    def ask_param(self) -> float:
        """Send a PARAM_REQUEST_READ for `param`; returns when (wall s)."""
        sent_at = time.monotonic()
        self.send(M.MAVLink_param_request_read_message(0, 0, self.param.encode(), -1))
        return sent_at

    def send(self, msg: Any) -> None:
        self.sock.setblocking(True)
        try:
            self.sock.sendall(msg.pack(self.mav))
        finally:
            self.sock.setblocking(False)


def floods(rng: random.Random) -> dict[str, tuple[str, bytes]]:
    """Each flood's transport and bytes."""
    enc = M.MAVLink(None, 66, 66)
    useless = [
        M.MAVLink_encapsulated_data_message(0, bytes(rng.randrange(256) for _ in range(253))).pack(enc),
        M.MAVLink_command_long_message(1, 1, 64999, 0, 1, 2, 3, 4, 5, 6, 7).pack(enc),
        M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1).pack(enc),
    ]
    absurd = bytearray()
    while len(absurd) < 2_000_000:
        absurd += useless[rng.randrange(len(useless))]
    udp = bytearray()
    while len(udp) < 2_000_000:
        udp += b"\xfe" * 1400 if rng.random() < 0.5 else bytes(rng.randrange(256) for _ in range(1400))
    return {
        "tcp-fe": ("tcp", b"\xfe" * (1 << 20)),
        "tcp-fdff00": ("tcp", b"\xfd\xff\x00" * 1_000_000),
        "tcp-fe83": ("tcp", b"\xfe\x83" * (1 << 19)),
        "tcp-absurd": ("tcp", bytes(absurd)),
        "udp-burst": ("udp", bytes(udp)),
    }


def loopback(text: str, what: str) -> tuple[str, int]:
    host, port = parse_host_port(text, what)
    if not host.startswith("127."):
        raise ValueError(f"{what} {text!r}: only 127.0.0.1 (this tool floods loopback only)")
    return host, port


def pump(links: list[Link], seconds: float) -> None:
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        select.select([link.sock for link in links], [], [], min(left, 0.05))
        for link in links:
            link.poll()


def wait_reply(link: Link, others: list[Link], sent_at: float, timeout_s: float) -> float | None:
    """Seconds until `link` got the PARAM_VALUE asked at `sent_at`, or None."""
    end = sent_at + timeout_s
    while time.monotonic() < end:
        pump([link, *others], 0.02)
        replies = [t for t in link.param_values if t >= sent_at]
        if replies:
            return replies[0] - sent_at
    return None


def run_flood(name: str, kind: str, data: bytes, monitor: Link, tcp: tuple[str, int],
              udp: tuple[str, int] | None, max_send_s: float) -> Figures:
    fig = Figures(name)
    if kind == "udp" and udp is None:
        fig.notes.append("skipped: no --udp endpoint given")
        return fig
    data = data[:MAX_FLOOD_BYTES]
    beats_before = len(monitor.heartbeats)
    start = time.monotonic()
    start_sim_ms = monitor.sim_ms
    flood_link = None
    if kind == "tcp":
        sock = socket.create_connection(tcp, timeout=5.0)
        flood_link = Link(sock, 67, FLOOD_LINK_PARAM)
        sock.setblocking(False)
    else:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
    try:
        view = memoryview(data)
        sent = 0
        deadline = start + max_send_s
        while sent < len(data) and time.monotonic() < deadline:
            select.select([monitor.sock], [sock], [], 0.05)
            monitor.poll()
            if flood_link is not None:
                flood_link.poll()  # replies to the flood must not fill the vehicle's buffers
            try:
                if kind == "tcp":
                    sent += sock.send(view[sent:sent + 65536])
                else:
                    assert udp is not None
                    sent += sock.sendto(view[sent:sent + 1400], udp)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError as exc:  # a full socket buffer for UDP, or the vehicle gone
                if kind == "udp":
                    continue
                fig.notes.append(f"send stopped: {exc}")
                break
        fig.bytes_sent = sent
        fig.send_wall_s = time.monotonic() - start
        if sent < len(data):
            fig.notes.append(f"stopped after {max_send_s:g} s")
        others = [flood_link] if flood_link is not None else []
        fig.reply_monitor_s = wait_reply(monitor, others, monitor.ask_param(), 30.0)
        if flood_link is not None:
            fig.reply_flood_link_s = wait_reply(flood_link, [monitor], flood_link.ask_param(), 60.0)
        pump([monitor, *others], 2.0)
    finally:
        sock.close()
    beats = [(start, start_sim_ms)]
    beats += monitor.heartbeats[beats_before:]
    beats.append((time.monotonic(), monitor.sim_ms))
    fig.heartbeats = len(monitor.heartbeats) - beats_before
    fig.window_wall_s = beats[-1][0] - start
    fig.window_sim_s = (beats[-1][1] - start_sim_ms) / 1000.0
    fig.max_heartbeat_gap_wall_s = max(b[0] - a[0] for a, b in zip(beats, beats[1:]))
    fig.max_heartbeat_gap_sim_s = max(b[1] - a[1] for a, b in zip(beats, beats[1:])) / 1000.0
    return fig


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tcp", default="127.0.0.1:5760", help="the vehicle's TCP server (default 127.0.0.1:5760)")
    parser.add_argument("--udp", default=None, help="the vehicle's udpin endpoint, for the UDP flood")
    parser.add_argument("--only", action="append", default=[], help="run only this flood (repeatable)")
    parser.add_argument("--max-send-s", type=float, default=30.0, help="longest time spent sending one flood (s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random bytes")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    try:
        tcp = loopback(args.tcp, "--tcp")
        udp = loopback(args.udp, "--udp") if args.udp else None
        monitor = Link(socket.create_connection(tcp, timeout=5.0), 255, MONITOR_PARAM)
    except (ValueError, OSError) as exc:
        print(f"flood: {exc}", file=sys.stderr)
        return 2
    all_floods = floods(random.Random(args.seed))
    unknown = [name for name in args.only if name not in all_floods]
    if unknown:
        print(f"flood: unknown flood {unknown[0]!r} ({', '.join(all_floods)})", file=sys.stderr)
        return 2
    results = []
    try:
        monitor.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        pump([monitor], 2.5)
        if not monitor.heartbeats:
            print("flood: no HEARTBEAT from the vehicle in 2.5 s", file=sys.stderr)
            return 2
        for name, (kind, data) in all_floods.items():
            if args.only and name not in args.only:
                continue
            fig = run_flood(name, kind, data, monitor, tcp, udp, args.max_send_s)
            results.append(fig)
            if not args.json:
                print(f"{fig.flood:11s} {fig.bytes_sent:9d} B in {fig.send_wall_s:5.2f} s; "
                      f"longest HEARTBEAT gap {fig.max_heartbeat_gap_wall_s:.2f} s wall, "
                      f"{fig.max_heartbeat_gap_sim_s:.2f} s simulated; {fig.window_sim_s:.1f} simulated s "
                      f"in {fig.window_wall_s:.1f} wall s; PARAM_REQUEST_READ answered in "
                      f"{_seconds(fig.reply_monitor_s)} (monitor), {_seconds(fig.reply_flood_link_s)} "
                      f"(flooding link){'; ' + '; '.join(fig.notes) if fig.notes else ''}", flush=True)
    except ConnectionError as exc:
        print(f"flood: {exc}", file=sys.stderr)
        return 2
    finally:
        monitor.sock.close()
    if args.json:
        print(json.dumps([asdict(f) for f in results], indent=2))
    failed = [f for f in results if f.bytes_sent and (
        f.max_heartbeat_gap_wall_s > MAX_GAP_WALL_S or f.reply_monitor_s is None or f.reply_monitor_s > MAX_REPLY_S)]
    return 1 if failed else 0


def _seconds(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f} s"


if __name__ == "__main__":
    sys.exit(main())
