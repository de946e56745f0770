"""The `hytaq-sitl` command-line contract (SPEC section 3), from the outside."""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import DFReader, mavutil

from sitl.vehicle_handle import SitlProcess, Vehicle

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]
HYTAQ_SITL = shutil.which("hytaq-sitl", path=str(Path(sys.executable).parent)) or "hytaq-sitl"
QUIET = ["--no-out", "--xbee", "none", "--tcp", "127.0.0.1:0"]
# An instance number far from anything else that may run on this machine (ports 5760 + 10 N).
INSTANCE = 47


def run(*args: str, state: Path, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([HYTAQ_SITL, *args, "--state-dir", str(state)], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


def last_time_us(log_path: Path) -> int:
    log = DFReader.DFReader_binary(str(log_path))
    last = 0
    for m in iter(log.recv_msg, None):
        assert m.get_type() != "BAD_DATA"
        last = max(last, getattr(m, "TimeUS", 0))
    return last


def test_ready_line_names_every_endpoint_with_real_ports(tmp_path):
    proc = SitlProcess(["--speedup", "10", "--tcp", "127.0.0.1:0", "--out", "udpin:127.0.0.1:0",
                        "--out", "udpout:127.0.0.1:14999", "--no-out", "--xbee", "tcp:127.0.0.1:0"], tmp_path)
    try:
        line = proc.ready_line
        m = re.fullmatch(r"READY tcp=127\.0\.0\.1:(\d+) out=udpin:127\.0\.0\.1:(\d+) "
                         r"out=udpout:127\.0\.0\.1:14999 xbee=tcp:127\.0\.0\.1:(\d+)", line)
        assert m, line
        tcp_port, udp_port, xbee_port = (int(g) for g in m.groups())
        assert 0 not in (tcp_port, udp_port, xbee_port)
        # each one is open: MAVLink on TCP and UDP, radio bytes on the XBee port
        v = Vehicle(proc.tcp_url, process=proc, speedup=1)
        v.close()
        udp = mavutil.mavlink_connection(f"udpout:127.0.0.1:{udp_port}", source_system=255)
        try:
            udp.mav.heartbeat_send(6, 8, 0, 0, 0)  # the vehicle answers the last peer heard
            assert udp.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
        finally:
            udp.close()
        with socket.create_connection(("127.0.0.1", xbee_port), timeout=5) as radio:
            assert b"\x7e" in radio.recv(4096)  # an API frame's start delimiter
    finally:
        assert proc.stop() == 0
    assert proc.stdout_lines == []  # READY is the only line on stdout


def test_pty_radio_link(tmp_path):
    link = tmp_path / "radio"
    proc = SitlProcess(["--speedup", "1", "--no-out", "--tcp", "127.0.0.1:0", "--xbee", f"pty:{link}"], tmp_path)
    try:
        assert proc.ready["xbee"] == [str(link)]
        assert re.fullmatch(r"/dev/pts/\d+", os.path.realpath(link))
    finally:
        assert proc.stop() == 0
    assert not link.exists()  # removed on exit


def test_ready_with_the_default_endpoints(tmp_path, record_property):
    """Default set-up (pty radio, UDP output, TCP server), only the instance moved off the usual ports.

    How soon READY comes (SPEC section 14) depends on the host's load: it is
    recorded as a test property, a figure to watch, not asserted.
    """
    proc = SitlProcess(["-I", str(INSTANCE + 1)], tmp_path)
    try:
        assert re.fullmatch(r"/dev/pts/\d+", proc.ready["xbee"][0])
        assert proc.ready["tcp"] == [f"127.0.0.1:{5760 + 10 * (INSTANCE + 1)}"]
        record_property("ready_latency_s", round(proc.ready_latency_s, 3))
    finally:
        assert proc.stop() == 0


def test_instance_offsets_ports_and_sysid(tmp_path):
    proc = SitlProcess(["--speedup", "10", "-I", str(INSTANCE), "--xbee", "none"], tmp_path)
    try:
        assert proc.ready["tcp"] == [f"127.0.0.1:{5760 + 10 * INSTANCE}"]
        assert proc.ready["out"] == [f"udpout:127.0.0.1:{14550 + 10 * INSTANCE}"]
        v = Vehicle(proc.tcp_url, process=proc, speedup=1)
        try:
            assert v.target_system == INSTANCE + 1
            assert v.get_parameter("SYSID_THISMAV") == INSTANCE + 1
        finally:
            v.close()
    finally:
        assert proc.stop() == 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_stops_cleanly_flushing_log_and_parameters(tmp_path, sig):
    proc = SitlProcess(["--speedup", "20", *QUIET], tmp_path)
    v = Vehicle(proc.tcp_url, process=proc, speedup=20)
    try:
        v.set_parameter("GRND_SPD_MAX", 4.5)
        v.delay_sim_time(1.5)
        seen_us = int(v.sim_time_s() * 1e6)
    finally:
        v.close()
    assert proc.stop(sig) == 0, proc.stderr_tail()
    assert last_time_us(proc.log_path) >= seen_us  # the log reaches the moment of the signal
    assert re.search(r"^GRND_SPD_MAX[ ,=]+4\.5\s*$", (tmp_path / "eeprom.parm").read_text(), flags=re.M)


def test_duration_exits_0_after_that_simulated_time(tmp_path):
    done = run("--speedup", "0", "--duration", "3", *QUIET, state=tmp_path)
    assert done.returncode == 0, done.stderr
    assert re.fullmatch(r"READY tcp=127\.0\.0\.1:\d+ xbee=none\n", done.stdout)
    assert 2.9e6 <= last_time_us(tmp_path / "logs" / "00000001.BIN") <= 3.0e6


def test_python_dash_m_sitl(tmp_path):
    done = subprocess.run([sys.executable, "-m", "sitl", "--speedup", "0", "--duration", "0.5", *QUIET,
                           "--no-log", "--state-dir", str(tmp_path)],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("READY tcp=127.0.0.1:")
    assert not (tmp_path / "logs").exists()


def test_wipe_erases_stored_parameters(hytaq_sitl, tmp_path):
    state = tmp_path / "state"
    v = hytaq_sitl(state_dir=state)
    v.set_parameter("GRND_SPD_MAX", 4.5)
    assert v.stop() == 0
    v = hytaq_sitl(state_dir=state)
    assert v.get_parameter("GRND_SPD_MAX") == 4.5  # kept across a restart
    assert v.stop() == 0
    v = hytaq_sitl(state_dir=state, extra_args=["--wipe"])
    assert v.get_parameter("GRND_SPD_MAX") == 6.0  # params/hytaq.parm
    assert v.stop() == 0


BAD_RC_FILES = {
    "non-monotonic time": ("time_s,ch3\n0.0,1000\n# a comment counts as a line\n2.0,1100\n1.5,1200\n", 5),
    "PWM out of range": ("time_s,ch3,ch5\n0.0,1000,1000\n1.0,,2300\n", 3),
    "missing header": ("0.0,1000,1500\n", 1),
    "non-numeric cell": ("\n# throttle only\ntime_s,ch3\n0.0,low\n", 4),
}


@pytest.mark.parametrize("text, line", BAD_RC_FILES.values(), ids=BAD_RC_FILES.keys())
def test_bad_rc_file_exits_2_naming_file_and_line(tmp_path, text, line):
    rc = tmp_path / "bad.csv"
    rc.write_text(text)
    eeprom = tmp_path / "eeprom.parm"
    eeprom.write_text("GRND_SPD_MAX 4.5\n")
    done = run("--rc-file", str(rc), "--wipe", *QUIET, state=tmp_path)
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and f"{rc}:{line}:" in lines[0], done.stderr
    assert eeprom.read_text() == "GRND_SPD_MAX 4.5\n"  # --wipe did nothing: the store is untouched
    assert not (tmp_path / "logs").exists()


def test_bad_defaults_file_exits_2_naming_file_and_line(tmp_path):
    defaults = tmp_path / "bad.parm"
    defaults.write_text("# vehicle\nGRND_SPD_MAX 5\nGRND_PITCH ninety\n")
    done = run("--defaults", str(defaults), *QUIET, state=tmp_path / "s")
    assert done.returncode == 2
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and f"{defaults}:3" in lines[0], done.stderr
    assert not (tmp_path / "s" / "eeprom.parm").exists()


BAD_ARGUMENTS = [
    ["--speedup", "-1"], ["--surface", "ice"], ["--tcp", "nohost"], ["--xbee", "serial"],
    ["--home", "91,0,0,0"], ["--bogus"], ["--out", "udpout:127.0.0.1:0"],
    ["--speedup", "nan"], ["--speedup", "inf"], ["--speedup", "1e9"], ["--speedup", "1e-4"],
    ["-I", "255"], ["-I", "-1"], ["--seed", "-1"],
    ["--home", "41.8,-87.6,180,inf"], ["--home", "41.8,-87.6,1e300,0"], ["--home", "41,-87,nan,0"],
    ["--home", "90,0,0,0"], ["--home", "41.8,-87.6,180,1e300"],
    ["--duration", "nan"], ["--duration", "inf"], ["--duration", "-1"],
]


@pytest.mark.parametrize("args", BAD_ARGUMENTS, ids=lambda a: " ".join(a))
def test_bad_arguments_exit_2_with_one_line(tmp_path, args):
    done = run(*QUIET, *args, state=tmp_path)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("hytaq-sitl: error:"), done.stderr
    assert done.stdout == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == []   # no store, no log


def _state_is_a_file(tmp_path: Path) -> Path:
    path = tmp_path / "state"
    path.write_text("not a directory\n")
    return path


def _state_in_proc(tmp_path: Path) -> Path:
    return Path("/proc/self")   # a directory nobody, root included, may create files in


def _store_is_a_directory(tmp_path: Path) -> Path:
    (tmp_path / "state" / "eeprom.parm").mkdir(parents=True)
    return tmp_path / "state"


def _logs_is_a_file(tmp_path: Path) -> Path:
    (tmp_path / "state").mkdir()
    (tmp_path / "state" / "logs").write_text("")
    return tmp_path / "state"


@pytest.mark.parametrize("make_state", [_state_is_a_file, _state_in_proc, _store_is_a_directory, _logs_is_a_file],
                         ids=["file", "unwritable", "store is a directory", "logs is a file"])
def test_unusable_state_dir_exits_2_before_anything_runs(tmp_path, make_state):
    state = make_state(tmp_path)
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    done = run(*QUIET, "--duration", "0.1", "--speedup", "0", state=state)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("hytaq-sitl: error: --state-dir"), done.stderr
    assert done.stdout == ""
    assert sorted(str(p) for p in tmp_path.rglob("*")) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes in a read-only directory")
def test_read_only_state_dir_exits_2(tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    state.chmod(0o555)
    try:
        done = run(*QUIET, "--duration", "0.1", "--speedup", "0", state=state)
    finally:
        state.chmod(0o755)
    assert done.returncode == 2 and "--state-dir" in done.stderr, done.stderr
    assert list(state.iterdir()) == []


def test_pty_link_over_someone_elses_symlink_is_refused(tmp_path):
    mine = tmp_path / "notes.txt"
    mine.write_text("keep")
    link = tmp_path / "radio"
    link.symlink_to(mine)
    done = run("--no-out", "--tcp", "127.0.0.1:0", "--xbee", f"pty:{link}", "--duration", "0.1",
               state=tmp_path / "state")
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.splitlines()) == 1 and str(link) in done.stderr
    assert link.is_symlink() and os.readlink(link) == str(mine) and mine.read_text() == "keep"
    assert not (tmp_path / "state" / "eeprom.parm").exists()


def test_exit_summary_counts_the_radio_drops(tmp_path):
    done = run("--no-out", "--tcp", "127.0.0.1:0", "--xbee", "tcp:127.0.0.1:0", "--speedup", "0",
               "--duration", "1", "--no-log", state=tmp_path)
    assert done.returncode == 0, done.stderr
    radio = next(line for line in done.stderr.splitlines() if line.strip().startswith("radio:"))
    assert re.search(r"\d+ records sent, \d+ dropped \(link full\)", radio)
    assert re.search(r"\(0 bytes dropped, vehicle buffer full\)", radio)
    assert re.search(r"0 replies dropped \(link full\)", radio)
