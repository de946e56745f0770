"""The real `hytaq-sitl` process and a plain pymavlink link to it, for end-to-end tests.

`Sitl(state_dir, *args)` starts the console script on free ports (MAVLink TCP
on 127.0.0.1:0, no UDP output, no radio, no log unless asked), reads its READY
line and stops it with SIGTERM (expecting exit code 0).

`Link(url)` is a single-threaded pymavlink client that sends nothing on its
own (no automatic heartbeats: a test controls exactly what the vehicle hears)
and follows the vehicle's clock from the timestamps of its messages, so that
waits count simulated seconds whatever the speedup; a wall-clock guard
catches a stalled vehicle.
"""

from __future__ import annotations

import math
import socket
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.modes import MODE_NAMES
from sitl.vehicle_handle import SitlProcess

M = mavlink
HYTAQ_SITL = Path(sys.executable).with_name("hytaq-sitl")
GCS_SYSID = 255
GCS_COMPID = M.MAV_COMP_ID_MISSIONPLANNER
MODES = {name: number for number, name in MODE_NAMES.items()}
# Messages whose time_usec is the vehicle's time since boot.
_USEC_CLOCKED = {"RAW_IMU", "GPS_RAW_INT", "SERVO_OUTPUT_RAW", "WHEEL_DISTANCE"}
STATUSTEXT_LEN = 50
_PARAM_TYPES = {"REAL32": M.MAV_PARAM_TYPE_REAL32, "INT8": M.MAV_PARAM_TYPE_INT8,
                "INT16": M.MAV_PARAM_TYPE_INT16, "INT32": M.MAV_PARAM_TYPE_INT32}


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port nobody uses on 127.0.0.1 right now (UDP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_in_use(port: int, kind: int) -> bool:
    """Whether `port` on 127.0.0.1 is taken (TCP: SOCK_STREAM, UDP: SOCK_DGRAM)."""
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


class Sitl(SitlProcess):
    """One `hytaq-sitl` process with the end-to-end tests' defaults; `args` come after them."""

    def __init__(self, state_dir: Path, *args: str, speedup: float = 0.0, tcp: str | None = "127.0.0.1:0",
                 no_out: bool = True, log: bool = False, ready_timeout_s: float = 20.0) -> None:
        argv = ["--speedup", f"{speedup:g}", "--xbee", "none"]
        if tcp is not None:
            argv += ["--tcp", tcp]
        if no_out:
            argv.append("--no-out")
        if not log:
            argv.append("--no-log")
        super().__init__([*argv, *args], state_dir, ready_timeout_s=ready_timeout_s, command=[str(HYTAQ_SITL)])

    def __enter__(self) -> Sitl:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def sim_time_s(msg: Any) -> float | None:
    """The vehicle's time since boot carried by `msg`, if it carries one."""
    boot_ms = getattr(msg, "time_boot_ms", None)
    if boot_ms is not None:
        return boot_ms * 1e-3
    if msg.get_type() in _USEC_CLOCKED:
        return msg.time_usec * 1e-6
    return None


class Link:
    """A pymavlink client of the vehicle that sends only what the test asks for."""

    def __init__(self, url: str, source_system: int = GCS_SYSID, source_component: int = GCS_COMPID,
                 sysid: int | None = None, wall_timeout_s: float = 30.0,
                 first_heartbeat: bool = True) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                               source_component=source_component,
                                               dialect="ardupilotmega", autoreconnect=False)
        self.sysid = sysid
        self.sim_s = -1.0  # the vehicle's time since boot, as last seen
        self.elapsed_s = 0.0  # simulated time seen go by, across reboots
        self.reboots = 0
        self.wall_timeout_s = wall_timeout_s
        self.pending: list[Any] = []
        self._chunks: dict[int, list[str]] = {}
        if first_heartbeat:
            self.wait("HEARTBEAT", sim_timeout_s=None, keep=True)

    # ---- receiving -------------------------------------------------------------------
    def _note(self, msg: Any) -> None:
        assert msg.get_type() != "BAD_DATA", f"vehicle sent bad data: {msg}"
        if self.sysid is None and msg.get_srcComponent() == 1:
            self.sysid = msg.get_srcSystem()
        if msg.get_type() == "STATUSTEXT":
            self._join_statustext(msg)
        t = sim_time_s(msg)
        if t is not None:
            if self.sim_s >= 0:
                if t < self.sim_s - 0.5:
                    self.reboots += 1
                    self.elapsed_s += t
                elif t > self.sim_s:
                    self.elapsed_s += t - self.sim_s
            self.sim_s = t

    def _join_statustext(self, msg: Any) -> None:
        """Set `msg.full`: the whole text on its last chunk (MAVLink 2 id/chunk_seq), else None."""
        if not msg.id:
            msg.full = msg.text
            return
        chunks = self._chunks.setdefault(msg.id, [])
        chunks.append(msg.text)
        msg.full = None
        if len(msg.text.encode()) < STATUSTEXT_LEN:
            msg.full = "".join(self._chunks.pop(msg.id))

    def recv(self, wall_timeout_s: float = 0.2) -> Any | None:
        """The next message from the vehicle (None if none came in time; 0: only one already here)."""
        if self.pending:
            return self.pending.pop(0)
        if wall_timeout_s > 0:
            msg = self.conn.recv_match(blocking=True, timeout=wall_timeout_s)
        else:
            msg = self.conn.recv_match(blocking=False)
        if msg is not None:
            self._note(msg)
        return msg

    def wait(self, mtype: str | Iterable[str], cond: Callable[[Any], bool] | None = None,
             sim_timeout_s: float | None = 5.0, keep: bool = False) -> Any:
        """The first message of `mtype` satisfying `cond` within `sim_timeout_s` simulated s.

        What was already received counts as on time: the timeout runs from
        the first moment nothing more is waiting to be read, so a client that
        lags the vehicle does not time out on old messages. Other messages are
        dropped unless `keep` (then they stay queued for later).
        """
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        start_s = None
        wall_end = time.monotonic() + self.wall_timeout_s
        kept = []
        queued, self.pending = self.pending, []
        try:
            while True:
                if queued:
                    msg = queued.pop(0)
                else:
                    msg = self.recv(0.0 if start_s is None else 0.2)
                    if msg is None and start_s is None:
                        start_s = self.elapsed_s
                        continue
                if msg is not None:
                    if msg.get_type() in types and (cond is None or cond(msg)):
                        return msg
                    if keep:
                        kept.append(msg)
                if (sim_timeout_s is not None and start_s is not None
                        and self.elapsed_s - start_s > sim_timeout_s):
                    raise AssertionError(f"no {sorted(types)} within {sim_timeout_s} simulated s")
                assert time.monotonic() < wall_end, f"no {sorted(types)} within {self.wall_timeout_s} wall s"
        finally:
            self.pending = kept + queued + self.pending

    def drain(self) -> list[Any]:
        """Everything received and not yet read (queued messages included)."""
        out, self.pending = self.pending, []
        while (msg := self.recv(0.0)) is not None:
            out.append(msg)
        return out

    def collect(self, sim_s: float) -> list[Any]:
        """Every message of the next `sim_s` simulated seconds."""
        out = list(self.pending)
        self.pending = []
        end = self.elapsed_s + sim_s
        wall_end = time.monotonic() + self.wall_timeout_s
        while self.elapsed_s < end or self.sim_s < 0:
            msg = self.recv()
            if msg is not None:
                out.append(msg)
            assert time.monotonic() < wall_end, "vehicle clock stalled"
        return out

    def sync(self) -> list[Any]:
        """Everything the vehicle sent before it handled what this link sent so far.

        The vehicle handles its input in order, so once the answer to a
        command sent now is in, every earlier message has been handled (and
        answered, if it is answered at all). Needed at --speedup 0, where the
        stream the client reads lags the vehicle.
        """
        self.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYSTEM_TIME, keep=True)
        out, self.pending = self.pending, []
        return out

    def advance(self, sim_s: float) -> None:
        """Let `sim_s` simulated seconds pass (reading and dropping what comes)."""
        self.collect(sim_s)

    def texts(self, msgs: Iterable[Any]) -> list[str]:
        """The complete STATUSTEXTs among `msgs`."""
        return [m.full for m in msgs if m.get_type() == "STATUSTEXT" and m.full is not None]

    def wait_text(self, part: str, sim_timeout_s: float = 5.0, keep: bool = False) -> str:
        """The first complete STATUSTEXT containing `part`."""
        return self.wait("STATUSTEXT", lambda m: m.full is not None and part in m.full,
                         sim_timeout_s, keep).full

    # ---- sending ---------------------------------------------------------------------
    @property
    def mav(self) -> Any:
        """pymavlink's encoder (MAVLink 2 once the vehicle has been heard)."""
        return self.conn.mav

    @property
    def target(self) -> tuple[int, int]:
        return self.sysid or 1, 1

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    def command(self, command: int, *params: float, as_int: bool = False,
                sim_timeout_s: float = 5.0, keep: bool = False) -> Any:
        """Send COMMAND_LONG (or COMMAND_INT) and return its COMMAND_ACK."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if as_int:
            self.mav.command_int_send(*self.target, M.MAV_FRAME_GLOBAL, command, 0, 0, *p[:4],
                                      int(p[4]), int(p[5]), p[6])
        else:
            self.mav.command_long_send(*self.target, command, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == command, sim_timeout_s, keep=keep)

    def set_mode(self, number: int, base_mode: int = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) -> Any:
        return self.command(M.MAV_CMD_DO_SET_MODE, base_mode, number)

    def arm(self, arm: bool = True, force: bool = False) -> Any:
        return self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1 if arm else 0, 21196 if force else 0)

    def param_request(self, name: str = "", index: int = -1, sim_timeout_s: float = 5.0) -> Any:
        """PARAM_REQUEST_READ by name (index -1) or by index; the answer."""
        self.drain()  # a PARAM_VALUE already here answers someone else
        self.mav.param_request_read_send(*self.target, name.encode(), index)
        want = name if index < 0 else None
        return self.wait("PARAM_VALUE", lambda m: (m.param_id == want if want else m.param_index == index),
                         sim_timeout_s)

    def param_set(self, name: str, value: float, ptype: str = "REAL32", keep: bool = False) -> Any:
        """PARAM_SET; the PARAM_VALUE that answers it."""
        self.drain()
        self.mav.param_set_send(*self.target, name.encode(), float(value), _PARAM_TYPES[ptype])
        return self.wait("PARAM_VALUE", lambda m: m.param_id == name, keep=keep)

    def rc_override(self, **channels: int) -> None:
        """RC_CHANNELS_OVERRIDE: ``ch3=1700``...; other channels 1-8 left alone (UINT16_MAX)."""
        chans = [0xFFFF] * 8 + [0] * 10
        for key, pwm in channels.items():
            chans[int(key[2:]) - 1] = pwm
        self.mav.rc_channels_override_send(*self.target, *chans)

    def write(self, data: bytes) -> None:
        """Raw bytes to the vehicle."""
        self.conn.write(data)

    def close(self) -> None:
        self.conn.close()


def median_p99(values: list[float]) -> tuple[float, float]:
    """Median and 99th percentile (nearest rank)."""
    s = sorted(values)
    mid = len(s) // 2
    median = s[mid] if len(s) % 2 else 0.5 * (s[mid - 1] + s[mid])
    return median, s[min(len(s) - 1, math.ceil(0.99 * len(s)) - 1)]
