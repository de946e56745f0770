"""MAVProxy, headless, against the real `hytaq-sitl` over TCP and over UDP (SPEC §10, CLIENTS.md).

MAVProxy connects either to the TCP server (``--master=tcp:...``) or listens
for the emulator's UDP output (``--out udpout:...`` to ``--master=udpin:...``).
Its HOME holds ``.pymavlink/custom_mode_map.json`` from ``params/`` so that it
knows ROLLING by name. A pymavlink link on the TCP server checks that what
MAVProxy reports is what the vehicle did.
"""

from __future__ import annotations

import re

import pytest
from mavproxy_helper import MAVPROXY, MavProxy
from sitl_process import MODES, Link, M, Sitl, free_port

pytestmark = [pytest.mark.e2e, pytest.mark.peer, pytest.mark.slow, pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy not installed")]
SPEEDUP = 5.0  # fast, but slow enough for MAVProxy to keep up with the telemetry


@pytest.fixture(params=["tcp", "udp"])
def vehicle(request, tmp_path):
    """(emulator, MAVProxy's --master URL)."""
    if request.param == "tcp":
        sitl = Sitl(tmp_path / "vehicle", speedup=SPEEDUP)
        master = sitl.tcp_url
    else:
        port = free_port()
        sitl = Sitl(tmp_path / "vehicle", "--out", f"udpout:127.0.0.1:{port}", speedup=SPEEDUP)
        assert sitl.ready["out"] == [f"udpout:127.0.0.1:{port}"]
        master = f"udpin:127.0.0.1:{port}"
    yield sitl, master
    assert sitl.stop() == 0


def ack(mp: MavProxy, command: str, name: str) -> str:
    """Run `command`; the MAV_RESULT name MAVProxy shows for COMMAND_ACK `name`."""
    return mp.run(command, rf"Got COMMAND_ACK: {name}: (\w+)").rsplit(" ", 1)[-1]


def test_mavproxy_params_modes_and_arming(vehicle, tmp_path):
    sitl, master = vehicle
    link = Link(sitl.tcp_url, source_system=254)
    count = link.param_request("SYSID_THISMAV").param_count
    mp = MavProxy(master, tmp_path)
    try:
        assert mp.prompt("STABILIZE") == "STABILIZE"
        # The initial download, then an explicit fetch: every parameter each time.
        assert int(re.search(r"\d+", mp.run("", r"Received \d+ parameters")).group()) == count
        fetched = mp.run("param fetch", r"Received \d+ parameters")
        assert int(re.search(r"\d+", fetched).group()) == count

        mp.child.sendline("param set GRND_SPD_P 0.35")
        shown = mp.run("param show GRND_SPD_P", r"GRND_SPD_P\s+[-\d.]+")
        assert float(shown.split()[-1]) == pytest.approx(0.35)
        assert link.param_request("GRND_SPD_P").param_value == pytest.approx(0.35)
        shown = mp.run("param show FLTMODE6", r"FLTMODE6\s+[-\d.]+")
        assert float(shown.split()[-1]) == 17

        assert ack(mp, "mode ROLLING", "DO_SET_MODE") == "ACCEPTED"
        assert mp.prompt("ROLLING") == "ROLLING"
        assert link.wait("HEARTBEAT", lambda m: m.custom_mode == MODES["ROLLING"])

        assert ack(mp, "arm throttle", "COMPONENT_ARM_DISARM") == "ACCEPTED"
        assert link.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert ack(mp, "disarm", "COMPONENT_ARM_DISARM") == "ACCEPTED"
        assert link.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

        assert ack(mp, "mode AUTO", "DO_SET_MODE") == "FAILED"
        assert link.wait("HEARTBEAT").custom_mode == MODES["ROLLING"]
        assert ack(mp, "mode STABILIZE", "DO_SET_MODE") == "ACCEPTED"
        assert mp.prompt("STABILIZE") == "STABILIZE"
    finally:
        mp.close()
        link.close()
