"""Drive MAVProxy headless in tests (pexpect), as CLIENTS.md describes.

`MavProxy(master_url, tmp_path)` starts ``mavproxy.py`` with HOME in a
temporary folder holding ``.pymavlink/custom_mode_map.json`` (so ROLLING has
its name), no state saved, no stream-rate requests, and only the modules a
test needs. `prompt()` waits for the mode prompt (``STABILIZE>``).
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pexpect

ROOT = Path(__file__).resolve().parents[1]
MODE_MAP = ROOT / "params" / "custom_mode_map.json"
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
FLAGS = ["--no-state", "--source-system=255", "--streamrate=-1", "--retries=0",
         "--default-modules=link,param,mode,arm,cmdlong,misc"]


def mavproxy_home(tmp_path: Path) -> Path:
    """A HOME for MAVProxy with the vehicle's mode map installed."""
    home = tmp_path / "mavproxy_home"
    (home / ".pymavlink").mkdir(parents=True, exist_ok=True)
    shutil.copy(MODE_MAP, home / ".pymavlink" / "custom_mode_map.json")
    return home


class MavProxy:
    """A headless MAVProxy connected to `master_url`."""

    def __init__(self, master_url: str, tmp_path: Path, timeout_s: float = 30.0) -> None:
        env = dict(os.environ, HOME=str(mavproxy_home(tmp_path)), PYTHONUNBUFFERED="1")
        self.child = pexpect.spawn(str(MAVPROXY), [f"--master={master_url}", *FLAGS],
                                   env=env, cwd=str(tmp_path), encoding="utf-8",
                                   timeout=timeout_s, echo=False)

    def prompt(self, mode: str = r"[A-Z_]+|Mode\(\d+\)") -> str:
        """Wait for the ``MODE>`` prompt; return the mode it shows."""
        self.child.expect(rf"({mode})> ")
        return self.child.match.group(1)

    def run(self, command: str, expect: str) -> str:
        """Send a command line and wait for `expect` (a regex); return the match."""
        self.child.sendline(command)
        self.child.expect(expect)
        return self.child.match.group(0)

    def close(self) -> None:
        """Stop MAVProxy (its `exit` lingers on its threads; a signal is quicker)."""
        self.child.close(force=True)
