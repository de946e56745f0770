"""kill -9 a live `hytaq-sitl` during a PARAM_SET flood, many times, and check its store.

Each trial starts the emulator on the same state directory, sets
BATT_CAPACITY to 0 and waits until the store holds it, then floods PARAM_SETs
of 1, 2, 3, ... from a pymavlink client on TCP, noting when each value comes
back in a PARAM_VALUE (the acknowledgement), and kills the process with
SIGKILL at a random moment. The store must then parse, and hold a value at
least as new as every one acknowledged more than 1 s (wall clock, at
``--speedup 1``) before the kill (SPEC §8: a change reaches the store within
1 s). The next boot must remove the temporary files the kill left.

Scenarios, in turn:

- ``plain``: the state directory on the ordinary disk;
- ``disk-full``: the state directory on a small tmpfs (mounted here: needs
  root) that a filler file and the emulator's own log keep full;
- ``client-cap``: the emulator under ``ulimit -n 128`` with 300 idle TCP
  clients connected (the client cap, or the descriptor limit, is reached).

Usage: ``python tools/kill9.py --trials 100`` (exit code 1 if any trial fails).
"""

from __future__ import annotations

import argparse
import os
import random
import resource
import selectors
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink import mavutil  # type: ignore[import-untyped]
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # type: ignore[import-untyped]

from hytaq_fw.params import ParamFileError, parse_param_file

HYTAQ_SITL = Path(sys.executable).with_name("hytaq-sitl")
PARAM = "BATT_CAPACITY"
STORE = "eeprom.parm"
SCENARIOS = ("plain", "disk-full", "client-cap")
ACK_AGE_LIMIT_S = 1.0
IDLE_CLIENTS = 300
CHILD_FD_LIMIT = 128
DISK_BYTES = 4 * 1024 * 1024


@dataclass
class Trial:
    """The outcome of one kill."""

    scenario: str
    acked: int = 0
    stored: int | None = None
    newest_due: int = 0  # newest value acknowledged more than ACK_AGE_LIMIT_S before the kill
    leftovers_before_boot: int = 0
    leftovers_after_boot: int = 0
    setting: str = ""  # what the scenario achieved (free space, clients connected)
    problems: list[str] = field(default_factory=list)


def _stored_value(state_dir: Path) -> tuple[int | None, str | None]:
    """The store's PARAM value (None if absent), or the reason it is unreadable."""
    path = state_dir / STORE
    if not path.exists():
        return None, None
    try:
        entries = parse_param_file(path)
    except ParamFileError as err:
        return None, str(err)
    values = [value for name, value, _ in entries if name == PARAM]
    return (int(values[-1]) if values else None), None


def _leftovers(state_dir: Path) -> int:
    return len(list(state_dir.glob(f".{STORE}.*.tmp")))


class Emulator:
    """One `hytaq-sitl` process, its READY line read."""

    def __init__(self, state_dir: Path, stderr_path: Path, log: bool, fd_limit: int | None) -> None:
        args = [str(HYTAQ_SITL), "--speedup", "1", "--tcp", "127.0.0.1:0", "--no-out", "--xbee", "none",
                "--state-dir", str(state_dir)]
        if not log:
            args.append("--no-log")

        def limit() -> None:
            if fd_limit is not None:
                resource.setrlimit(resource.RLIMIT_NOFILE, (fd_limit, fd_limit))

        with open(stderr_path, "ab") as err:
            self.proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err,
                                         preexec_fn=limit)
        assert self.proc.stdout is not None
        line = b""
        deadline = time.monotonic() + 20.0
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            while not line.endswith(b"\n"):
                if time.monotonic() > deadline or self.proc.poll() is not None and not sel.select(0):
                    self.kill()
                    raise RuntimeError(f"no READY line (exit code {self.proc.returncode})")
                if sel.select(0.5):
                    chunk = os.read(self.proc.stdout.fileno(), 1)
                    if not chunk:
                        continue
                    line += chunk
        fields = dict(f.split("=", 1) for f in line.decode().split()[1:])
        self.tcp = fields["tcp"]

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def _connect(tcp: str) -> mavutil.mavfile:
    return mavutil.mavlink_connection(f"tcp:{tcp}", source_system=255, source_component=190,
                                      dialect="ardupilotmega", autoreconnect=False)


def _set(conn: mavutil.mavfile, value: int) -> None:
    conn.mav.param_set_send(1, 1, PARAM.encode(), float(value), mavlink.MAV_PARAM_TYPE_INT32)


def _acks(conn: mavutil.mavfile) -> list[int]:
    """PARAM values echoed since the last call."""
    out = []
    while (msg := conn.recv_match(type="PARAM_VALUE", blocking=False)) is not None:
        if msg.param_id == PARAM:
            out.append(int(msg.param_value))
    return out


def _fill(directory: Path) -> None:
    """Fill the disk of `directory` with a filler file (kept from trial to trial)."""
    try:
        with open(directory / "filler", "ab", buffering=0) as f:
            while True:
                f.write(bytes(64 * 1024))
    except OSError:
        pass
    try:
        with open(directory / "filler", "ab", buffering=0) as f:
            while True:
                f.write(bytes(512))
    except OSError:
        pass


def run_trial(scenario: str, state_dir: Path, stderr_path: Path, rng: random.Random) -> Trial:
    trial = Trial(scenario, leftovers_before_boot=_leftovers(state_dir))
    emulator = Emulator(state_dir, stderr_path, log=scenario == "disk-full",
                        fd_limit=CHILD_FD_LIMIT if scenario == "client-cap" else None)
    idle: list[socket.socket] = []
    conn = None
    try:
        trial.leftovers_after_boot = _leftovers(state_dir)
        conn = _connect(emulator.tcp)
        if scenario == "disk-full":
            _fill(state_dir)
            st = os.statvfs(state_dir)
            trial.setting = f"free {st.f_bavail * st.f_frsize} B"
        if scenario == "client-cap":
            host, port = emulator.tcp.rsplit(":", 1)
            for _ in range(IDLE_CLIENTS):  # paced: the emulator accepts at its ground-station rate
                s = socket.socket()
                s.settimeout(0.5)
                try:
                    s.connect((host, int(port)))
                except OSError:  # the backlog is full: nothing accepts any more
                    s.close()
                    break
                idle.append(s)
                time.sleep(0.01)
            time.sleep(0.2)
            _acks(conn)
            alive = 0
            for s in idle:  # a client the emulator refused or could not accept is closed or never served
                s.setblocking(False)
                try:
                    alive += s.recv(1, socket.MSG_PEEK) != b""
                except BlockingIOError:
                    pass
                except OSError:
                    pass
            fds = len(os.listdir(f"/proc/{emulator.proc.pid}/fd")) if os.path.isdir("/proc") else -1
            trial.setting = f"{len(idle)} idle clients, {alive} served, {fds}/{CHILD_FD_LIMIT} descriptors"
        # The marker: the flood's values start from a store that holds 0.
        deadline = time.monotonic() + 10.0
        while _stored_value(state_dir)[0] != 0:
            if time.monotonic() > deadline:
                trial.problems.append("the marker never reached the store")
                return trial
            _set(conn, 0)
            _acks(conn)
            time.sleep(0.05)
        acked_at: dict[int, float] = {}
        kill_at = time.monotonic() + rng.uniform(1.2, 3.5)
        value = 0
        while (now := time.monotonic()) < kill_at:
            if emulator.proc.poll() is not None:
                trial.problems.append(f"the emulator died (exit code {emulator.proc.returncode})")
                return trial
            value += 1
            _set(conn, value)
            for v in _acks(conn):
                acked_at.setdefault(v, now)
            time.sleep(0.002)
        killed_at = time.monotonic()
        emulator.kill()
        trial.acked = len(acked_at)
        due = [v for v, t in acked_at.items() if t <= killed_at - ACK_AGE_LIMIT_S and v > 0]
        trial.newest_due = max(due, default=0)
        stored, unreadable = _stored_value(state_dir)
        trial.stored = stored
        if unreadable:
            trial.problems.append(f"store unreadable: {unreadable}")
        elif stored is None or stored < trial.newest_due:
            trial.problems.append(f"lost: store holds {stored}, {trial.newest_due} was acknowledged "
                                  f"{ACK_AGE_LIMIT_S:g} s before the kill")
        return trial
    finally:
        emulator.kill()
        if conn is not None:
            conn.close()
        for s in idle:
            s.close()


def _mount_small_disk(path: Path) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={DISK_BYTES}", "tmpfs", str(path)],
                          capture_output=True)
    return done.returncode == 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=100, help="number of kills (scenarios in turn)")
    p.add_argument("--seed", type=int, default=0, help="seed of the kill times")
    p.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated subset of " + ", ".join(SCENARIOS))
    p.add_argument("--keep", action="store_true", help="keep the state directories")
    args = p.parse_args(argv)
    scenarios = [s for s in args.scenarios.split(",") if s]
    if not scenarios or any(s not in SCENARIOS for s in scenarios) or args.trials < 1:
        p.error("bad --scenarios or --trials")
    rng = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="kill9-"))
    dirs = {s: work / s for s in scenarios}
    mounted = []
    if "disk-full" in dirs:
        if _mount_small_disk(dirs["disk-full"]):
            mounted.append(dirs["disk-full"])
        else:
            print("kill9: cannot mount a tmpfs (not root?): skipping disk-full", file=sys.stderr)
            scenarios.remove("disk-full")
    for d in dirs.values():
        d.mkdir(parents=True, exist_ok=True)
    results: list[Trial] = []
    started = time.monotonic()
    try:
        for n in range(args.trials):
            scenario = scenarios[n % len(scenarios)]
            try:
                trial = run_trial(scenario, dirs[scenario], work / f"{scenario}.stderr", rng)
            except RuntimeError as err:
                trial = Trial(scenario, problems=[str(err)])
            if trial.leftovers_after_boot:
                trial.problems.append(f"{trial.leftovers_after_boot} temporary files left after the boot")
            results.append(trial)
            status = "; ".join(trial.problems) or "ok"
            print(f"trial {n + 1:3d} {scenario:10s} acked {trial.acked:4d} newest due {trial.newest_due:4d} "
                  f"stored {trial.stored} temp files {trial.leftovers_before_boot} {trial.setting}: {status}", flush=True)
    finally:
        for d in mounted:
            subprocess.run(["umount", "-l", str(d)], check=False)
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    failed = [t for t in results if t.problems]
    by_scenario = Counter(t.scenario for t in results)
    print(f"\n{len(results)} trials in {time.monotonic() - started:.0f} s "
          f"({', '.join(f'{s} {k}' for s, k in by_scenario.items())}): {len(failed)} failed; "
          f"{sum(t.acked for t in results)} values acknowledged; "
          f"{sum(t.leftovers_before_boot for t in results)} temporary files found at boot")
    for t in failed:
        print(f"  {t.scenario}: {'; '.join(t.problems)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
