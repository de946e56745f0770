"""MAVLink 2 signing against the real `hytaq-sitl` (SPEC §18): pymavlink with
the key, an intruder without it, a restart, the UDP channel and the zero key."""

from __future__ import annotations

import re
import stat
import time

import pytest
from sitl_process import HYTAQ_SITL, Link, M, Sitl

from hytaq_fw.gcs.signing import KEY_FILE, SigningStore

pytestmark = pytest.mark.e2e
KEY = bytes(range(100, 132))
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
INTRUDER = 254


def signed_link(url: str, key: bytes = KEY) -> Link:
    """A ground station with the key (pymavlink's `setup_signing`, its clock the wall clock).

    It speaks first (heartbeats), so that the vehicle takes up its timestamp
    if it is the later one; what the vehicle signed before that is refused by pymavlink
    as too old (or, just after the key was set, as unsigned) and skipped here.
    """
    link = Link(url)  # hears the vehicle (MAVLink 2) before it has the key
    link.conn.setup_signing(key, sign_outgoing=True)
    link.pending.clear()
    wall_end = time.monotonic() + link.wall_timeout_s
    next_beat = 0.0
    while True:
        if time.monotonic() >= next_beat:  # again, as MAVProxy does, in case the first came too early
            link.heartbeat()
            next_beat = time.monotonic() + 0.5
        msg = link.conn.recv_match(blocking=True, timeout=0.5)
        # pymavlink checks no signature on messages its dialect lacks (UNKNOWN_n).
        if msg is not None and msg.get_type() != "BAD_DATA" and not msg.get_type().startswith("UNKNOWN"):
            assert msg.get_signed()
            link._note(msg)
            return link
        assert time.monotonic() < wall_end, "no correctly signed message from the vehicle"


def armed(link: Link) -> bool:
    return bool(link.wait("HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def refused(intruder: Link, witness: Link, send) -> None:
    """`send` (by the intruder) gets no COMMAND_ACK and changes nothing: the
    witness's own command, sent after it, is answered first."""
    send()
    witness.sync()
    acks = [m for m in intruder.drain() if m.get_type() == "COMMAND_ACK" and m.target_system == INTRUDER]
    assert acks == []
    assert not armed(witness)


def dropped(sitl: Sitl, channel: int = 0) -> dict[str, int]:
    """The channel's drop counters from the summary printed at exit."""
    line = re.search(rf"mavlink channel {channel}: .*input dropped: (.*)", sitl.stderr_text()).group(1)
    return {} if line == "none" else {k: int(v) for k, v in (p.split() for p in line.split(", "))}


def test_signed_ground_station_works_others_are_refused_and_the_key_holds(tmp_path):
    key_file = tmp_path / "vehicle.key"
    key_file.write_text(KEY.hex() + "\n")
    state = tmp_path / "vehicle"
    with Sitl(state, "--signing-key", str(key_file)) as sitl:
        assert stat.S_IMODE((state / KEY_FILE).stat().st_mode) == 0o600
        gcs = signed_link(sitl.tcp_url)
        intruder = Link(sitl.tcp_url, source_system=INTRUDER)
        refused(intruder, gcs, lambda: intruder.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))

        # The signed station works as any other: arm, then disarm.
        frame = gcs.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs.mav)
        gcs.write(frame)
        assert gcs.wait("COMMAND_ACK", lambda m: m.command == ARM).result == M.MAV_RESULT_ACCEPTED
        assert gcs.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert gcs.arm(False).result == M.MAV_RESULT_ACCEPTED
        assert not armed(gcs)
        # The arm command heard again, byte for byte, from elsewhere: a replay.
        refused(intruder, gcs, lambda: intruder.write(frame))
        intruder.close()
        gcs.close()
    assert sitl.returncode == 0
    counts = dropped(sitl)
    assert counts.get("unsigned", 0) >= 1 and counts.get("replayed", 0) >= 1, counts
    assert SigningStore(state / KEY_FILE).load().key == KEY

    # Restarted without --signing-key: the stored key still holds.
    with Sitl(state) as sitl:
        gcs = signed_link(sitl.tcp_url)
        intruder = Link(sitl.tcp_url, source_system=INTRUDER)
        refused(intruder, gcs, lambda: intruder.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
        assert gcs.arm().result == M.MAV_RESULT_ACCEPTED
        assert gcs.arm(False).result == M.MAV_RESULT_ACCEPTED
        intruder.close()
        gcs.close()
    assert dropped(sitl).get("unsigned", 0) >= 1


def test_setup_over_udp_refused_setup_over_tcp_and_zero_key(tmp_path):
    with Sitl(tmp_path / "vehicle", "--out", "udpin:127.0.0.1:0") as sitl:
        port = sitl.ready["out"][0].rsplit(":", 1)[1]
        udp = Link(f"udpout:127.0.0.1:{port}", first_heartbeat=False)
        udp.heartbeat()  # a listening UDP port sends only once it has heard someone
        udp.wait("HEARTBEAT", sim_timeout_s=None)
        udp.mav.setup_signing_send(1, 1, list(KEY), 0)
        assert udp.wait_text("Signing setup refused") == "Signing setup refused: channel 1 is not USB"
        tcp = Link(sitl.tcp_url)
        assert tcp.arm().result == M.MAV_RESULT_ACCEPTED, "no key was set: unsigned still works"
        assert tcp.arm(False).result == M.MAV_RESULT_ACCEPTED

        # Over the TCP server (the board's USB), as MAVProxy's `signing setup` does.
        tcp.mav.setup_signing_send(1, 1, list(KEY), 0)
        tcp.conn.setup_signing(KEY, sign_outgoing=True)
        tcp.close()
        gcs = signed_link(sitl.tcp_url)
        refused(udp, gcs, lambda: udp.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
        # An all-zero key turns signing off (MAVProxy's `signing remove`).
        gcs.mav.setup_signing_send(1, 1, [0] * 32, 0)
        gcs.conn.disable_signing()
        gcs.wait_text("Signing off")
        udp.drain()
        assert udp.arm().result == M.MAV_RESULT_ACCEPTED
        assert udp.arm(False).result == M.MAV_RESULT_ACCEPTED
        udp.close()
        gcs.close()
    assert dropped(sitl, 1).get("unsigned", 0) >= 1
    assert SigningStore(tmp_path / "vehicle" / KEY_FILE).load().key == bytes(32)


def _run_cli(*args: str):
    import subprocess

    return subprocess.run([str(HYTAQ_SITL), "--speedup", "0", "--xbee", "none", "--no-out", "--no-log",
                           "--tcp", "127.0.0.1:0", "--duration", "0.1", *args],
                          capture_output=True, text=True, timeout=60)


def test_bad_key_files_exit_2(tmp_path):
    state = tmp_path / "vehicle"
    empty = tmp_path / "empty.key"
    empty.write_text("\n")
    done = _run_cli("--state-dir", str(state), "--signing-key", str(empty))
    assert done.returncode == 2 and f"{empty}:1: empty" in done.stderr
    assert not (state / KEY_FILE).exists() and not (state / "eeprom.parm").exists()
    done = _run_cli("--state-dir", str(state), "--signing-key", str(tmp_path / "missing.key"))
    assert done.returncode == 2 and "missing.key:0: cannot read" in done.stderr
    # A damaged stored key does not start the vehicle unlocked.
    state.mkdir(exist_ok=True)
    (state / KEY_FILE).write_text("key 1234\ntimestamp 5\n")
    done = _run_cli("--state-dir", str(state))
    assert done.returncode == 2 and f"{KEY_FILE}:1: key: expected 64 hex digits" in done.stderr
    passphrase = tmp_path / "phrase.txt"
    passphrase.write_text("sesame\n")
    done = _run_cli("--state-dir", str(state), "--signing-key", str(passphrase))
    assert done.returncode == 0, done.stderr
    import hashlib

    assert SigningStore(state / KEY_FILE).load().key == hashlib.sha256(b"sesame").digest()


def test_key_holds_across_a_reboot_command(tmp_path):
    key_file = tmp_path / "vehicle.key"
    key_file.write_bytes(KEY)
    with Sitl(tmp_path / "vehicle", "--signing-key", str(key_file)) as sitl:
        gcs = signed_link(sitl.tcp_url)
        assert gcs.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1).result == M.MAV_RESULT_ACCEPTED
        gcs.wait("HEARTBEAT", lambda m: gcs.reboots == 1, sim_timeout_s=10.0)
        intruder = Link(sitl.tcp_url, source_system=INTRUDER)
        refused(intruder, gcs, lambda: intruder.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
        assert gcs.arm().result == M.MAV_RESULT_ACCEPTED
        intruder.close()
        gcs.close()
