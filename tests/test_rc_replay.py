"""tools/rc_replay.py: live replay into a running emulator, on the vehicle's clock.

A live tool acts on what it last heard: its overrides land one host
reaction time after the vehicle's clock passed a row, and that delay counts
in simulated time multiplied by the speedup. The emulator runs at speedup 1
here, so the tolerance of 0.06 simulated s on a row's time is 60 ms of the
host's reaction time, and waits start once the tool says it is connected.
"""

from __future__ import annotations

import errno
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import DFReader

from sitl.vehicle_handle import SitlProcess, Vehicle

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "rc_replay.py"
SPEEDUP = 1
pytestmark = [pytest.mark.e2e, pytest.mark.slow]

# Arm with the rudder, then ALT_HOLD, ROLLING and BRAKE from the mode switch.
MODES_CSV = """\
time_s,ch3,ch4,ch5
0.0,1000,1500,1000
0.5,,2000,
3.0,,1500,1300
5.0,,,1550
7.0,,,1800
8.0,,,
"""


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    """One emulator at --speedup 1 for the module, with a UDP output for the udpin test."""
    udp_port = _free_udp_port()
    proc = SitlProcess(["--speedup", str(SPEEDUP), "--tcp", "127.0.0.1:0", "--no-out",
                        "--out", f"udpout:127.0.0.1:{udp_port}", "--xbee", "none"],
                       tmp_path_factory.mktemp("replay"))
    proc.udp_port = udp_port
    yield proc
    assert proc.stop() == 0, proc.stderr_tail()


@pytest.fixture
def observer(sitl):
    """An independent ground station watching the vehicle (a second TCP client)."""
    v = Vehicle(sitl.tcp_url, process=sitl, speedup=SPEEDUP)
    yield v
    v.close()


def run_tool(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=timeout)


def start_tool(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(TOOL), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def connected_at_s(tool: subprocess.Popen) -> float:
    """The vehicle's time when the tool connected, from its first line (waits for it)."""
    line = tool.stderr.readline()
    found = re.search(r"at t=([0-9.]+) s", line)
    assert found, line + tool.stderr.read()
    return float(found.group(1))


def mode_log(sitl: SitlProcess) -> list[tuple[float, int]]:
    log = DFReader.DFReader_binary(str(sitl.log_path))
    return [(m.TimeUS * 1e-6, m.ModeNum) for m in iter(lambda: log.recv_match(type="MODE"), None)]


def test_live_replay_follows_the_vehicle_clock_and_releases(sitl, observer, tmp_path):
    rc = tmp_path / "modes.csv"
    rc.write_text(MODES_CSV)
    seen: list[int] = []
    armed = []
    observer.wait_mode("STABILIZE")
    tool = start_tool("--connect", sitl.tcp_url, "--release", str(rc))
    connected_at_s(tool)

    def watch(m):
        if not seen or seen[-1] != m.custom_mode:
            seen.append(m.custom_mode)
        armed.append(bool(m.base_mode & 128))
        return seen[-4:] == [2, 40, 17, 0], str(seen)  # released: the receiver's switch is low

    observer.wait_for("mode sequence", watch, timeout_s=30, types=["HEARTBEAT"])
    _, err = tool.communicate(timeout=60)
    assert tool.returncode == 0, err
    assert "rc_replay: done" in err and "\r[" not in err  # no progress bar without a terminal
    assert seen == [0, 2, 40, 17, 0] and any(armed)
    observer.delay_sim_time(0.5)  # the log is flushed at 10 Hz
    # In the vehicle's own log: the rows are 2.0 simulated seconds apart.
    changes = mode_log(sitl)[-4:]
    assert [n for _, n in changes] == [2, 40, 17, 0]
    gaps = [b[0] - a[0] for a, b in zip(changes, changes[1:])]
    assert gaps == pytest.approx([2.0, 2.0, 1.0], abs=0.06)


def write_when_read(path: Path, tool: subprocess.Popen, text_for) -> None:
    """Write `text_for()` into the FIFO `path` once `tool` opens it to read (it has started)."""
    while True:
        try:
            fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
            break
        except OSError as exc:
            if exc.errno != errno.ENXIO:
                raise
            assert tool.poll() is None, tool.communicate()[1]
            time.sleep(0.01)
    with os.fdopen(fd, "w") as fifo:
        fifo.write(text_for())


def test_from_boot_over_udp(sitl, observer, tmp_path):
    # The tool reads its file from a FIFO: the rows are written when it has
    # started, a few simulated seconds ahead of the vehicle, whatever the load.
    rc = tmp_path / "boot.csv"
    os.mkfifo(rc)
    tool = start_tool("--connect", f"udpin:127.0.0.1:{sitl.udp_port}", "--from-boot", "--release", str(rc))
    rows: dict[str, float] = {}

    def text() -> str:
        rows["at_s"] = at_s = round(observer.sim_time_s()) + 5.0  # vehicle time since boot
        return f"time_s,ch5\n0.0,1000\n{at_s},1300\n{at_s + 1.0},1300\n"

    write_when_read(rc, tool, text)
    at_s = rows["at_s"]
    assert connected_at_s(tool) < at_s - 1.0  # the switch is ahead of the tool: it follows the clock
    _, err = tool.communicate(timeout=60)
    assert tool.returncode == 0, err
    observer.wait_mode("STABILIZE", timeout_s=5)  # released
    observer.delay_sim_time(0.5)
    (t, number), (_, after) = mode_log(sitl)[-2:]
    assert (number, after) == (2, 0) and t == pytest.approx(at_s, abs=0.06)


def test_ctrl_c_exits_130_and_releases(sitl, observer, tmp_path):
    rc = tmp_path / "long.csv"
    rc.write_text("time_s,ch5\n0.0,1300\n600.0,1300\n")
    tool = start_tool("--connect", sitl.tcp_url, "--release", str(rc))
    connected_at_s(tool)
    observer.wait_mode("ALT_HOLD", timeout_s=5)
    tool.send_signal(signal.SIGINT)
    _, err = tool.communicate(timeout=60)
    assert tool.returncode == 130, err
    observer.wait_mode("STABILIZE", timeout_s=2)


@pytest.mark.parametrize("text, where", [
    ("time_s,ch5\n1.0,1300\n0.5,1000\n", ":3:"),
    ("time_s,ch5\n1.0,3000\n", ":2:"),
])
def test_bad_file_exits_2_naming_file_and_line(tmp_path, text, where):
    rc = tmp_path / "bad.csv"
    rc.write_text(text)
    done = run_tool("--connect", "tcp:127.0.0.1:1", str(rc))
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and f"{rc}{where}" in done.stderr


def test_connection_failures_exit_1(tmp_path):
    rc = tmp_path / "ok.csv"
    rc.write_text("time_s,ch5\n0.0,1000\n")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    refused = run_tool("--connect", f"tcp:127.0.0.1:{port}", str(rc))
    assert refused.returncode == 1 and "rc_replay: error" in refused.stderr
    with socket.socket() as silent:  # accepts, never speaks
        silent.bind(("127.0.0.1", 0))
        silent.listen(1)
        mute = run_tool("--connect", f"tcp:127.0.0.1:{silent.getsockname()[1]}", "--timeout", "1", str(rc))
    assert mute.returncode == 1 and "no HEARTBEAT" in mute.stderr
