"""Log download with MAVProxy's `log` module against the real `hytaq-sitl` (SPEC §17).

The state directory is used twice: the first run leaves a closed log
(00000001.BIN), the second writes 00000002.BIN while MAVProxy lists both and
downloads them. The closed log must come back byte-identical; the log being
written comes back as the bytes logged up to the request, so its download
must be a prefix of the file the run leaves, at least as long as listed.
"""

from __future__ import annotations

import re

import pytest
from mavproxy_helper import MAVPROXY, MavProxy
from sitl_process import Link, Sitl

pytestmark = [pytest.mark.e2e, pytest.mark.peer,
              pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy not installed")]
SPEEDUP = 5.0


def test_mavproxy_lists_and_downloads_logs(tmp_path):
    state = tmp_path / "vehicle"
    first = Sitl(state, speedup=SPEEDUP, log=True)
    link = Link(first.tcp_url)
    link.advance(3.0)
    link.close()
    assert first.stop() == 0
    closed = state / "logs" / "00000001.BIN"
    assert closed.stat().st_size > 10_000

    sitl = Sitl(state, speedup=SPEEDUP, log=True)
    mp = MavProxy(sitl.tcp_url, tmp_path)
    try:
        mp.prompt()
        mp.run("module load log", r"Loaded module log")
        mp.child.sendline("log list")
        listed = {}
        for _ in range(2):
            mp.child.expect(r"Log (\d+)\s+numLogs (\d+) lastLog (\d+) size (\d+)")
            log_id, num_logs, last, size = map(int, mp.child.match.groups())
            assert (num_logs, last) == (2, 2)
            listed[log_id] = size
        assert sorted(listed) == [1, 2]
        assert listed[1] == closed.stat().st_size

        got_closed = tmp_path / "closed.bin"
        mp.run(f"log download 1 {got_closed}", rf"Finished downloading {re.escape(str(got_closed))}")
        latest = tmp_path / "latest.bin"
        done = mp.run(f"log download latest {latest}",
                      rf"Finished downloading {re.escape(str(latest))} \((\d+) bytes")
        assert int(re.search(r"\((\d+) bytes", done).group(1)) == latest.stat().st_size
    finally:
        mp.close()
    assert sitl.stop() == 0

    assert got_closed.read_bytes() == closed.read_bytes()
    written = (state / "logs" / "00000002.BIN").read_bytes()
    downloaded = latest.read_bytes()
    assert len(downloaded) >= listed[2]
    assert written[:len(downloaded)] == downloaded


def download(link: Link, log_id: int) -> tuple[bytes, float, int]:
    """Log `log_id` by LOG_REQUEST_DATA: its bytes, the simulated seconds it took,
    and the HEARTBEATs received meanwhile."""
    link.drain()
    start_s = link.elapsed_s
    link.mav.log_request_data_send(*link.target, log_id, 0, 0xFFFFFFFF)
    pieces: dict[int, bytes] = {}
    heartbeats = 0
    while True:
        msg = link.wait(["LOG_DATA", "HEARTBEAT"], sim_timeout_s=20.0)
        if msg.get_type() == "HEARTBEAT":
            heartbeats += 1
            continue
        pieces[msg.ofs] = bytes(msg.data[:msg.count])
        if msg.count < 90:
            break
    data = b"".join(pieces[ofs] for ofs in sorted(pieces))
    return data, link.elapsed_s - start_s, heartbeats


def test_download_at_rest_and_armed_with_the_telemetry_going_on(tmp_path):
    state = tmp_path / "vehicle"
    first = Sitl(state, speedup=SPEEDUP, log=True)
    link = Link(first.tcp_url)
    link.advance(5.0)
    link.close()
    assert first.stop() == 0
    closed = (state / "logs" / "00000001.BIN").read_bytes()

    sitl = Sitl(state, speedup=SPEEDUP, log=True)
    link = Link(sitl.tcp_url)
    try:
        data, rest_s, _ = download(link, 1)
        assert data == closed
        assert link.arm(force=True).result == 0
        data, armed_s, heartbeats = download(link, 1)
        assert data == closed
        assert heartbeats >= int(armed_s) - 1  # 1 Hz all along
        print(f"{len(closed)} bytes: at rest {len(closed) / rest_s:.0f} B/s, "
              f"armed {len(closed) / armed_s:.0f} B/s (simulated)")
    finally:
        link.close()
    assert sitl.stop() == 0
