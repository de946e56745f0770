"""MAVSDK-Python's Ftp plugin against the real `hytaq-sitl` (SPEC §17).

A first run writes a log; on a second run MAVSDK (in a subprocess, under a
timeout: its native calls block) lists ``/logs``, downloads the log with and
without burst reads, checks its CRC32, and uploads, renames and removes a
file in a directory it creates.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mavsdk", minversion="4.1", reason="MAVSDK-Python 4.x (native) not installed")

from sitl_process import Link, Sitl, free_port  # noqa: E402

pytestmark = [pytest.mark.e2e, pytest.mark.peer, pytest.mark.slow]
CLIENT = Path(__file__).with_name("mavsdk_ftp_client.py")
CLIENT_TIMEOUT_S = 120.0


def test_mavsdk_ftp_lists_downloads_and_manages_files(tmp_path):
    state = tmp_path / "vehicle"
    first = Sitl(state, speedup=5.0, log=True)
    link = Link(first.tcp_url)
    link.advance(2.0)
    link.close()
    assert first.stop() == 0
    log = sorted((state / "logs").glob("*.BIN"))[0]
    expected = log.read_bytes()

    port = free_port()
    sitl = Sitl(state, "--out", f"udpout:127.0.0.1:{port}", speedup=2.0)
    work = tmp_path / "client"
    work.mkdir()
    try:
        with open(tmp_path / "mavsdk.stderr", "wb") as err:
            try:
                done = subprocess.run([sys.executable, str(CLIENT), str(port), f"/logs/{log.name}", str(work)],
                                      stdout=subprocess.PIPE, stderr=err, timeout=CLIENT_TIMEOUT_S,
                                      stdin=subprocess.DEVNULL)
                stdout, code = done.stdout, done.returncode
            except subprocess.TimeoutExpired as e:
                stdout, code = e.stdout or b"", "timeout"
        lines = stdout.decode(errors="replace").splitlines()
        steps = {r["step"]: r for r in map(json.loads, lines)}
        tail = (tmp_path / "mavsdk.stderr").read_text(errors="replace")[-3000:]
        assert code == 0 and "done" in steps, f"client: {code}\n" + "\n".join(lines) + "\n" + tail
    finally:
        assert sitl.stop() == 0
    entries = {name: size for _, name, size in steps["list"]["entries"]}
    assert entries == {log.name: len(expected), "LASTLOG.TXT": (state / "logs" / "LASTLOG.TXT").stat().st_size}
    for step in ("download_burst", "download_read"):
        assert Path(steps[step]["path"]).read_bytes() == expected
    assert steps["identical"]["same"] is True
    assert steps["uploaded"]["round_trip"] is True and "removed" in steps and not (state / "work").exists()
