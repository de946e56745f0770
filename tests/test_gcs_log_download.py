"""Log download (SPEC §17): LOG_REQUEST_LIST / LOG_ENTRY / LOG_REQUEST_DATA /
LOG_DATA / LOG_ERASE / LOG_REQUEST_END against the GCS in-process, read by
pymavlink over TCP, and paced on a slow serial link without starving the
telemetry."""

from __future__ import annotations

import os
import random
from collections import Counter
from pathlib import Path

import pytest
from gcs_harness import Bench, FakeVehicle, drain
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.gcs import GCS
from hytaq_fw.gcs.gcs import TX_RESERVE_BYTES
from hytaq_fw.gcs.log_transfer import LOG_DATA_LEN, LOG_ENTRY_FRAME_BYTES, SENDS_ARMED, SENDS_AT_REST

M = mavlink
MTIME_S = 1_700_000_000


def write_log(log_dir: Path, number: int, size: int, seed: int = 0) -> Path:
    """A log file of `size` seeded random bytes."""
    path = log_dir / f"{number:08d}.BIN"
    path.write_bytes(random.Random(seed * 1000 + number).randbytes(size))
    os.utime(path, (MTIME_S + number, MTIME_S + number))
    return path


@pytest.fixture
def logs(tmp_path):
    """Logs 1, 2 (closed) and 3 (being written) in a log directory."""
    log_dir = tmp_path / "logs"
    log_dir.mkdir()
    paths = [write_log(log_dir, n, size) for n, size in ((1, 1000), (2, 90 * 7), (3, 5000))]
    (log_dir / "LASTLOG.TXT").write_bytes(b"3\r\n")
    (log_dir / "notes.txt").write_text("not a log")
    return log_dir, paths


@pytest.fixture
def bench(logs):
    log_dir, paths = logs
    b = Bench(vehicle=FakeVehicle(log_dir=log_dir, writing_log=paths[2]))
    b.conn = b.tcp_client()
    yield b
    b.close()


def request_list(b: Bench, start: int = 0, end: int = 0xFFFF) -> list:
    b.conn.mav.log_request_list_send(1, 1, start, end)
    return [m for m in b.collect(b.conn, 0.5) if m.get_type() == "LOG_ENTRY"]


def request_data(b: Bench, log_id: int, ofs: int = 0, count: int = 0xFFFFFFFF,
                 seconds: float = 2.0) -> list:
    b.conn.mav.log_request_data_send(1, 1, log_id, ofs, count)
    return [m for m in b.collect(b.conn, seconds) if m.get_type() == "LOG_DATA"]


def joined(packets: list) -> bytes:
    return b"".join(bytes(m.data[:m.count]) for m in packets)


def test_list_gives_one_entry_per_log(bench, logs):
    _, paths = logs
    entries = request_list(bench)
    assert [e.id for e in entries] == [1, 2, 3]
    for entry, path in zip(entries, paths):
        assert (entry.num_logs, entry.last_log_num) == (3, 3)
        assert entry.size == path.stat().st_size
        assert entry.time_utc == MTIME_S + entry.id
    assert ("flush_log",) in bench.vehicle.calls  # the open log's size is current


def test_list_range_and_no_logs(bench, logs, tmp_path):
    assert [(e.id, e.num_logs) for e in request_list(bench, 2, 2)] == [(2, 3)]
    assert request_list(bench, 7, 9) == []
    bench.vehicle.log_dir = tmp_path / "empty"
    (only,) = request_list(bench)
    assert (only.id, only.num_logs, only.last_log_num, only.size) == (0, 0, 0, 0)


def test_data_comes_in_90_byte_pieces_in_order(bench, logs):
    _, paths = logs
    packets = request_data(bench, 1)
    assert [m.ofs for m in packets] == list(range(0, 1000, LOG_DATA_LEN))
    assert [m.count for m in packets] == [90] * 11 + [10]
    assert all(m.id == 1 for m in packets)
    assert joined(packets) == paths[0].read_bytes()


def test_exact_multiple_ends_without_a_short_piece(bench, logs):
    packets = request_data(bench, 2)
    assert [m.count for m in packets] == [90] * 7
    # MAVProxy then asks beyond the end: one empty LOG_DATA says "no more".
    (end,) = request_data(bench, 2, ofs=90 * 7)
    assert (end.ofs, end.count) == (630, 0)


def test_offsets_and_counts(bench, logs):
    _, paths = logs
    packets = request_data(bench, 3, ofs=180, count=100)
    assert [(m.ofs, m.count) for m in packets] == [(180, 90), (270, 10)]
    assert joined(packets) == paths[2].read_bytes()[180:280]
    (beyond,) = request_data(bench, 3, ofs=99_999)
    assert beyond.count == 0


def test_open_log_is_flushed_before_sending(bench, logs):
    _, paths = logs
    tail = b"records still in the logger's buffer"

    def flush() -> Path:
        with open(paths[2], "ab") as f:
            f.write(tail)
        bench.vehicle.writing_log = paths[2]
        return paths[2]

    bench.vehicle.flush_log = flush
    data = joined(request_data(bench, 3))
    assert data.endswith(tail) and data == paths[2].read_bytes()


class Wire:
    """The GCS on one in-process link: every update's output decoded at once."""

    def __init__(self, vehicle: FakeVehicle, buffer_bytes: int = 1 << 30) -> None:
        self.vehicle = vehicle
        self.link = SerialLink(vehicle, buffer_bytes=buffer_bytes)
        self.gcs = GCS(vehicle, [self.link])
        vehicle.gcs = self.gcs
        self._encoder = mavlink.MAVLink(None, 255, 190)

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.link.inbox += msg.pack(self._encoder)

    def step(self, mtype: str = "LOG_DATA") -> list:
        """One GCS update (20 ms); the messages of `mtype` it sent."""
        self.vehicle.now_us += 20_000
        self.gcs.update()
        out = [m for m in self.link.received if m.get_type() == mtype]
        self.link.received.clear()
        return out


def data_request(log_id: int, ofs: int = 0, count: int = 0xFFFFFFFF) -> mavlink.MAVLink_message:
    return M.MAVLink_log_request_data_message(1, 1, log_id, ofs, count)


def test_download_is_paced_per_update(logs):
    log_dir, paths = logs
    wire = Wire(FakeVehicle(log_dir=log_dir))
    wire.send(data_request(3))
    per_update = [len(wire.step()) for _ in range(4)]
    assert per_update == [SENDS_AT_REST, 56 - SENDS_AT_REST, 0, 0]  # 5000 bytes
    wire.vehicle.armed = True
    wire.send(data_request(3))
    assert [len(wire.step()) for _ in range(3)] == [SENDS_ARMED] * 3


def test_room_on_the_port_bounds_the_pieces(logs):
    log_dir, paths = logs
    wire = Wire(FakeVehicle(log_dir=log_dir), buffer_bytes=1024)
    wire.send(data_request(3))
    sent = [len(wire.step()) for _ in range(200)]
    assert 0 < max(sent) < SENDS_AT_REST and sum(sent) == 56


def test_entries_wait_for_room_on_the_port(tmp_path):
    log_dir = tmp_path / "logs"
    log_dir.mkdir()
    for number in range(1, 41):
        write_log(log_dir, number, 10)
    wire = Wire(FakeVehicle(log_dir=log_dir), buffer_bytes=TX_RESERVE_BYTES - 20)
    wire.send(M.MAVLink_log_request_list_message(1, 1, 0, 0xFFFF))
    # No room beyond the replies' reserve: nothing goes.
    assert [wire.step("LOG_ENTRY") for _ in range(50)] == [[]] * 50
    wire.link.buffer_bytes = 300
    per_update = [wire.step("LOG_ENTRY") for _ in range(400)]
    assert [m.id for sent in per_update for m in sent] == list(range(1, 41))
    assert max(map(len, per_update)) <= (300 - TX_RESERVE_BYTES) // LOG_ENTRY_FRAME_BYTES < 40


def test_request_end_stops_the_transfer(logs):
    log_dir, paths = logs
    wire = Wire(FakeVehicle(log_dir=log_dir))
    wire.vehicle.armed = True
    wire.send(data_request(3))
    assert len(wire.step()) == SENDS_ARMED
    wire.send(M.MAVLink_log_request_end_message(1, 1))
    assert [len(wire.step()) for _ in range(3)] == [0, 0, 0]
    assert not wire.gcs.logs.active


def test_unknown_log_answers_nothing_and_cancels(bench, logs):
    assert request_data(bench, 4) == []
    assert request_data(bench, 0) == []
    bench.conn.mav.log_request_data_send(1, 1, 3, 0, 0xFFFFFFFF)
    bench.step()
    bench.conn.mav.log_request_data_send(1, 1, 42, 0, 0xFFFFFFFF)
    bench.collect(bench.conn, 1.0)
    assert not bench.vehicle.gcs.logs.active


def test_erase_keeps_the_log_being_written(bench, logs):
    log_dir, paths = logs
    bench.vehicle.armed = True
    bench.conn.mav.log_erase_send(1, 1)
    texts = [m.text for m in bench.collect(bench.conn, 0.2) if m.get_type() == "STATUSTEXT"]
    assert texts == ["Log erase refused while armed"]
    assert all(p.exists() for p in paths)

    bench.vehicle.armed = False
    bench.conn.mav.log_erase_send(1, 1)
    texts = [m.text for m in bench.collect(bench.conn, 0.2) if m.get_type() == "STATUSTEXT"]
    assert texts == ["Log erase: 2 logs removed"]
    assert sorted(p.name for p in log_dir.iterdir()) == ["00000003.BIN", "LASTLOG.TXT", "notes.txt"]
    assert [(e.id, e.num_logs) for e in request_list(bench)] == [(3, 1)]


def test_messages_for_another_vehicle_are_ignored(bench, logs):
    bench.conn.mav.log_request_list_send(7, 1, 0, 0xFFFF)
    bench.conn.mav.log_erase_send(7, 1)
    assert not [m for m in bench.collect(bench.conn, 0.5) if m.get_type().startswith("LOG_")]
    assert all(p.exists() for p in logs[1])


# ---- telemetry during a download -------------------------------------------------------

class SerialLink:
    """A 57600-baud link in simulated time: the port's buffer drains at the baud rate.

    What the vehicle writes is decoded at once by a pymavlink parser (the
    rates count simulated time, so the link's latency does not matter).
    """

    def __init__(self, vehicle: FakeVehicle, baud: int = 57600, buffer_bytes: int = 512) -> None:
        self.vehicle = vehicle
        self.rate_bytes_per_us = baud / 10 / 1e6
        self.buffer_bytes = buffer_bytes
        self.queued = 0.0
        self.last_us = 0
        self.inbox = bytearray()
        self.parser = mavlink.MAVLink(None)
        self.received: list = []

    def _drain(self) -> None:
        now = self.vehicle.now_us
        self.queued = max(0.0, self.queued - (now - self.last_us) * self.rate_bytes_per_us)
        self.last_us = now

    def tx_space(self) -> int:
        self._drain()
        return int(self.buffer_bytes - self.queued)

    def read(self) -> bytes:
        data = bytes(self.inbox)
        self.inbox.clear()
        return data

    def write(self, data: bytes) -> int:
        if len(data) > self.tx_space():
            return 0
        self.queued += len(data)
        self.received += self.parser.parse_buffer(data) or []
        return len(data)


def rates_during(port_kind: str, tmp_path: Path, download: bool) -> tuple[Counter, int]:
    """HEARTBEAT and ATTITUDE per simulated second over 20 s, and the log bytes received."""
    log_dir = tmp_path / port_kind / str(download)
    log_dir.mkdir(parents=True)
    write_log(log_dir, 1, 4_000_000)
    vehicle = FakeVehicle(log_dir=log_dir)
    link = SerialLink(vehicle)
    if port_kind == "serial":
        gcs = GCS(vehicle, [link])
    else:
        b = Bench(vehicle=vehicle)
        gcs = b.gcs
        conn = b.tcp_client()
    vehicle.gcs = gcs
    msg = M.MAVLink_log_request_data_message(1, 1, 1, 0, 0xFFFFFFFF)
    received: list = []
    seconds = 20.0
    for step in range(int(1.0e6 * (seconds + 1) / 20_000)):
        if step == 50 and download:
            gcs._handle(gcs.channels[0], msg, vehicle.now_us)
        vehicle.now_us += 20_000
        gcs.update()
        if port_kind == "tcp":
            received += drain(conn)
    if port_kind == "serial":
        received = link.received
    else:
        # The rest of what the last updates sent, until the link goes quiet.
        while (msg := conn.recv_match(blocking=True, timeout=0.5)) is not None:
            received.append(msg)
        b.close()
    window = [m for m in received if m.get_type() != "LOG_DATA"]
    counts = Counter(m.get_type() for m in window)
    log_bytes = sum(m.count for m in received if m.get_type() == "LOG_DATA")
    return Counter({k: v / (seconds + 1) for k, v in counts.items()}), log_bytes


@pytest.mark.parametrize("port_kind", ["serial", "tcp"])
def test_download_does_not_starve_telemetry(port_kind, tmp_path):
    quiet, none = rates_during(port_kind, tmp_path, download=False)
    busy, log_bytes = rates_during(port_kind, tmp_path, download=True)
    assert none == 0 and log_bytes > 0
    for name in ("HEARTBEAT", "ATTITUDE"):
        assert busy[name] == pytest.approx(quiet[name], rel=0.10), (name, quiet, busy)
    print(f"{port_kind}: {log_bytes / 20.0:.0f} log bytes per simulated second")


def test_udp_output_keeps_datagrams_within_a_network_packet(tmp_path):
    """A download's update (32 LOG_DATA, 3.5 kB) goes out in datagrams of at most
    1400 bytes cut at frame boundaries (MAVSDK reads 2 kB of each)."""
    import socket

    from sitl.endpoints import DATAGRAM_BYTES, open_endpoint

    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(2.0)
    endpoint = open_endpoint(f"udpout:127.0.0.1:{receiver.getsockname()[1]}")
    try:
        log_dir = tmp_path / "logs"
        log_dir.mkdir()
        write_log(log_dir, 1, 32 * LOG_DATA_LEN)
        vehicle = FakeVehicle(log_dir=log_dir)
        gcs = GCS(vehicle, [endpoint])
        gcs.logs.handle_request_data(gcs.channels[0], data_request(1), 0)
        vehicle.now_us = 20_000
        gcs.update()
        parser = mavlink.MAVLink(None)
        pieces = []
        while len(pieces) < 32:
            datagram = receiver.recv(65536)
            assert len(datagram) <= DATAGRAM_BYTES
            msgs = parser.parse_buffer(datagram) or []
            assert parser.buf_len() == 0  # every datagram ends on a frame boundary
            pieces += [m for m in msgs if m.get_type() == "LOG_DATA"]
        assert joined(pieces) == (log_dir / "00000001.BIN").read_bytes()
    finally:
        endpoint.close()
        receiver.close()
