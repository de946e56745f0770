"""Drive a running emulator from a test or a tool, in simulated time.

:class:`SitlProcess` starts ``hytaq-sitl`` (``python -m sitl``) as a
subprocess, reads its READY line and stops it with SIGTERM. :class:`Vehicle`
connects to any MAVLink URL (pymavlink forms: ``tcp:H:P``, ``udpin:H:P``) and
offers helpers in vehicle terms, in the style of ArduPilot's autotest
(``Tools/autotest/vehicle_test_suite.py``): ``set_parameter``, ``set_rc``,
``change_mode``, ``arm``, ``wait_altitude``, ``wait_groundspeed``, ...

Every timeout counts SIMULATED seconds, read from the ``time_boot_ms`` of the
vehicle's own messages (ATTITUDE, SYSTEM_TIME, ...), so a test behaves the same
at any ``--speedup``; a generous wall-clock guard catches a stalled vehicle.
A reader thread receives everything and sends the ground station's periodic
traffic by simulated time: a HEARTBEAT every simulated second, and the RC
override every 0.2 simulated s (so it never expires, RC_OVERRIDE_TIME).
"""

from __future__ import annotations

import os
import queue
import re
import selectors
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.modes import MODE_NAMES

M = mavlink

#: Mode numbers of this vehicle (HEARTBEAT custom_mode, SPEC section 6), from the firmware's table.
MODES = {name: number for number, name in MODE_NAMES.items()}
#: Other ArduCopter mode names, so a test can ask for one and see it refused.
COPTER_MODES = {name: number for number, name in mavutil.mode_mapping_acm.items()} | MODES

GCS_SYSID = 255  # SYSID_MYGCS default: only this system may override RC
GCS_COMPID = M.MAV_COMP_ID_MISSIONPLANNER
HEARTBEAT_PERIOD_S = 1.0
RC_RESEND_PERIOD_S = 0.2
ARM_FORCE_MAGIC = 21196
SENSOR_PREARM_CHECK = 0x10000000
UINT16_MAX = 0xFFFF
RC_RELEASE_EXT = 0xFFFE  # channels 9-18: UINT16_MAX-1 releases, 0 ignores
NUM_OVERRIDE_CHANNELS = 18
STATUSTEXT_CHUNK = 50
#: Epoch (us) of the timestamps of recorded .tlog files: 2024-01-01 UTC plus simulated time.
TLOG_EPOCH_US = 1_704_067_200_000_000
_TLOG_STAMP = struct.Struct(">Q")
_ACK_RESULTS = {v: k for k, v in vars(M).items() if k.startswith("MAV_RESULT_") and isinstance(v, int)}


class SitlError(RuntimeError):
    """The emulator did not start, died, or the link failed."""


class WaitTimeout(TimeoutError):
    """A wait ran out of time; the message names what it waited for and the last value seen."""

    def __init__(self, what: str, timeout_s: float, last: str, wall: bool = False) -> None:
        clock = "wall-clock s (vehicle too slow or stalled)" if wall else "simulated s"
        super().__init__(f"{what}: not reached within {timeout_s:g} {clock}; last seen: {last}")
        self.what = what
        self.last = last


class CommandFailed(RuntimeError):
    """A COMMAND_LONG was answered with something other than MAV_RESULT_ACCEPTED."""


class ParameterError(RuntimeError):
    """A PARAM_SET was refused, or a parameter is unknown to the vehicle."""


def parse_ready_line(line: str) -> dict[str, list[str]]:
    """``READY tcp=H:P out=URL xbee=X`` as ``{"tcp": [...], "out": [...], "xbee": [...]}``."""
    words = line.strip().split(" ")
    if not words or words[0] != "READY":
        raise ValueError(f"not a READY line: {line!r}")
    fields: dict[str, list[str]] = {}
    for word in words[1:]:
        key, sep, value = word.partition("=")
        if not sep or not key or not value:
            raise ValueError(f"bad READY field {word!r} in {line!r}")
        fields.setdefault(key, []).append(value)
    return fields


def mode_number(mode: int | str) -> int:
    """A mode's number from its name (any ArduCopter name) or number."""
    if isinstance(mode, int):
        return mode
    try:
        return COPTER_MODES[mode.upper()]
    except KeyError:
        raise ValueError(f"unknown mode {mode!r}") from None


def mode_name(number: int) -> str:
    """A mode's name, ``Mode(N)`` for numbers this vehicle does not have."""
    return MODE_NAMES.get(number, f"Mode({number})")


class SitlProcess:
    """One ``hytaq-sitl`` subprocess.

    Parameters
    ----------
    args : command-line arguments after the program name.
    state_dir : the ``--state-dir`` (parameter store and logs); stderr goes to
        ``state_dir/sitl.stderr``.
    ready_timeout_s : wall-clock seconds to wait for the READY line.
    command : the program; default ``python -m sitl`` with this interpreter.
    """

    def __init__(self, args: Iterable[str], state_dir: str | os.PathLike[str], *,
                 ready_timeout_s: float = 20.0, command: list[str] | None = None,
                 env: Mapping[str, str] | None = None) -> None:
        self.state_dir = Path(state_dir)
        self.state_dir.mkdir(parents=True, exist_ok=True)
        self.args = [*(command or [sys.executable, "-m", "sitl"]), *args, "--state-dir", str(self.state_dir)]
        self.stderr_path = self.state_dir / "sitl.stderr"
        self._stderr = open(self.stderr_path, "wb")
        self.started_wall_s = time.monotonic()
        self.proc = subprocess.Popen(self.args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=self._stderr, env=None if env is None else dict(env))
        self.ready_line = ""
        self.ready: dict[str, list[str]] = {}
        self.ready_latency_s = float("nan")
        self.stdout_lines: list[str] = []
        self.returncode: int | None = None
        try:
            self._await_ready(ready_timeout_s)
        except BaseException:
            self.kill()
            raise

    def _await_ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        buf = b""
        stdout = self.proc.stdout
        assert stdout is not None  # Popen(stdout=PIPE)
        with selectors.DefaultSelector() as sel:
            sel.register(stdout, selectors.EVENT_READ)
            while b"\n" not in buf:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SitlError(f"no READY line within {timeout_s:g} s\n{self.stderr_tail()}")
                if not sel.select(left):
                    continue
                chunk = os.read(stdout.fileno(), 4096)
                if not chunk:
                    code = self.proc.wait()
                    raise SitlError(f"hytaq-sitl exited with code {code} before READY\n{self.stderr_tail()}")
                buf += chunk
        self.ready_latency_s = time.monotonic() - self.started_wall_s
        line, _, rest = buf.partition(b"\n")
        self.ready_line = line.decode()
        self.ready = parse_ready_line(self.ready_line)
        self.stdout_lines.extend(rest.decode().splitlines())
        threading.Thread(target=self._drain_stdout, daemon=True, name="sitl-stdout").start()

    def _drain_stdout(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            self.stdout_lines.append(raw.decode(errors="replace").rstrip("\n"))

    @property
    def tcp_url(self) -> str:
        """pymavlink URL of the MAVLink TCP server."""
        return "tcp:" + self.ready["tcp"][0]

    @property
    def log_dir(self) -> Path:
        return self.state_dir / "logs"

    @property
    def log_path(self) -> Path | None:
        """The DataFlash log of this run (``logs/NNNNNNNN.BIN`` named by LASTLOG.TXT)."""
        try:
            number = int((self.log_dir / "LASTLOG.TXT").read_text().strip())
        except (OSError, ValueError):
            return None
        return self.log_dir / f"{number:08d}.BIN"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stderr_text(self) -> str:
        """Everything the emulator wrote to stderr so far."""
        try:
            return self.stderr_path.read_text(errors="replace")
        except OSError:
            return ""

    def stderr_tail(self, lines: int = 40) -> str:
        text = self.stderr_text().splitlines()[-lines:]
        return "hytaq-sitl stderr:\n" + ("\n".join(text) if text else "(empty)")

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 20.0) -> int:
        """Send ``sig`` (SIGTERM: stop, flush the log, save parameters) and wait; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                raise SitlError(f"hytaq-sitl ignored signal {sig} for {timeout_s:g} s\n{self.stderr_tail()}") from None
        return self._finish()

    def wait(self, timeout_s: float) -> int:
        """Wait for the process to exit by itself (``--duration``); the exit code."""
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise SitlError(f"hytaq-sitl still running after {timeout_s:g} s\n{self.stderr_tail()}") from None
        return self._finish()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._finish()

    def _finish(self) -> int:
        self.returncode = self.proc.returncode
        if self.proc.stdout and not self.proc.stdout.closed:
            self.proc.stdout.close()
        self._stderr.close()
        return self.returncode


class Vehicle:
    """A MAVLink ground station for one vehicle, with waits in simulated time.

    Parameters
    ----------
    url : pymavlink connection URL (``tcp:127.0.0.1:5760``, ``udpin:0.0.0.0:14550``).
    process : the emulator behind the link, if this process started it: its
        death ends every wait at once, with its stderr in the error.
    speedup : the vehicle's speedup if known; scales the wall-clock guard.
    connect_timeout_s : wall-clock seconds to wait for the first HEARTBEAT.
    tlog_path : record every received frame there, as a ``.tlog`` stamped with
        simulated time (``TLOG_EPOCH_US`` + time since the first sample).
    clock_hz : ask for SYSTEM_TIME at this rate, for a finer clock (0: the
        default streams, ATTITUDE at 10 Hz).
    """

    def __init__(self, url: str, *, process: SitlProcess | None = None, speedup: float | None = None,
                 connect_timeout_s: float = 15.0, tlog_path: str | os.PathLike[str] | None = None,
                 clock_hz: float = 0.0, source_system: int = GCS_SYSID,
                 source_component: int = GCS_COMPID) -> None:
        self.url = url
        self.process = process
        self.speedup = speedup
        self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                               source_component=source_component, retries=0)
        self.conn.handle_eof = self._on_link_closed
        self.conn.handle_disconnect = self._on_link_closed
        self.target_system = 0
        self.target_component = 1
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._subscribers: list[queue.SimpleQueue] = []
        self._messages: dict[str, Any] = {}
        self.statustexts: deque[tuple[float, int, str]] = deque(maxlen=500)
        self._last_boot_ms: int | None = None
        self._elapsed_s = 0.0
        self._next_heartbeat_s = 0.0
        self._next_rc_s = 0.0
        self._rc = [UINT16_MAX] * 8 + [0] * (NUM_OVERRIDE_CHANNELS - 8)
        self._rc_active = False
        self.rc_resend_period_s = RC_RESEND_PERIOD_S
        self.mode = -1
        self.armed = False
        self.reboots_seen = 0
        self._param_types: dict[str, int] = {}
        self._text_chunks: dict[int, list[str]] = {}
        self._tlog = open(tlog_path, "wb") if tlog_path is not None else None
        self._stop = threading.Event()
        self._heartbeat_seen = threading.Event()
        self._clock_seen = threading.Event()
        self._reader_error: BaseException | None = None
        self._closed = False
        self._reader = threading.Thread(target=self._read_loop, daemon=True, name="vehicle-reader")
        self._reader.start()
        try:
            self._await_link(connect_timeout_s)
            if clock_hz > 0:
                self.send_command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYSTEM_TIME,
                                  1e6 / clock_hz, wait_ack=False)
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ link
    def _on_link_closed(self) -> None:
        raise SitlError(f"{self.url}: connection closed by the vehicle")

    def _await_link(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        for event, what in ((self._heartbeat_seen, "HEARTBEAT"), (self._clock_seen, "a timestamped message")):
            while not event.wait(0.05):
                self._check_alive()
                if time.monotonic() > deadline:
                    raise SitlError(f"{self.url}: no {what} from the vehicle within {timeout_s:g} s"
                                    + self._stderr_suffix())

    def _read_loop(self) -> None:
        conn = self.conn
        try:
            while not self._stop.is_set():
                msg = conn.recv_match(blocking=True, timeout=0.05)
                if msg is not None:
                    self._on_message(msg)
        except BaseException as exc:  # surfaced by the next wait
            if not self._stop.is_set():
                self._reader_error = exc

    def _on_message(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        if kind == "HEARTBEAT":
            if not self._heartbeat_seen.is_set():
                if msg.type == M.MAV_TYPE_GCS or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                    return
                self.target_system = msg.get_srcSystem()
                self.target_component = msg.get_srcComponent()
                self._heartbeat_seen.set()
        if self.target_system and msg.get_srcSystem() != self.target_system:
            return
        boot_ms = getattr(msg, "time_boot_ms", None)
        with self._state_lock:
            if boot_ms is not None:
                self._advance_clock(boot_ms)
            elapsed = self._elapsed_s
            if self._tlog is not None:
                self._tlog.write(_TLOG_STAMP.pack(TLOG_EPOCH_US + int(elapsed * 1e6)) + msg.get_msgbuf())
            if kind == "HEARTBEAT" and msg.get_srcComponent() == self.target_component:
                self.mode = msg.custom_mode
                self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "STATUSTEXT":
                msg = self._join_statustext(msg)
                if msg is None:  # a chunk of a longer text
                    return
            self._messages[kind] = msg
            subscribers = list(self._subscribers)
        for q in subscribers:
            q.put((msg, elapsed))
        if boot_ms is not None:
            self._periodic(elapsed)

    def _join_statustext(self, msg: Any) -> Any | None:
        """Reassemble a chunked STATUSTEXT (MAVLink 2 ``id``/``chunk_seq``); None until complete."""
        text_id = getattr(msg, "id", 0)
        if text_id:
            parts = self._text_chunks.setdefault(text_id, [])
            parts.append(msg.text)
            if len(msg.text) >= STATUSTEXT_CHUNK:
                return None
            msg.text = "".join(self._text_chunks.pop(text_id))
        self.statustexts.append((self.sim_time_s(), msg.severity, msg.text))
        return msg

    def _advance_clock(self, boot_ms: int) -> None:
        last = self._last_boot_ms
        if last is None:
            self._clock_seen.set()
        elif boot_ms >= last:
            self._elapsed_s += (boot_ms - last) * 1e-3
        else:  # the firmware rebooted: its clock restarts
            self._elapsed_s += boot_ms * 1e-3
            self.reboots_seen += 1
        self._last_boot_ms = boot_ms

    def _periodic(self, elapsed: float) -> None:
        """The ground station's traffic by simulated time: heartbeat, RC override."""
        if elapsed >= self._next_heartbeat_s:
            self._next_heartbeat_s = elapsed + HEARTBEAT_PERIOD_S
            self.send_heartbeat()
        if self._rc_active and elapsed >= self._next_rc_s:
            self._send_rc_override()

    def send_heartbeat(self) -> None:
        with self._send_lock:
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    def send(self, fn: Callable[..., None], *args: Any) -> None:
        """Call a pymavlink ``conn.mav.<message>_send`` under the send lock."""
        with self._send_lock:
            fn(*args)

    def close(self) -> None:
        """Stop the reader and close the link (the process is the caller's)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._reader.is_alive() and self._reader is not threading.current_thread():
            self._reader.join(5.0)
        try:
            self.conn.close()
        except OSError:
            pass
        if self._tlog is not None:
            self._tlog.close()

    def _stderr_suffix(self) -> str:
        return "\n" + self.process.stderr_tail() if self.process is not None else ""

    def _check_alive(self) -> None:
        if self.process is not None and not self.process.alive():
            raise SitlError(f"hytaq-sitl exited with code {self.process.proc.returncode}"
                            + self._stderr_suffix())
        if self._reader_error is not None:
            raise SitlError(f"{self.url}: link failed: {self._reader_error}" + self._stderr_suffix())

    # ---------------------------------------------------------------- clock
    def sim_time_s(self) -> float:
        """The vehicle's time since boot (s), from its latest timestamped message."""
        return (self._last_boot_ms or 0) * 1e-3

    def elapsed_s(self) -> float:
        """Simulated seconds since this link first heard the clock (monotonic across reboots)."""
        return self._elapsed_s

    def last_message(self, kind: str) -> Any | None:
        """The latest message of a type (``"VFR_HUD"``), or None."""
        return self._messages.get(kind)

    def _wall_guard_s(self, timeout_s: float) -> float:
        if self.speedup:
            return 30.0 + 3.0 * timeout_s / self.speedup
        return 60.0 + timeout_s

    @contextmanager
    def _subscription(self):
        q: queue.SimpleQueue = queue.SimpleQueue()
        with self._state_lock:
            self._subscribers.append(q)
        try:
            yield q
        finally:
            with self._state_lock:
                self._subscribers.remove(q)

    def wait_for(self, what: str, check: Callable[[Any], tuple[bool, str] | None], timeout_s: float, *,
                 types: Iterable[str] | None = None, hold_s: float = 0.0, initial: str = "nothing") -> Any:
        """Wait until ``check(msg)`` says done; the message that satisfied it.

        ``check`` returns None to skip a message, or ``(ok, shown)``: whether
        the condition holds and the value to show if the wait times out. With
        ``hold_s`` the condition must hold for that long (simulated seconds),
        reset by any sample where it does not.
        """
        with self._subscription() as q:
            return self._wait_queued(q, what, check, timeout_s, types=types, hold_s=hold_s, initial=initial)

    def _wait_queued(self, q: queue.SimpleQueue, what: str, check: Callable[[Any], tuple[bool, str] | None],
                     timeout_s: float, *, types: Iterable[str] | None = None, hold_s: float = 0.0,
                     initial: str = "nothing") -> Any:
        """:meth:`wait_for` on a subscription opened by the caller (before it sent a request)."""
        wanted = None if types is None else set(types)
        last = initial
        held_since: float | None = None
        deadline = self._elapsed_s + timeout_s
        wall_deadline = time.monotonic() + self._wall_guard_s(timeout_s)
        while True:
            try:
                msg, elapsed = q.get(timeout=0.05)
            except queue.Empty:
                msg, elapsed = None, self._elapsed_s
            if msg is not None and (wanted is None or msg.get_type() in wanted):
                result = check(msg)
                if result is not None:
                    ok, last = result
                    if not ok:
                        held_since = None
                    else:
                        if held_since is None:
                            held_since = elapsed
                        if elapsed - held_since >= hold_s:
                            return msg
            if elapsed >= deadline:
                raise WaitTimeout(what, timeout_s, f"{last} (t={self.sim_time_s():.2f} s)")
            if time.monotonic() > wall_deadline:
                raise WaitTimeout(what, self._wall_guard_s(timeout_s), f"{last} (t={self.sim_time_s():.2f} s)",
                                  wall=True)
            if msg is None:
                self._check_alive()

    def wait_message(self, kind: str, condition: Callable[[Any], bool] | None = None,
                     timeout_s: float = 10.0) -> Any:
        """The next message of type ``kind`` (meeting ``condition``)."""
        return self.wait_for(f"wait_message {kind}", lambda m: (condition is None or condition(m), str(m)),
                             timeout_s, types=[kind])

    def clock_ticks(self, stall_timeout_s: float = 10.0) -> Iterator[float]:
        """Yield :meth:`elapsed_s` at every timestamped message, for tools that follow the vehicle's clock.

        Raises SitlError when no timestamped message arrives for ``stall_timeout_s`` wall-clock seconds.
        """
        with self._subscription() as q:
            last_wall = time.monotonic()
            last = None
            while True:
                try:
                    msg, elapsed = q.get(timeout=0.05)
                except queue.Empty:
                    self._check_alive()
                    if time.monotonic() - last_wall > stall_timeout_s:
                        raise SitlError(f"{self.url}: no telemetry for {stall_timeout_s:g} s") from None
                    continue
                if getattr(msg, "time_boot_ms", None) is None or elapsed == last:
                    continue
                last, last_wall = elapsed, time.monotonic()
                yield elapsed

    def delay_sim_time(self, seconds: float) -> None:
        """Let ``seconds`` of simulated time pass (heartbeats and RC keep going)."""
        end = self._elapsed_s + seconds
        wall_deadline = time.monotonic() + self._wall_guard_s(seconds)
        with self._subscription() as q:
            while True:
                try:
                    _, elapsed = q.get(timeout=0.05)
                except queue.Empty:
                    elapsed = self._elapsed_s
                    self._check_alive()
                if elapsed >= end:
                    return
                if time.monotonic() > wall_deadline:
                    raise WaitTimeout(f"delay_sim_time({seconds:g})", self._wall_guard_s(seconds),
                                      f"t={self.sim_time_s():.2f} s", wall=True)

    # ------------------------------------------------------------ commands
    def send_command(self, command: int, p1: float = 0, p2: float = 0, p3: float = 0, p4: float = 0,
                     p5: float = 0, p6: float = 0, p7: float = 0, *, wait_ack: bool = True,
                     timeout_s: float = 5.0, accept: Iterable[int] = (M.MAV_RESULT_ACCEPTED,)) -> int | None:
        """COMMAND_LONG; waits for its COMMAND_ACK and raises CommandFailed unless accepted."""
        name = M.enums["MAV_CMD"][command].name if command in M.enums["MAV_CMD"] else str(command)
        with self._subscription() as q:
            self.send(self.conn.mav.command_long_send, self.target_system, self.target_component, command, 0,
                      p1, p2, p3, p4, p5, p6, p7)
            if not wait_ack:
                return None
            ack = self._wait_queued(q, f"COMMAND_ACK for {name}",
                                    lambda m: (True, "") if m.command == command else None,
                                    timeout_s, types=["COMMAND_ACK"], initial="no answer")
        if ack.result not in set(accept):
            text = self._recent_text()
            raise CommandFailed(f"{name}: {_ACK_RESULTS.get(ack.result, ack.result)}" + (f" ({text})" if text else ""))
        return ack.result

    def _recent_text(self, within_s: float = 1.0) -> str:
        now = self.sim_time_s()
        texts = [t for (ts, _, t) in list(self.statustexts) if now - ts <= within_s]
        return texts[-1] if texts else ""

    def change_mode(self, mode: int | str, timeout_s: float = 10.0) -> None:
        """DO_SET_MODE and wait for HEARTBEAT to show it; CommandFailed if refused."""
        number = mode_number(mode)
        self.send_command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)
        self.wait_mode(number, timeout_s)

    def wait_mode(self, mode: int | str, timeout_s: float = 10.0) -> None:
        """Until HEARTBEAT custom_mode is ``mode``."""
        number = mode_number(mode)
        self.wait_for(f"wait_mode {mode_name(number)}",
                      lambda m: (m.custom_mode == number, mode_name(m.custom_mode)),
                      timeout_s, types=["HEARTBEAT"], initial=mode_name(self.mode))

    def arm(self, force: bool = False, timeout_s: float = 10.0) -> None:
        """Arm by command (pre-arm checks skipped with ``force``); CommandFailed with the PreArm reason."""
        self.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, ARM_FORCE_MAGIC if force else 0)
        self.wait_armed(timeout_s)

    def disarm(self, force: bool = False, timeout_s: float = 10.0) -> None:
        """Disarm by command (also in the air with ``force``)."""
        self.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, ARM_FORCE_MAGIC if force else 0)
        self.wait_disarmed(timeout_s)

    def _wait_armed_state(self, armed: bool, timeout_s: float) -> None:
        self.wait_for("wait_armed" if armed else "wait_disarmed",
                      lambda m: (bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) == armed,
                                 "armed" if m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED else "disarmed"),
                      timeout_s, types=["HEARTBEAT"], initial="armed" if self.armed else "disarmed")

    def wait_armed(self, timeout_s: float = 10.0) -> None:
        self._wait_armed_state(True, timeout_s)

    def wait_disarmed(self, timeout_s: float = 10.0) -> None:
        self._wait_armed_state(False, timeout_s)

    def wait_ready_to_arm(self, timeout_s: float = 30.0) -> None:
        """Until SYS_STATUS reports the pre-arm checks healthy."""
        self.wait_for("wait_ready_to_arm",
                      lambda m: (bool(m.onboard_control_sensors_health & SENSOR_PREARM_CHECK),
                                 "pre-arm checks failing"),
                      timeout_s, types=["SYS_STATUS"])

    # ------------------------------------------------------------ parameters
    def get_parameter(self, name: str, timeout_s: float = 5.0) -> float:
        """PARAM_REQUEST_READ by name; the value (C-cast float). ParameterError if unknown."""
        msg = self._param_exchange(name, lambda: self.send(
            self.conn.mav.param_request_read_send, self.target_system, self.target_component,
            name.encode(), -1), timeout_s)
        return msg.param_value

    def set_parameter(self, name: str, value: float, timeout_s: float = 5.0) -> None:
        """PARAM_SET and wait for the PARAM_VALUE echo; ParameterError if the value did not take."""
        wanted = struct.unpack("<f", struct.pack("<f", float(value)))[0]
        ptype = self._param_types.get(name, M.MAV_PARAM_TYPE_REAL32)
        with self._subscription() as q:
            self.send(self.conn.mav.param_set_send, self.target_system, self.target_component, name.encode(),
                      float(value), ptype)
            msg = self._param_answer(q, name, timeout_s)
        if msg.param_value != wanted:
            text = self._recent_text()
            raise ParameterError(f"{name}={value!r} refused; vehicle keeps {msg.param_value:g}"
                                 + (f" ({text})" if text else ""))

    def _param_exchange(self, name: str, request: Callable[[], None], timeout_s: float) -> Any:
        with self._subscription() as q:
            request()
            return self._param_answer(q, name, timeout_s)

    def _param_answer(self, q: queue.SimpleQueue, name: str, timeout_s: float) -> Any:
        try:
            msg = self._wait_queued(q, f"PARAM_VALUE {name}",
                                    lambda m: (True, "") if m.param_id == name else None, timeout_s,
                                    types=["PARAM_VALUE"], initial="no answer")
        except WaitTimeout as exc:
            raise ParameterError(f"{name}: no PARAM_VALUE from the vehicle (unknown parameter?): {exc}") from None
        self._param_types[name] = msg.param_type
        return msg

    # -------------------------------------------------------------------- RC
    def set_rc(self, channel: int, pwm_us: int) -> None:
        """Override RC ``channel`` (1..18) with ``pwm_us`` (0 releases it); re-sent until released."""
        self.set_rc_from_map({channel: pwm_us})

    def set_rc_from_map(self, channels: Mapping[int, int]) -> None:
        """Override several channels at once (one RC_CHANNELS_OVERRIDE)."""
        with self._state_lock:
            for channel, pwm in channels.items():
                if not 1 <= channel <= NUM_OVERRIDE_CHANNELS:
                    raise ValueError(f"RC channel {channel} outside 1..{NUM_OVERRIDE_CHANNELS}")
                if pwm == 0:
                    pwm = 0 if channel <= 8 else RC_RELEASE_EXT
                self._rc[channel - 1] = int(pwm)
            self._rc_active = True
        self._send_rc_override()

    def release_rc(self) -> None:
        """Give every channel back to the receiver, and stop re-sending."""
        with self._state_lock:
            self._rc = [0] * 8 + [RC_RELEASE_EXT] * (NUM_OVERRIDE_CHANNELS - 8)
        self._send_rc_override()
        with self._state_lock:
            self._rc = [UINT16_MAX] * 8 + [0] * (NUM_OVERRIDE_CHANNELS - 8)
            self._rc_active = False

    def _send_rc_override(self) -> None:
        with self._state_lock:
            values = list(self._rc)
            self._next_rc_s = self._elapsed_s + self.rc_resend_period_s
            # a released channel (0 / UINT16_MAX-1) is sent once, then ignored
            for i, v in enumerate(self._rc):
                if (i < 8 and v == 0) or (i >= 8 and v == RC_RELEASE_EXT):
                    self._rc[i] = UINT16_MAX if i < 8 else 0
        self.send(self.conn.mav.rc_channels_override_send, self.target_system, self.target_component, *values)

    # ------------------------------------------------------------ telemetry
    def _wait_range(self, what: str, kind: str, value: Callable[[Any], float], lo: float, hi: float,
                    unit: str, timeout_s: float, hold_s: float) -> float:
        def check(m):
            x = value(m)
            return lo <= x <= hi, f"{x:.3f} {unit}"
        msg = self.wait_for(f"{what} in {lo:g}..{hi:g} {unit}", check, timeout_s, types=[kind], hold_s=hold_s)
        return value(msg)

    def wait_altitude(self, min_m: float, max_m: float, timeout_s: float = 30.0, *, relative: bool = True,
                      hold_s: float = 0.0) -> float:
        """Until the altitude (above home, or MSL with ``relative=False``) is in [min, max] m."""
        if relative:
            return self._wait_range("altitude", "GLOBAL_POSITION_INT", lambda m: m.relative_alt * 1e-3,
                                    min_m, max_m, "m", timeout_s, hold_s)
        return self._wait_range("altitude MSL", "GLOBAL_POSITION_INT", lambda m: m.alt * 1e-3,
                                min_m, max_m, "m", timeout_s, hold_s)

    def wait_groundspeed(self, min_mps: float, max_mps: float, timeout_s: float = 30.0, *,
                         hold_s: float = 0.0) -> float:
        """Until VFR_HUD groundspeed (rolling speed on the ground) is in [min, max] m/s."""
        return self._wait_range("groundspeed", "VFR_HUD", lambda m: m.groundspeed, min_mps, max_mps, "m/s",
                                timeout_s, hold_s)

    def wait_pitch(self, min_deg: float, max_deg: float, timeout_s: float = 30.0, *, hold_s: float = 0.0) -> float:
        """Until ATTITUDE pitch (aviation: rolling at GRND_PITCH 90 shows -90) is in [min, max] deg."""
        return self._wait_range("pitch", "ATTITUDE", lambda m: m.pitch * 57.29577951308232, min_deg, max_deg,
                                "deg", timeout_s, hold_s)

    def wait_statustext(self, text: str | re.Pattern[str], timeout_s: float = 10.0, *,
                        check_history: bool = False) -> str:
        """Until a STATUSTEXT contains ``text`` (or matches the regex); the whole text.

        With ``check_history`` a text already received counts too.
        """
        if isinstance(text, str):
            def matches(s: str) -> bool:
                return text in s
        else:
            def matches(s: str) -> bool:
                return text.search(s) is not None
        with self._subscription() as q:
            if check_history:
                for _, _, seen in list(self.statustexts):
                    if matches(seen):
                        return seen
            what = f"wait_statustext {text if isinstance(text, str) else text.pattern!r}"
            return self._wait_queued(q, what, lambda m: (matches(m.text), repr(m.text)), timeout_s,
                                     types=["STATUSTEXT"]).text
