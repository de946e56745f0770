"""The radio link in simulated time: AT commands, pacing, drops, loss, transports.

The station's output is split into frames here by the plain rules of the
format and decoded with digi-xbee's packet classes, not with the emulator's.
"""

import io
import os
import select
import socket
import termios
from pathlib import Path

import pytest
from digi.xbee.packets.base import XBeeAPIPacket
from digi.xbee.packets.factory import build_frame

from hytaq_fw.xbee_record import RecordError, pack_record, unpack_record
from sitl.radio import XbeeLink, open_station_port
from sitl.radio import api_frames as af
from sitl.tools.xbee_monitor import Monitor

ROOT = Path(__file__).resolve().parent.parent

REGISTERS = "AP HV VR SH SL NI MY CE SM SS BD ID CH DH DL".split()


class FakePort:
    """An in-memory station port with a host attached."""

    name = "fake"
    pending_bytes = 0

    def __init__(self):
        self.to_module = bytearray()
        self.from_module = bytearray()
        self.connection_count = 1

    def read(self, max_bytes):
        data = bytes(self.to_module[:max_bytes])
        del self.to_module[:max_bytes]
        return data

    def write(self, data):
        self.from_module += data

    def flush(self):
        pass

    def take(self):
        data = bytes(self.from_module)
        self.from_module.clear()
        return data


def split(stream, api_mode):
    """Whole frames in a station byte stream, as digi-xbee packets."""
    packets = []
    if api_mode == 2:
        for chunk in stream.split(b"\x7e")[1:]:
            packets.append(build_frame(bytearray(XBeeAPIPacket.unescape_data(b"\x7e" + chunk))))
        return packets
    i = 0
    while i < len(stream):
        assert stream[i] == 0x7E
        n = int.from_bytes(stream[i + 1:i + 3], "big") + 4
        packets.append(build_frame(bytearray(stream[i:i + n])))
        i += n
    return packets


def value(pkt):
    """An AT response's value as bytes (digi-xbee gives None for none)."""
    return bytes(pkt.command_value or b"")


def at(frame_id, command, param=b"", queue=False):
    return bytes((0x09 if queue else 0x08, frame_id)) + command.encode() + param


class Bench:
    """A link on a fake port, stepped at 1 kHz of simulated time."""

    def __init__(self, **kwargs):
        self.port = FakePort()
        self.link = XbeeLink(self.port, **kwargs)
        self.t = 0.0
        self.run(0.01)
        self.port.take()   # the modem status

    def send(self, frame_data):
        self.port.to_module += af.encode_frame(frame_data, self.link.api_mode == 2)

    def run(self, duration_s, record_hz=0.0, on_record=None):
        steps = round(duration_s * 1000)
        every = round(1000 / record_hz) if record_hz else 0
        for k in range(steps):
            if every and k % every == 0 and on_record:
                on_record()
            self.t += 0.001
            self.link.update(self.t)

    def replies(self, duration_s=0.05):
        self.run(duration_s)
        return split(self.port.take(), self.link.api_mode)


def test_modem_status_when_port_opens():
    port = FakePort()
    port.connection_count = 0
    link = XbeeLink(port, api_mode=2)
    link.update(0.1)
    assert port.take() == b""
    port.connection_count = 1
    link.update(0.2)
    link.update(0.3)
    (pkt,) = split(port.take(), 2)
    assert pkt.get_frame_type_value() == 0x8A and pkt.modem_status.code == 0


@pytest.mark.parametrize("protocol,hv,vr", [(0, 0x1746, 0x10EF), (1, 0x1946, 0x23A7)])
@pytest.mark.parametrize("api_mode", [1, 2])
@pytest.mark.parametrize("queue", [False, True])
def test_at_queries_answered(protocol, hv, vr, api_mode, queue):
    bench = Bench(api_mode=api_mode, protocol=protocol)
    for i, name in enumerate(REGISTERS):
        bench.send(at(0x10 + i, name, queue=queue))   # ids 0x11, 0x13: escaped
    pkts = bench.replies()
    assert [p.get_frame_type_value() for p in pkts] == [0x88] * len(REGISTERS)
    assert [p.frame_id for p in pkts] == [0x10 + i for i in range(len(REGISTERS))]
    assert [p.command for p in pkts] == REGISTERS
    assert all(p.status.code == 0 for p in pkts)
    values = {p.command: value(p) for p in pkts}
    assert values["AP"] == bytes((api_mode,))
    assert int.from_bytes(values["HV"], "big") == hv
    assert int.from_bytes(values["VR"], "big") == vr
    assert values["NI"].strip()
    assert int.from_bytes(values["BD"], "big") == 6   # 57600
    assert bench.link.stats["at_commands"] == len(REGISTERS)


def test_at_writes_unknown_and_queue():
    bench = Bench()
    bench.send(at(1, "DL", b"\x12\x34"))
    bench.send(at(2, "DL"))
    bench.send(at(3, "ZZ"))
    bench.send(at(4, "NI", b"BASE 7"))
    bench.send(at(5, "NI", queue=True))
    bench.send(at(6, "HV", b"\x00\x01"))       # read-only
    bench.send(at(0, "NI"))                     # frame id 0: no answer
    r = bench.replies()
    assert [(p.frame_id, p.status.code) for p in r] == [(1, 0), (2, 0), (3, 2), (4, 0), (5, 0), (6, 1)]
    assert value(r[1]) == b"\x00\x00\x12\x34"
    assert value(r[4]) == b"BASE 7"
    # 0x09 writes wait for AC.
    bench.send(at(7, "CH", b"\x0e", queue=True))
    bench.send(at(8, "CH"))
    bench.send(at(9, "AC"))
    bench.send(at(10, "CH"))
    r = bench.replies()
    assert [value(p) for p in r] == [b"", b"\x0c", b"", b"\x0e"]


def test_ap_write_switches_framing_after_reply():
    bench = Bench(api_mode=2)
    bench.send(at(0x11, "AP", b"\x01"))
    bench.run(0.05)
    stream = bench.port.take()
    assert b"\x7d\x31" in stream       # the reply itself still escaped
    assert bench.link.api_mode == 1
    bench.port.to_module += af.encode_frame(at(0x11, "AP"), False)
    (pkt,) = bench.replies()
    assert value(pkt) == b"\x01"


def test_reply_not_sooner_than_1ms_after_request():
    bench = Bench(baud=57600)
    bench.send(at(1, "VR"))
    t0 = bench.t
    seen = []
    while bench.t < t0 + 0.01:
        bench.t += 0.0001
        bench.link.update(bench.t)
        if bench.port.from_module and not seen:
            seen.append(bench.t)
    # Request read at the first update after t0; first byte out one byte-time
    # after the 1 ms hold.
    assert seen and seen[0] >= t0 + 0.001 + 10 / 57600
    assert seen[0] < t0 + 0.0015 + 10 / 57600


@pytest.mark.parametrize("protocol,ftype", [(0, 0x80), (1, 0x90)])
@pytest.mark.parametrize("api_mode", [1, 2])
def test_records_arrive_as_receive_packets(protocol, ftype, api_mode):
    bench = Bench(api_mode=api_mode, protocol=protocol)
    sent = []

    def record():
        fields = dict(seq=len(sent), encoder_count=0x7E7D1311, roll_cd=-len(sent))
        sent.append(fields)
        assert bench.link.vehicle_uart.write(pack_record(**fields)) == 38

    bench.run(1.0, record_hz=10, on_record=record)
    pkts = split(bench.port.take(), api_mode)
    assert {p.get_frame_type_value() for p in pkts} == {ftype}
    assert [unpack_record(bytes(p.rf_data))["seq"] for p in pkts] == list(range(10))
    assert str(pkts[0].x64bit_source_addr) == "0013A20040C0FFED"
    assert bench.link.stats["records_sent"] == 10


def test_saturated_link_drops_whole_records():
    bench = Bench(baud=9600)
    seq = [0]

    def record():
        bench.link.vehicle_uart.write(pack_record(seq=seq[0], time_boot_ms=seq[0] * 20))
        seq[0] += 1

    bench.run(10.0, record_hz=50, on_record=record)
    stream = bench.port.take()
    assert 960 * 9.9 < len(stream) <= 960 * 10    # 8N1 at 9600 baud, kept busy
    bench.run(1.0)                               # let the queue drain
    stream += bench.port.take()
    stats = bench.link.stats
    pkts = split(stream, 2)
    seqs = [unpack_record(bytes(p.rf_data))["seq"] for p in pkts]   # every CRC checks
    assert seqs == sorted(set(seqs))
    assert stats["records_dropped_full"] > 250
    assert len(pkts) == stats["records_sent"]
    assert stats["records_sent"] + stats["records_dropped_full"] + 5 >= 500


def test_loss_is_seeded_and_whole_frames():
    def run(seed):
        bench = Bench(loss_percent=30.0, seed=seed)
        n = [0]

        def record():
            bench.link.vehicle_uart.write(pack_record(seq=n[0]))
            n[0] += 1

        bench.run(20.0, record_hz=20, on_record=record)
        return [unpack_record(bytes(p.rf_data))["seq"] for p in split(bench.port.take(), 2)], bench.link.stats

    seqs, stats = run(1)
    assert 0.3 * 400 - 30 < stats["records_lost"] < 0.3 * 400 + 30   # ~3 sigma
    assert stats["records_lost"] + len(seqs) == 400
    assert run(1)[0] == seqs and run(2)[0] != seqs


@pytest.mark.parametrize("protocol,request_frames,status_type", [
    (0, [bytes((0x00, 0x21)) + bytes.fromhex("0013A20040C0FFED") + b"\x00" + b"to vehicle",
         bytes((0x01, 0x22)) + b"\xff\xff\x00" + b"!"], 0x89),
    (1, [bytes((0x10, 0x21)) + bytes.fromhex("0013A20040C0FFED") + b"\xff\xfe\x00\x00" + b"to vehicle",
         bytes((0x10, 0x22)) + bytes.fromhex("000000000000FFFF") + b"\xff\xfe\x00\x00" + b"!"], 0x8B),
])
def test_transmit_requests_reach_vehicle(protocol, request_frames, status_type):
    bench = Bench(protocol=protocol)
    for frame in request_frames:
        bench.send(frame)
    pkts = bench.replies()
    assert [p.get_frame_type_value() for p in pkts] == [status_type, status_type]
    assert [p.frame_id for p in pkts] == [0x21, 0x22]
    status = [p.transmit_status.code for p in pkts]
    assert status == [0, 0]
    assert bench.link.vehicle_uart.read() == b"to vehicle!"
    assert bench.link.stats["tx_requests"] == 2
    # A request of the other firmware is not understood.
    bench.send(bytes((0x10 if protocol == 0 else 0x00, 0x23)) + bytes(12) + b"x")
    assert bench.replies() == []
    assert bench.link.stats["bad_frames"]["unsupported"] == 1


@pytest.mark.parametrize("api_mode", [1, 2])
def test_malformed_input_counted_and_at_still_answered(api_mode):
    bench = Bench(api_mode=api_mode)
    good = af.encode_frame(at(1, "NI"), api_mode == 2)
    bad = bytearray(good)
    bad[-1] ^= 1
    bench.port.to_module += (b"+++" + b"ATVR\r" + bytes(bad) + b"\x7e\xff\xff"
                             + b"\x7e\x00\x00\xff" + bytes(range(256)) + b"\x00" * 10)
    bench.run(1.0)                     # a mode-1 frame cut short expires
    assert bench.replies() == []
    bench.send(at(2, "NI"))
    (pkt,) = bench.replies()
    assert pkt.frame_id == 2 and value(pkt) == b"HYTAQ GCS"
    bad_frames = bench.link.stats["bad_frames"]
    assert bad_frames["checksum"] >= 1 and bad_frames["bad_length"] >= 2
    assert bad_frames["garbage"] > 0


def test_config_changes_at_run_time():
    bench = Bench(protocol=0, api_mode=2)
    bench.link.set_config(protocol=1, api_mode=1, baud=115200, loss_percent=0)
    bench.link.vehicle_uart.write(pack_record(seq=1))
    bench.port.to_module += af.encode_frame(at(1, "HV"), False)
    bench.port.to_module += af.encode_frame(at(2, "BD"), False)
    pkts = bench.replies()
    assert pkts[0].get_frame_type_value() == 0x90
    assert value(pkts[1]) == b"\x19\x46"
    assert int.from_bytes(pkts[2].command_value, "big") == 7
    with pytest.raises(ValueError):
        bench.link.set_config(api_mode=0)


def test_deterministic_bytes():
    def run():
        bench = Bench(loss_percent=10.0, seed=3, baud=19200)
        n = [0]

        def record():
            bench.link.vehicle_uart.write(pack_record(seq=n[0], alt_cm=n[0] * 3))
            n[0] += 1

        bench.send(at(1, "SL"))
        bench.run(3.0, record_hz=40, on_record=record)
        return bench.port.take()

    assert run() == run()


def test_tcp_station_port_reconnects():
    port = open_station_port("tcp:127.0.0.1:0")
    try:
        assert port.name.startswith("tcp:127.0.0.1:") and not port.name.endswith(":0")
        link = XbeeLink(port, api_mode=1)
        t = 0.0

        def step(seconds, records=True):
            nonlocal t
            for _ in range(round(seconds * 100)):
                if records:
                    link.vehicle_uart.write(pack_record(seq=round(t * 100)))
                t += 0.01
                link.update(t)

        step(0.5)                                 # nobody listening: discarded
        host, real_port = port.address
        for attempt in range(2):
            client = socket.create_connection((host, real_port), timeout=2)
            step(0.3)
            data = b""
            client.settimeout(0.2)
            try:
                while True:
                    chunk = client.recv(65536)
                    if not chunk:
                        break
                    data += chunk
            except TimeoutError:
                pass
            pkts = split(data, 1)
            assert pkts[0].get_frame_type_value() == 0x8A, attempt
            records = [unpack_record(bytes(p.rf_data)) for p in pkts[1:]]
            assert len(records) >= 25
            client.close()
            step(0.2)                            # the vehicle goes on regardless
        assert link.stats["connections"] == 2
    finally:
        port.close()


def test_bad_specs_rejected():
    for spec in ("serial", "tcp:", "tcp:localhost", "tcp:127.0.0.1:x", "none:1"):
        with pytest.raises(ValueError):
            open_station_port(spec)
    assert open_station_port("none").name == "none"


def test_pty_link_symlink(tmp_path):
    link_path = tmp_path / "xbee"
    port = open_station_port(f"pty:{link_path}")
    try:
        assert port.name == str(link_path) and link_path.resolve() == Path(port.device)
    finally:
        port.close()
    assert not link_path.exists()
    (tmp_path / "file").write_text("keep")
    with pytest.raises(ValueError):
        open_station_port(f"pty:{tmp_path / 'file'}")
    assert (tmp_path / "file").read_text() == "keep"


@pytest.mark.parametrize("target", ["file", "/dev/null", "/dev/ptmx", "missing"])
def test_pty_link_keeps_a_symlink_that_is_not_a_stale_pty(tmp_path, target):
    (tmp_path / "file").write_text("keep")
    link_path = tmp_path / "xbee"
    link_path.symlink_to(target if target.startswith("/") else tmp_path / target)
    before = os.readlink(link_path)
    with pytest.raises(ValueError, match="symlink"):
        open_station_port(f"pty:{link_path}")
    assert os.readlink(link_path) == before and (tmp_path / "file").read_text() == "keep"


def test_pty_link_replaces_a_stale_link_to_a_closed_pty(tmp_path):
    link_path = tmp_path / "xbee"
    link_path.symlink_to("/dev/pts/999999")   # what a run killed with -9 leaves
    port = open_station_port(f"pty:{link_path}")
    try:
        assert link_path.resolve() == Path(port.device)
    finally:
        port.close()


def test_record_error_is_value_error():
    assert issubclass(RecordError, ValueError)


def _read_until_quiet(fd: int, quiet_s: float = 0.2) -> bytes:
    """Everything the pty delivers (the kernel hands it over asynchronously, in chunks)."""
    data = b""
    while select.select([fd], [], [], quiet_s)[0]:
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        data += chunk
    return data


def test_pty_is_raw_for_a_plain_client():
    port = open_station_port("pty")
    try:
        link = XbeeLink(port, api_mode=1)
        for attempt in range(2):
            fd = os.open(port.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            try:
                iflag, oflag, _, lflag = termios.tcgetattr(fd)[:4]
                assert not lflag & (termios.ECHO | termios.ICANON | termios.ISIG)
                assert not iflag & (termios.IXON | termios.IXOFF | termios.ICRNL)
                assert not oflag & termios.OPOST
                t = attempt * 10.0
                for k in range(50):
                    link.vehicle_uart.write(pack_record(seq=0x1311, encoder_count=0x0D0A1311))
                    if k == 0:
                        os.write(fd, af.encode_frame(at(0x13, "NI"), False))
                    t += 0.01
                    link.update(t)
                link.update(t + 0.5)
                data = _read_until_quiet(fd)
                pkts = split(data, 1)
                assert pkts[0].get_frame_type_value() == 0x8A
                assert any(p.get_frame_type_value() == 0x88 and p.frame_id == 0x13 for p in pkts)
                records = [unpack_record(bytes(p.rf_data)) for p in pkts
                           if p.get_frame_type_value() == 0x80]
                assert len(records) == 50 and records[0]["encoder_count"] == 0x0D0A1311
                # A client that turns echo on leaves; the next one finds raw mode.
                attrs = termios.tcgetattr(fd)
                attrs[3] |= termios.ECHO | termios.ICANON
                termios.tcsetattr(fd, termios.TCSANOW, attrs)
            finally:
                os.close(fd)
            link.update(t + 0.6)
        assert not any(link.stats["bad_frames"].values())   # nothing echoed back
    finally:
        port.close()


class _CapturePort:
    """A station port that keeps what the radio writes (a host that is always there)."""

    name = "capture"
    connection_count = 1
    pending_bytes = 0
    connected = True

    def __init__(self) -> None:
        self.data = bytearray()

    def read(self, max_bytes: int) -> bytes:
        return b""

    def write(self, data: bytes) -> None:
        self.data += data

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_monitor_counts_the_records_a_full_link_dropped():
    port = _CapturePort()
    link = XbeeLink(port, api_mode=2, baud=9600)
    for seq in range(500):  # 50 records/s for 10 s: more than 9600 baud carries
        link.vehicle_uart.write(pack_record(seq=seq))
        link.update(seq * 0.02)
    link.update(12.0)
    link.vehicle_uart.write(pack_record(seq=500))  # the line is idle again: this one gets through
    link.update(13.0)
    dropped = link.stats["records_dropped_full"]
    assert dropped > 100
    out = io.StringIO()
    monitor = Monitor(escaped=True, out=out)
    monitor.feed(bytes(port.data), 13.0)
    assert monitor.records == 501 - dropped and monitor.bad_records == 0
    assert monitor.missed_records == dropped
    assert f"{dropped} missed (sequence gaps)" in monitor.summary()


def test_transmit_request_flood_is_bounded():
    """A host that sends without pause: the input waits, the vehicle's buffer and the replies are bounded."""
    bench = Bench(baud=57600)
    request = bytes((0x00, 0x01)) + bytes.fromhex("0013A20040C0FFED") + b"\x00" + bytes(100)
    frame = af.encode_frame(request, True)
    bench.port.to_module += frame * 1000
    most_queued = 0
    for _ in range(10):
        bench.run(1.0)
        most_queued = max(most_queued, bench.link.queued_bytes)
    stats = bench.link.stats
    # 10 s of a 57600-baud line carry about 500 of these 115-byte requests.
    assert 450 <= stats["tx_requests"] <= 10 * 5760 * 1.01 / len(frame)
    assert len(bench.port.to_module) >= 400 * len(frame)        # the rest waits for the line
    assert len(bench.link.vehicle_uart.read()) == 512            # the UART's receive buffer, full
    assert stats["to_vehicle_dropped_bytes"] == stats["tx_requests"] * 100 - 512
    assert most_queued <= bench.link.buffer_bytes + bench.link.reply_buffer_bytes


def test_input_is_read_at_the_serial_rate():
    bench = Bench(baud=9600)
    bench.port.to_module += af.encode_frame(at(0, "NI"), True) * 100_000   # frame id 0: no replies
    bench.run(2.0)
    taken = 800_000 - len(bench.port.to_module)
    assert 2 * 960 * 0.98 <= taken <= 2 * 960 + 960 * 0.05
    assert bench.link.stats["at_commands"] == taken // 8


def test_at_flood_does_not_starve_records():
    bench = Bench(baud=57600)
    query = af.encode_frame(at(1, "NI"), True)     # each answer is longer than its question
    seq = [0]

    def record():
        if len(bench.port.to_module) < 4096:
            bench.port.to_module += query * 512
        assert bench.link.vehicle_uart.write(pack_record(seq=seq[0])) == 38
        seq[0] += 1

    bench.run(5.0, record_hz=10, on_record=record)
    bench.port.to_module.clear()                        # the flood stops; the line drains
    bench.run(0.5)
    pkts = split(bench.port.take(), 2)
    seqs = [unpack_record(bytes(p.rf_data))["seq"] for p in pkts if p.get_frame_type_value() == 0x80]
    replies = [p for p in pkts if p.get_frame_type_value() == 0x88]
    assert seqs == list(range(50))                      # every record, in order
    stats = bench.link.stats
    assert len(replies) > 1000 and stats["replies_dropped"] > 500
    assert stats["records_dropped_full"] == 0
    assert bench.link.queued_bytes <= bench.link.buffer_bytes + bench.link.reply_buffer_bytes


def test_a_slow_pty_reader_gets_whole_frames():
    port = open_station_port("pty")
    fd = os.open(port.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        link = XbeeLink(port, api_mode=1, baud=115200)
        t = 0.0
        received = b""
        for k in range(4000):
            link.vehicle_uart.write(pack_record(seq=k & 0xFFFF, encoder_count=k))
            t += 0.01
            link.update(t)
            if k >= 3000 and k % 10 == 0:       # asleep for 30 s, then reads now and then
                received += _read_until_quiet(fd, 0.0)
        for _ in range(1000):                     # reads until the radio has nothing left
            t += 0.01
            link.update(t)
            chunk = _read_until_quiet(fd, 0.01)
            received += chunk
            if not (chunk or link.queued_bytes):
                break
        received += _read_until_quiet(fd)
        pkts = split(received, 1)                  # every frame whole, back to back
        records = [unpack_record(bytes(p.rf_data)) for p in pkts if p.get_frame_type_value() == 0x80]
        assert len(records) == link.stats["records_sent"]
        assert link.stats["records_dropped_full"] > 1000
        counts = [r["encoder_count"] for r in records]
        assert counts == sorted(counts) and counts[-1] == 3999
    finally:
        os.close(fd)
        port.close()


@pytest.mark.parametrize("offset_s", [0.0, 0.5 / 5760, 20.5 / 5760])
def test_a_new_host_gets_the_greeting_first_and_no_cut_frame(offset_s):
    """Whatever the previous host was receiving, the next one starts with modem status and whole frames."""
    port = FakePort()
    link = XbeeLink(port, api_mode=1)
    link.update(0.01)
    port.take()
    link.vehicle_uart.write(pack_record(seq=1))
    link.update(0.01 + offset_s)          # the record not started, or partly sent
    port.take()
    port.connection_count += 1
    link.vehicle_uart.write(pack_record(seq=2))
    link.update(0.1)
    link.update(0.2)
    pkts = split(port.take(), 1)
    assert pkts[0].get_frame_type_value() == 0x8A
    assert [unpack_record(bytes(p.rf_data))["seq"] for p in pkts[1:]] in ([1, 2], [2])
