"""MAVSDK's LogFiles plugin against the real `hytaq-sitl` (SPEC §17).

The first run of the state directory leaves a closed log; in the second,
MAVSDK-Python (`mavsdk_logs_client.py`, in a subprocess under a timeout)
lists both logs with `get_entries()` and fetches them with
`download_log_file()`. The closed log comes back byte-identical, the one
being written as the bytes logged up to its listing: a prefix of the file.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mavsdk", minversion="4.1", reason="MAVSDK-Python 4.x (native) not installed")

from sitl_process import Link, Sitl, free_port  # noqa: E402

pytestmark = [pytest.mark.e2e, pytest.mark.peer]
CLIENT = Path(__file__).with_name("mavsdk_logs_client.py")
CLIENT_TIMEOUT_S = 120.0
SPEEDUP = 2.0


def test_mavsdk_lists_and_downloads_logs(tmp_path):
    state = tmp_path / "vehicle"
    first = Sitl(state, speedup=SPEEDUP, log=True)
    link = Link(first.tcp_url)
    link.advance(3.0)
    link.close()
    assert first.stop() == 0

    port = free_port()
    out = tmp_path / "downloads"
    out.mkdir()
    sitl = Sitl(state, "--out", f"udpout:127.0.0.1:{port}", speedup=SPEEDUP, log=True)
    stderr_path = tmp_path / "mavsdk.stderr"
    try:
        with open(stderr_path, "wb") as err:
            done = subprocess.run([sys.executable, str(CLIENT), str(port), str(out)],
                                  stdout=subprocess.PIPE, stderr=err, timeout=CLIENT_TIMEOUT_S,
                                  stdin=subprocess.DEVNULL)
    finally:
        assert sitl.stop() == 0
    lines = done.stdout.decode(errors="replace").splitlines()
    steps = [json.loads(line) for line in lines]
    assert done.returncode == 0, "\n".join(lines) + stderr_path.read_text(errors="replace")[-3000:]

    logs = state / "logs"
    (entries,) = [s["entries"] for s in steps if s["step"] == "entries"]
    assert [e["id"] for e in entries] == [1, 2]
    assert entries[0]["size_bytes"] == (logs / "00000001.BIN").stat().st_size
    assert (out / "1.bin").read_bytes() == (logs / "00000001.BIN").read_bytes()
    downloaded = (out / "2.bin").read_bytes()
    assert len(downloaded) == entries[1]["size_bytes"]
    assert (logs / "00000002.BIN").read_bytes()[:len(downloaded)] == downloaded
    assert "Timeout" not in stderr_path.read_text(errors="replace")  # nothing lost, nothing retried
