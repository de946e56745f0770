"""MAVLink 2 signing in-process (SPEC §18): the key files, the store, and the
GCS library on real loopback links against pymavlink clients with the key."""

from __future__ import annotations

import hashlib
import stat

import pytest
from gcs_harness import Bench
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.gcs import GCS
from hytaq_fw.gcs.channel import DROP_REASONS, FrameParser
from hytaq_fw.gcs.signing import (
    BOOT_MARGIN,
    KEY_FILE,
    NEW_STREAM_WINDOW,
    SAVE_STEP,
    Signing,
    SigningKeyError,
    SigningStore,
    StoredKey,
    read_key_file,
)

M = mavlink
KEY = bytes(range(1, 33))
T0 = 40_000_000_000_000  # a ground station's clock: 2027, in 10 us units since 2015
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


# ---- key files ------------------------------------------------------------------------

def test_key_file_forms(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes([0, 255] * 16))
    assert read_key_file(raw) == bytes([0, 255] * 16)
    hexed = tmp_path / "hex.key"
    hexed.write_text(KEY.hex().upper() + "\n")
    assert read_key_file(hexed) == KEY
    phrase = tmp_path / "phrase.txt"
    phrase.write_text("correct-horse\n")
    # MAVProxy's `signing setup correct-horse`: SHA-256 of the ASCII passphrase.
    assert read_key_file(phrase) == hashlib.sha256(b"correct-horse").digest()
    # 32 bytes of text are a passphrase, not a key (31 characters and a newline).
    text32 = tmp_path / "text32.txt"
    text32.write_text("a" * 31 + "\n")
    assert read_key_file(text32) == hashlib.sha256(b"a" * 31).digest()


@pytest.mark.parametrize("content, line, reason", [
    (b"", 1, "empty"),
    (b"  \n", 1, "empty"),
    (b"caf\xc3\xa9\n", 1, "neither 32 raw bytes nor ASCII"),
    (b"one\ntwo\n", 2, "one line"),
    (b"x" * 5000, 0, "too long"),
])
def test_bad_key_files(tmp_path, content, line, reason):
    path = tmp_path / "bad.key"
    path.write_bytes(content)
    with pytest.raises(SigningKeyError) as err:
        read_key_file(path)
    assert err.value.line == line and reason in err.value.reason
    assert str(err.value).startswith(f"{path}:{line}: ")
    with pytest.raises(SigningKeyError, match="cannot read"):
        read_key_file(tmp_path / "missing.key")


def test_store_round_trip_private_and_strict(tmp_path):
    store = SigningStore(tmp_path / KEY_FILE)
    assert store.load() is None
    (tmp_path / f".{KEY_FILE}.abc.tmp").write_text("left by a crash")
    store.save(StoredKey(KEY, 123456))
    assert stat.S_IMODE((tmp_path / KEY_FILE).stat().st_mode) == 0o600
    assert store.load() == StoredKey(KEY, 123456)
    assert not list(tmp_path.glob("*.tmp")), "a crash's temporary file is removed at load"
    text = (tmp_path / KEY_FILE).read_text()
    for bad, line in [(text.replace("timestamp 123456", "timestamp -5"), 3),
                      (text.replace(KEY.hex(), KEY.hex()[:-2]), 2),
                      (text + "colour blue\n", 4),
                      ("key " + KEY.hex() + "\n", 0)]:
        (tmp_path / KEY_FILE).write_text(bad)
        with pytest.raises(SigningKeyError) as err:
            store.load()
        assert err.value.line == line


# ---- the verifier ---------------------------------------------------------------------

def _signed_frame(key: bytes, timestamp: int, link_id: int = 3, sysid: int = 255,
                  msg: M.MAVLink_message | None = None) -> bytes:
    mav = M.MAVLink(None, sysid, 190)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    return (msg or M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)).pack(mav)


def _parser(signing: Signing) -> tuple[FrameParser, dict[str, int]]:
    dropped = dict.fromkeys(DROP_REASONS, 0)
    parser = FrameParser(M.MAVLink(None), dropped)
    parser.signing = signing
    return parser, dropped


def test_verifier_reasons():
    signing = Signing(KEY, T0)
    parser, dropped = _parser(signing)
    good = _signed_frame(KEY, T0 + 5)
    assert [m.get_type() for m in parser.feed(good)] == ["HEARTBEAT"]
    assert signing.timestamp == T0 + 5, "the vehicle's timestamp follows what it accepts"
    assert parser.feed(good) == [] and dropped["replayed"] == 1
    assert parser.feed(_signed_frame(KEY, T0 + 5)) == [] and dropped["replayed"] == 2
    assert len(parser.feed(_signed_frame(KEY, T0 + 6))) == 1
    assert parser.feed(_signed_frame(bytes(32 * [7]), T0 + 9)) == [] and dropped["bad_signature"] == 1
    unsigned = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(M.MAVLink(None, 255, 190))
    assert parser.feed(unsigned) == [] and dropped["unsigned"] == 1
    v1 = M.MAVLink(None, 255, 190)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    assert parser.feed(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(v1, force_mavlink1=True)) == []
    assert dropped["unsigned"] == 2
    # A radio's own status passes unsigned, as ArduPilot lets it.
    radio = M.MAVLink_radio_status_message(200, 190, 80, 20, 20, 0, 0).pack(M.MAVLink(None, 51, 68))
    assert [m.get_type() for m in parser.feed(radio)] == ["RADIO_STATUS"]
    # A forged frame does not move its stream: the next genuine one still passes.
    forged = bytearray(_signed_frame(KEY, T0 + 1_000_000))
    forged[-1] ^= 1
    assert parser.feed(bytes(forged)) == [] and dropped["bad_signature"] == 2
    assert len(parser.feed(_signed_frame(KEY, T0 + 7))) == 1
    assert dropped["bad_crc"] == dropped["garbage"] == dropped["truncated"] == 0


def test_new_streams_and_the_window():
    signing = Signing(KEY, T0)
    parser, dropped = _parser(signing)
    # A new stream may start up to a minute behind the vehicle, not more.
    assert len(parser.feed(_signed_frame(KEY, T0 - NEW_STREAM_WINDOW, link_id=1))) == 1
    assert parser.feed(_signed_frame(KEY, T0 - NEW_STREAM_WINDOW - 1, link_id=2)) == []
    assert dropped["replayed"] == 1
    # Streams are told apart by link id and sender.
    assert len(parser.feed(_signed_frame(KEY, T0 + 1, link_id=2))) == 1
    assert len(parser.feed(_signed_frame(KEY, T0 + 1, link_id=2, sysid=254))) == 1


def test_refused_frame_does_not_hide_the_next(tmp_path):
    parser, dropped = _parser(Signing(KEY, T0))
    unsigned = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(M.MAVLink(None, 255, 190))
    good = _signed_frame(KEY, T0 + 1)
    out = parser.feed(unsigned + good + b"\x00garbage" + _signed_frame(KEY, T0 + 2))
    assert len(out) == 2 and dropped["unsigned"] == 1 and dropped["garbage"] == 1


# ---- the GCS library ------------------------------------------------------------------

@pytest.fixture
def bench(tmp_path):
    """A GCS on a TCP server (channel 0) and a UDP listener (channel 1), storing its key in tmp_path."""
    b = Bench(("tcp:127.0.0.1:0", "udpin:127.0.0.1:0"))
    b.gcs = GCS(b.vehicle, b.endpoints, signing_store=SigningStore(tmp_path / KEY_FILE))
    b.vehicle.gcs = b.gcs
    yield b
    b.close()


def _heard(bench: Bench, conn) -> None:
    """pymavlink speaks MAVLink 2 (which signing needs) once it has heard it."""
    if not conn.mavlink20():
        assert bench.wait(conn, "HEARTBEAT")
    assert conn.mavlink20()


def _keyed(bench: Bench, conn, key: bytes = KEY, timestamp: int = T0) -> None:
    _heard(bench, conn)
    conn.setup_signing(key, sign_outgoing=True, initial_timestamp=timestamp, link_id=7)


def _setup(bench: Bench, conn, key: bytes = KEY, timestamp: int = T0) -> None:
    _heard(bench, conn)
    conn.mav.setup_signing_send(1, 1, list(key), timestamp)
    bench.step(2)
    bench.collect(conn, 0.0)  # what was sent before the change (unsigned); the rest is signed


def _arm(bench: Bench, conn):
    conn.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    return bench.wait(conn, "COMMAND_ACK", lambda m: m.command == ARM, max_steps=50)


def test_setup_signs_everything_and_refuses_unsigned(bench, tmp_path):
    gcs_link = bench.tcp_client()
    _setup(bench, gcs_link)
    _keyed(bench, gcs_link)
    beats = [m for m in bench.collect(gcs_link, 1.5) if m.get_type() == "HEARTBEAT"]
    assert beats and all(m.get_signed() for m in beats)
    assert gcs_link.mav.signing.goodsig_count > 0 and gcs_link.mav.signing.badsig_count == 0
    assert gcs_link.mav.signing.stream_timestamps, "verified by the client's own key"
    stored = SigningStore(tmp_path / KEY_FILE).load()
    assert stored is not None and stored.key == KEY and stored.timestamp >= T0

    intruder = bench.tcp_client(source_system=254)
    assert _arm(bench, intruder) is None, "an unsigned command is not answered"
    assert not bench.vehicle.called("arm")
    assert bench.gcs.stats[0].dropped["unsigned"] >= 1

    ack = _arm(bench, gcs_link)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert bench.vehicle.called("arm") == [("arm", False)]


def test_replayed_and_wrongly_signed_are_refused(bench):
    gcs_link = bench.tcp_client()
    _setup(bench, gcs_link)
    _keyed(bench, gcs_link)
    frame = gcs_link.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs_link.mav)
    gcs_link.write(frame)
    assert bench.wait(gcs_link, "COMMAND_ACK", lambda m: m.command == ARM, max_steps=50)
    bench.vehicle.armed = False
    bench.vehicle.calls.clear()
    gcs_link.write(frame)  # the same bytes again: a replay
    assert bench.wait(gcs_link, "COMMAND_ACK", lambda m: m.command == ARM, max_steps=50) is None
    assert not bench.vehicle.called("arm") and bench.gcs.stats[0].dropped["replayed"] == 1

    other = bench.tcp_client(source_system=253)
    _heard(bench, other)
    # The wrong key; it reads the vehicle's frames all the same.
    other.setup_signing(bytes(32 * [9]), True, allow_unsigned_callback=lambda mav, msg_id: True,
                        initial_timestamp=T0 + 100, link_id=7)
    assert _arm(bench, other) is None and bench.gcs.stats[0].dropped["bad_signature"] >= 1
    assert not bench.vehicle.called("arm")


def test_setup_refused_on_udp(bench):
    port = bench.endpoints[1].url.rsplit(":", 1)[1]
    from pymavlink import mavutil
    udp = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
    bench.clients.append(udp)
    udp.mav.setup_signing_send(1, 1, list(KEY), T0)
    refusal = bench.wait(udp, "STATUSTEXT", lambda m: "Signing setup refused" in m.text)
    assert refusal is not None and refusal.text == "Signing setup refused: channel 1 is not USB"
    assert bench.gcs.signing.signing is None
    tcp = bench.tcp_client()
    assert _arm(bench, tcp).result == M.MAV_RESULT_ACCEPTED, "still unsigned: no key was set"


def test_zero_key_turns_signing_off(bench, tmp_path):
    gcs_link = bench.tcp_client()
    _setup(bench, gcs_link)
    _keyed(bench, gcs_link)
    gcs_link.mav.setup_signing_send(1, 1, [0] * 32, 0)  # MAVProxy's `signing remove`
    gcs_link.disable_signing()
    assert bench.wait(gcs_link, "STATUSTEXT", lambda m: m.text == "Signing off")
    assert bench.gcs.signing.signing is None
    beats = [m for m in bench.collect(gcs_link, 1.5) if m.get_type() == "HEARTBEAT"]
    assert beats and not any(m.get_signed() for m in beats)
    assert _arm(bench, gcs_link).result == M.MAV_RESULT_ACCEPTED
    stored = SigningStore(tmp_path / KEY_FILE).load()
    assert stored is not None and stored.key == bytes(32) and stored.timestamp >= T0, \
        "the timestamp is kept, so it never goes back"


def test_key_survives_a_restart_and_time_goes_on(bench, tmp_path):
    gcs_link = bench.tcp_client()
    _setup(bench, gcs_link)
    _keyed(bench, gcs_link)
    bench.collect(gcs_link, 40.0)  # past a save step of simulated time
    live = bench.gcs.signing.signing.timestamp
    stored = SigningStore(tmp_path / KEY_FILE).load()
    assert live - SAVE_STEP <= stored.timestamp <= live and stored.timestamp >= T0 + SAVE_STEP
    gcs_link.close()
    bench.clients.remove(gcs_link)
    # The restart: a new GCS on the same store, its clock back at 0.
    bench.vehicle.now_us = 0
    bench.gcs = GCS(bench.vehicle, bench.endpoints, signing_store=SigningStore(tmp_path / KEY_FILE))
    bench.vehicle.gcs = bench.gcs
    restarted = bench.gcs.signing.signing
    assert restarted is not None and restarted.key == KEY
    assert restarted.timestamp == stored.timestamp + BOOT_MARGIN > live
    intruder = bench.tcp_client(source_system=254)
    assert _arm(bench, intruder) is None and not bench.vehicle.called("arm")
    keyed = bench.tcp_client()
    _keyed(bench, keyed, timestamp=0)  # listens first: its clock follows the vehicle's
    assert bench.wait(keyed, "HEARTBEAT", lambda m: m.get_signed())
    assert _arm(bench, keyed).result == M.MAV_RESULT_ACCEPTED


def test_setup_with_a_timestamp_over_48_bits_is_refused(bench, tmp_path):
    gcs_link = bench.tcp_client()
    _heard(bench, gcs_link)
    gcs_link.mav.setup_signing_send(1, 1, list(KEY), 1 << 63)
    assert bench.wait(gcs_link, "STATUSTEXT", lambda m: "timestamp over 48 bits" in m.text)
    assert bench.gcs.signing.signing is None and not (tmp_path / KEY_FILE).exists()


def test_a_key_that_cannot_be_read_at_boot_locks_the_vehicle(tmp_path):
    (tmp_path / KEY_FILE).write_text("key 12\ntimestamp 5\n")
    b = Bench(("tcp:127.0.0.1:0",))
    try:
        b.gcs = GCS(b.vehicle, b.endpoints, signing_store=SigningStore(tmp_path / KEY_FILE))
        b.vehicle.gcs = b.gcs
        assert b.gcs.signing.boot_error.endswith("key: expected 64 hex digits; all input refused")
        conn = b.tcp_client()
        conn.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)  # MAVLink 1, unsigned
        b.step(5)
        assert not b.vehicle.called("arm") and b.gcs.stats[0].dropped["unsigned"] >= 1
    finally:
        b.close()


def test_a_key_that_cannot_be_stored_is_reported(tmp_path):
    (tmp_path / "not-a-dir").write_text("")
    b = Bench(("tcp:127.0.0.1:0",))
    try:
        b.gcs = GCS(b.vehicle, b.endpoints, signing_store=SigningStore(tmp_path / "not-a-dir" / KEY_FILE))
        b.vehicle.gcs = b.gcs
        assert b.gcs.signing.boot_error is None and b.gcs.signing.signing is None
        conn = b.tcp_client()
        _heard(b, conn)
        b.collect(conn, 0.1)
        conn.mav.setup_signing_send(1, 1, list(KEY), T0)
        conn.setup_signing(KEY, sign_outgoing=True, initial_timestamp=T0, link_id=7)
        assert b.wait(conn, "STATUSTEXT", lambda m: m.text.startswith("Signing key not stored"))
        assert b.gcs.signing.signing is not None, "live all the same, as a parameter that could not be saved"
    finally:
        b.close()


def test_close_stores_the_last_timestamp(bench, tmp_path):
    gcs_link = bench.tcp_client()
    _setup(bench, gcs_link)
    bench.step(100)
    bench.gcs.close()
    assert SigningStore(tmp_path / KEY_FILE).load().timestamp == bench.gcs.signing.signing.timestamp
