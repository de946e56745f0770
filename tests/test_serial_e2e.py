"""The real `hytaq-sitl` on a serial port (``--out pty…``) with the real clients (SPEC §3, §10).

pymavlink opens ``/dev/pts/N,115200`` as it would the board's USB, and
MAVProxy ``--master=LINK,57600`` as it would a telemetry radio. The
emulator's exit summary carries the line counters, counted in simulated
time, so the byte-rate check does not depend on how fast the host reads.
"""

from __future__ import annotations

import re
import subprocess

import pytest
from mavproxy_helper import MAVPROXY, MavProxy
from sitl_process import HYTAQ_SITL, MODES, Link, M, Sitl

pytestmark = [pytest.mark.e2e, pytest.mark.peer]
SPEEDUP = 5.0  # fast, but slow enough for the clients to read every byte


def peak_bytes_per_s(stderr: str) -> list[int]:
    """Each serial port's most bytes to the host in a simulated second, from the exit summary."""
    return [int(n) for n in re.findall(r"at most (\d+) B in a simulated second", stderr)]


def test_ready_shows_each_pty_and_a_taken_link_exits_2(tmp_path):
    taken = tmp_path / "ttyTAKEN"
    taken.write_text("not a port")
    done = subprocess.run([str(HYTAQ_SITL), "--no-out", "--xbee", "none", "--tcp", "127.0.0.1:0",
                           "--out", f"pty:{taken},57600", "--state-dir", str(tmp_path), "--duration", "1"],
                          capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert done.returncode == 2 and "not ours" in done.stderr and done.stdout == ""
    assert taken.read_text() == "not a port"
    assert not (tmp_path / "eeprom.parm").exists()
    link = tmp_path / "ttyACM0"
    with Sitl(tmp_path / "v", "-I", "1", "--out", f"pty:{link},57600", "--out", "pty") as sitl:
        outs = sitl.ready["out"]
        assert len(outs) == 2 and all(re.fullmatch(r"pty:/dev/pts/\d+", o) for o in outs)
        assert outs[0] != outs[1] and outs[0] == f"pty:{link.readlink()}"
    assert sitl.returncode == 0 and not link.exists()


def test_pymavlink_on_a_115200_pty(tmp_path):
    """Parameters and a mode change through /dev/pts/N,115200, as through the APM2.5's USB."""
    with Sitl(tmp_path / "v", "--out", "pty,115200", speedup=SPEEDUP) as sitl:
        device = sitl.ready["out"][0][len("pty:"):]
        link = Link(f"{device},115200", wall_timeout_s=60.0)
        try:
            assert link.sysid == 1
            assert link.param_request("SYSID_THISMAV").param_value == 1
            assert link.param_set("GRND_SPD_P", 0.35).param_value == pytest.approx(0.35)
            assert link.param_request("GRND_SPD_P").param_value == pytest.approx(0.35)
            assert link.set_mode(MODES["ROLLING"]).result == M.MAV_RESULT_ACCEPTED
            assert link.wait("HEARTBEAT", lambda m: m.custom_mode == MODES["ROLLING"])
        finally:
            link.close()
    assert sitl.returncode == 0
    assert all(0 < peak <= 11520 for peak in peak_bytes_per_s(sitl.stderr_text()))


@pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy not installed")
def test_mavproxy_on_a_57600_pty(tmp_path):
    """MAVProxy on the link: detects the vehicle, downloads every parameter, changes mode, arms."""
    port = tmp_path / "ttyUSB0"
    with Sitl(tmp_path / "v", "--out", f"pty:{port},57600", speedup=SPEEDUP) as sitl:
        check = Link(sitl.tcp_url, source_system=254)
        count = check.param_request("SYSID_THISMAV").param_count
        mp = MavProxy(f"{port},57600", tmp_path, timeout_s=90.0)
        try:
            assert mp.prompt("STABILIZE") == "STABILIZE"
            received = mp.run("", r"Received \d+ parameters")
            assert int(re.search(r"\d+", received).group()) == count
            assert mp.run("mode ROLLING", r"Got COMMAND_ACK: DO_SET_MODE: (\w+)").endswith("ACCEPTED")
            assert mp.prompt("ROLLING") == "ROLLING"
            assert mp.run("arm throttle", r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: (\w+)").endswith("ACCEPTED")
            assert check.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            assert mp.run("disarm", r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: (\w+)").endswith("ACCEPTED")
        finally:
            mp.close()
            check.close()
    assert sitl.returncode == 0
    summary = sitl.stderr_text()
    # The download filled the line, and the line never carried more than 57600 baud allows.
    assert 5000 <= peak_bytes_per_s(summary)[0] <= 5760, summary
    # ... and the streams gave way to it (counted), rather than the download to them.
    thinned = re.search(r"mavlink channel 1: .*?(\d+) stream messages thinned", summary)
    assert thinned and int(thinned.group(1)) > 0, summary
