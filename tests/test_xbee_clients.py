"""Real clients on the station port: Digi's digi-xbee library, and xbee_monitor.

digi-xbee waits for each AT reply it asks for, so these tests run the link
the way the simulator does at --speedup 1: a small thread advances simulated
time with the wall clock and writes records at a fixed rate.
"""

import csv
import io
import os
import random
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from digi.xbee.devices import Raw802Device, RemoteRaw802Device, RemoteZigBeeDevice, XBeeDevice, ZigBeeDevice
from digi.xbee.exception import InvalidOperatingModeException, TimeoutException
from digi.xbee.models.address import XBee16BitAddress, XBee64BitAddress
from digi.xbee.models.mode import OperatingMode
from digi.xbee.models.protocol import XBeeProtocol

from hytaq_fw.xbee_record import FIELDS, pack_record, unpack_record
from sitl.radio import XbeeLink, open_station_port
from sitl.radio import api_frames as af

pytestmark = pytest.mark.peer

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = "0013A20040C0FFED"


def fields_for(seq):
    """A record that exercises signs, escapes (0x7E 0x7D 0x11 0x13) and wraps."""
    return dict(seq=seq, time_boot_ms=1000 + 20 * seq, custom_mode=40, flags=0b011,
                roll_cd=-1234 + seq, pitch_cd=567, yaw_cd=(35990 + seq) % 36000,
                ground_speed_mmps=-1500, encoder_count=0x7E7D1311 + seq,
                voltage_mv=11100, current_ca=-250, power_dw=4321, consumed_mah=77,
                f1_mn=5000 + seq, f2_mn=4900, alt_cm=-30)


class PacedRadio:
    """Runs a link in simulated time that follows the wall clock (speedup 1)."""

    def __init__(self, spec="pty", record_hz=50.0, **link_args):
        self.port = open_station_port(spec)
        self.link = XbeeLink(self.port, **link_args)
        self.record_hz = record_hz
        self.sending = True
        self.seq = 0
        self.inject: list[bytes] = []    # extra vehicle packets, sent by the thread
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        t0 = time.monotonic()
        next_record_s = 0.0
        while not self._stop.is_set():
            now_s = time.monotonic() - t0
            while self.inject:
                self.link.vehicle_uart.write(self.inject.pop(0))
            while self.sending and next_record_s <= now_s:
                self.link.vehicle_uart.write(pack_record(**fields_for(self.seq)))
                self.seq += 1
                next_record_s += 1.0 / self.record_hz
            self.link.update(now_s)
            time.sleep(0.002)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.port.close()


def wait_for(predicate, timeout_s=5.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return False


def open_with_retries(device, attempts: int = 3) -> None:
    """Open a digi-xbee device, again if a busy host made it miss a reply.

    digi-xbee times its AT queries on the wall clock (the radio answers them
    within a simulated millisecond or two, as test_xbee_link.py checks), so
    on a loaded host one open in a while gives up before the answer is read.
    """
    for attempt in range(attempts):
        try:
            device.open()
            return
        except (InvalidOperatingModeException, TimeoutException):
            device.close()
            if attempt == attempts - 1:
                raise


def open_device(radio):
    device = XBeeDevice(radio.port.name, 57600)
    open_with_retries(device)
    return device


@pytest.mark.timeout(30)
@pytest.mark.parametrize("protocol", [0, 1])
@pytest.mark.parametrize("api_mode", [1, 2])
def test_digi_xbee_opens_and_receives_records(api_mode, protocol):
    with PacedRadio(api_mode=api_mode, protocol=protocol) as radio:
        # The protocol-specific classes refuse a module of the other firmware.
        # (How soon each AT query is answered is tested in simulated time in
        # test_xbee_link.py; the wall clock here depends on the host's load.)
        device = (ZigBeeDevice if protocol else Raw802Device)(radio.port.name, 57600)
        open_with_retries(device)
        try:
            assert device.operating_mode == (OperatingMode.ESCAPED_API_MODE if api_mode == 2
                                             else OperatingMode.API_MODE)
            assert device.get_protocol() == (XBeeProtocol.ZIGBEE if protocol
                                             else XBeeProtocol.RAW_802_15_4)
            assert device.get_node_id() and str(device.get_64bit_addr()) == "0013A20040C0FFEE"
            messages = []
            device.add_data_received_callback(messages.append)
            assert wait_for(lambda: len(messages) >= 10)
            for msg in messages:
                record = unpack_record(bytes(msg.data))
                assert record == fields_for(record["seq"])
                assert str(msg.remote_device.get_64bit_addr()) == VEHICLE
            seqs = [unpack_record(bytes(m.data))["seq"] for m in messages]
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))

            # Station -> vehicle, synchronous: digi-xbee checks the TX status.
            if protocol:
                remote = RemoteZigBeeDevice(device, XBee64BitAddress.from_hex_string(VEHICLE))
            else:
                remote = RemoteRaw802Device(device, XBee64BitAddress.from_hex_string(VEHICLE))
            device.send_data(remote, b"hello \x7e\x11 vehicle")
            if not protocol:
                device.send_data_16(XBee16BitAddress.from_hex_string("FFFF"), b"!")
            device.set_parameter("NI", b"BASE")
            assert device.get_parameter("NI") == b"BASE"
            assert wait_for(lambda: radio.link.stats["tx_requests"] == (1 if protocol else 2))
        finally:
            device.close()
        received = radio.link.vehicle_uart.read()
        assert received == (b"hello \x7e\x11 vehicle" + (b"" if protocol else b"!"))


@pytest.mark.timeout(30)
def test_saturated_9600_baud_stream():
    with PacedRadio(api_mode=2, baud=9600, record_hz=50.0) as radio:
        device = XBeeDevice(radio.port.name, 9600)
        open_with_retries(device)
        try:
            messages = []
            device.add_data_received_callback(messages.append)
            sent_before = radio.link.stats["records_sent"]
            time.sleep(1.5)
            radio.sending = False
            assert wait_for(lambda: radio.link.queued_bytes == 0)
            # Every record sent has reached the callback (digi-xbee reads in its own thread).
            sent = radio.link.stats["records_sent"] - sent_before
            wait_for(lambda: len(messages) >= sent)
        finally:
            device.close()
        stats = radio.link.stats
    records = [unpack_record(bytes(m.data)) for m in messages]   # all pass the CRC
    seqs = [r["seq"] for r in records]
    assert seqs == sorted(set(seqs))
    assert all(r == fields_for(r["seq"]) for r in records)
    assert stats["records_dropped_full"] > 40
    # ~53-56 bytes per frame at 960 bytes/s: about 17-18 records/s get through.
    assert 18 < len(records) < 35
    # Every record the radio sent after the callback was set arrived.
    assert stats["records_sent"] - sent_before <= len(records) <= stats["records_sent"] - sent_before + 1


@pytest.mark.timeout(30)
def test_digi_xbee_survives_malformed_frames():
    with PacedRadio(api_mode=2, record_hz=10.0) as radio:
        device = open_device(radio)
        try:
            good = af.encode_frame(bytes((0x08, 0x01)) + b"NI", True)
            bad = bytearray(good)
            bad[-1] ^= 0xFF
            corpus = [bytes(bad), good[:5], b"\x7e\xff\xff", b"\x7e\x00\x00\xff",
                      good[:-1] + b"\x7d", b"+++", b"ATCN\r", random.Random(1).randbytes(64)]
            # Inject from a second opening of the same device (the host's
            # side of the line), as a misbehaving program would.
            fd = os.open(radio.port.device, os.O_WRONLY | os.O_NOCTTY)
            try:
                for junk in corpus:
                    os.write(fd, junk)
                    time.sleep(0.02)
            finally:
                os.close(fd)
            time.sleep(0.1)
            for _ in range(3):
                assert device.get_parameter("VR") == b"\x10\xef"
            bad_frames = radio.link.stats["bad_frames"]
            assert bad_frames["checksum"] >= 1 and bad_frames["bad_length"] >= 2
            assert bad_frames["truncated"] >= 1 and bad_frames["bad_escape"] >= 1
            assert bad_frames["garbage"] > 0
        finally:
            device.close()


def run_monitor(url, *args, timeout=20):
    return subprocess.run([sys.executable, str(ROOT / "tools" / "xbee_monitor.py"), url, *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("api_mode,protocol", [(1, 0), (2, 1)])
def test_monitor_csv_over_tcp(api_mode, protocol):
    with PacedRadio("tcp:127.0.0.1:0", api_mode=api_mode, protocol=protocol,
                    record_hz=50.0) as radio:
        url = f"socket://127.0.0.1:{radio.port.address[1]}"
        first = run_monitor(url, "--api", str(api_mode), "--count", "15")
        # The radio goes on after the first monitor leaves; a second one connects.
        second = run_monitor(url, "--api", str(api_mode), "--count", "5")
    for result in (first, second):
        assert result.returncode == 0, result.stderr
        rows = list(csv.reader(io.StringIO(result.stdout)))
        assert tuple(rows[0]) == FIELDS
        records = [dict(zip(FIELDS, map(int, row))) for row in rows[1:]]
        assert all(r == fields_for(r["seq"]) for r in records)
        assert "records" in result.stderr
    assert len(first.stdout.splitlines()) == 16 and len(second.stdout.splitlines()) == 6
    last_first = int(first.stdout.splitlines()[-1].split(",")[0])
    assert int(second.stdout.splitlines()[1].split(",")[0]) > last_first
    assert radio.link.stats["connections"] == 2


@pytest.mark.timeout(30)
def test_monitor_counts_bad_records_on_pty():
    with PacedRadio("pty", api_mode=2, record_hz=20.0) as radio:
        proc = subprocess.Popen([sys.executable, str(ROOT / "tools" / "xbee_monitor.py"),
                                 radio.port.name, "--count", "20"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert wait_for(lambda: radio.port.connected)
        time.sleep(0.2)
        radio.inject.append(b"\x48\x01" + bytes(36))           # CRC wrong
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert len(out.splitlines()) == 21
    assert "1 bad records" in err


@pytest.mark.timeout(30)
def test_monitor_rejects_a_port_that_is_not_an_xbee():
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    stop = threading.Event()

    def chatter():
        conn, _ = server.accept()
        try:
            while not stop.is_set():
                conn.sendall(b"$GPGGA,123519,4807.038,N,01131.000,E*47\r\n")   # not XBee
                time.sleep(0.05)
        except OSError:
            pass                     # the monitor gave up and closed
        conn.close()

    thread = threading.Thread(target=chatter, daemon=True)
    thread.start()
    try:
        result = run_monitor(f"socket://127.0.0.1:{port}", "--timeout", "1")
    finally:
        stop.set()
        thread.join()
        server.close()
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert "no XBee API frame" in lines[0] and len(lines) <= 2
    assert result.stdout.strip() == ",".join(FIELDS)
