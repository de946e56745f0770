"""MAVProxy's `signing` module against the real `hytaq-sitl` (SPEC §18, CLIENTS.md):
`signing setup PASSPHRASE` sets the key over the TCP server, MAVProxy then
drives the vehicle signed, an unsigned client is refused, and after a restart
`signing key PASSPHRASE` (or a vehicle started with ``--signing-key`` holding
the passphrase) works again."""

from __future__ import annotations

import pytest
from mavproxy_helper import MAVPROXY, MavProxy
from sitl_process import Link, Sitl
from test_signing_e2e import INTRUDER, dropped, refused, signed_link

from hytaq_fw.gcs.signing import passphrase_key

pytestmark = [pytest.mark.e2e, pytest.mark.peer, pytest.mark.slow,
              pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy not installed")]
SPEEDUP = 5.0  # fast, but slow enough for MAVProxy to keep up with the telemetry
PASSPHRASE = "open-sesame"
ARM = 400


def ack(mp: MavProxy, command: str, name: str) -> str:
    """Run `command`; the MAV_RESULT name MAVProxy shows for COMMAND_ACK `name`."""
    return mp.run(command, rf"Got COMMAND_ACK: {name}: (\w+)").rsplit(" ", 1)[-1]


def drive(mp: MavProxy, sitl: Sitl) -> None:
    """MAVProxy arms and disarms; an unsigned client's arm command is refused meanwhile."""
    assert ack(mp, "arm throttle", "COMPONENT_ARM_DISARM") == "ACCEPTED"
    assert ack(mp, "disarm", "COMPONENT_ARM_DISARM") == "ACCEPTED"
    witness = signed_link(sitl.tcp_url, passphrase_key(PASSPHRASE))
    intruder = Link(sitl.tcp_url, source_system=INTRUDER)
    refused(intruder, witness, lambda: intruder.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
    intruder.close()
    witness.close()


def test_mavproxy_signing_setup_then_key_after_a_restart(tmp_path):
    state = tmp_path / "vehicle"
    with Sitl(state, speedup=SPEEDUP) as sitl:
        mp = MavProxy(sitl.tcp_url, tmp_path)
        try:
            mp.prompt("STABILIZE")
            mp.run("module load signing", r"Loaded module signing")
            mp.run(f"signing setup {PASSPHRASE}", r"Setup signing key")
            drive(mp, sitl)
        finally:
            mp.close()
    assert dropped(sitl).get("unsigned", 0) >= 1

    with Sitl(state, speedup=SPEEDUP) as sitl:
        mp = MavProxy(sitl.tcp_url, tmp_path)
        try:
            mp.prompt("STABILIZE")
            mp.run("module load signing", r"Loaded module signing")
            mp.run(f"signing key {PASSPHRASE}", r"Setup signing key")
            drive(mp, sitl)
        finally:
            mp.close()


def test_mavproxy_with_a_passphrase_given_at_start(tmp_path):
    key_file = tmp_path / "passphrase.txt"
    key_file.write_text(PASSPHRASE + "\n")
    with Sitl(tmp_path / "vehicle", "--signing-key", str(key_file), speedup=SPEEDUP) as sitl:
        mp = MavProxy(sitl.tcp_url, tmp_path)
        try:
            mp.prompt("STABILIZE")
            mp.run("module load signing", r"Loaded module signing")
            mp.run(f"signing key {PASSPHRASE}", r"Setup signing key")
            drive(mp, sitl)
        finally:
            mp.close()
