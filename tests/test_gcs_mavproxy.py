"""MAVProxy, headless, against the GCS over a fake vehicle in a separate process.

The end-to-end version over the real `hytaq-sitl` lives with the program's
own tests; this one shows that MAVProxy takes the GCS for ArduPilot.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from mavproxy_helper import MAVPROXY, MavProxy

HARNESS = Path(__file__).with_name("gcs_harness.py")

pytestmark = [pytest.mark.peer, pytest.mark.slow, pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy not installed")]


@pytest.fixture
def vehicle_url():
    proc = subprocess.Popen([sys.executable, str(HARNESS), "300", "tcp:127.0.0.1:0"],  # stopped below
                            stdout=subprocess.PIPE, text=True, cwd=HARNESS.parent)
    try:
        ready = proc.stdout.readline().split()
        assert ready[0] == "READY"
        yield ready[1]
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_mavproxy_modes_params_and_arming(vehicle_url, tmp_path):
    mp = MavProxy(vehicle_url, tmp_path)
    try:
        assert mp.prompt("STABILIZE") == "STABILIZE"
        mp.run("", r"Received \d+ parameters")
        assert mp.run("mode ROLLING", r"Got COMMAND_ACK: DO_SET_MODE: \w+").endswith("ACCEPTED")
        assert mp.prompt("ROLLING") == "ROLLING"
        assert mp.run("mode AUTO", r"Got COMMAND_ACK: DO_SET_MODE: \w+").endswith("FAILED")
        assert mp.run("param show SR0_EXTRA1", r"SR0_EXTRA1\s+\S+").split()[-1] == "10.0"
        mp.child.sendline("param set GRND_SPD_P 0.35")
        fetched = mp.run("param fetch GRND_SPD_P", r"GRND_SPD_P\s+=?\s*[-\d.]+\d")
        assert float(fetched.split()[-1]) == pytest.approx(0.35)
        assert mp.run("arm throttle",
                      r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: \w+").endswith("ACCEPTED")
    finally:
        mp.close()
