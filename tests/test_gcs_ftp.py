"""MAVFTP in-process: every opcode and error code, bursts, retransmission, the packed
parameters, and a path-traversal corpus that must not touch anything outside STATE_DIR."""

from __future__ import annotations

import hashlib
import os
import struct
import zlib
from pathlib import Path

import pytest
from gcs_harness import Bench, drain

from hytaq_fw.gcs import ftp
from hytaq_fw.gcs.ftp import HEADER, MAX_DATA_BYTES

PARAM_FTP = pytest.importorskip("MAVProxy.modules.lib.param_ftp")


class Reply:
    """A decoded FILE_TRANSFER_PROTOCOL reply."""

    def __init__(self, msg) -> None:
        raw = bytes(msg.payload)
        (self.seq, self.session, self.opcode, self.size, self.req_opcode, self.burst_complete,
         _, self.offset) = HEADER.unpack_from(raw)
        self.data = raw[HEADER.size:HEADER.size + self.size]
        self.target = (msg.target_system, msg.target_component)

    @property
    def error(self) -> int | None:
        return self.data[0] if self.opcode == ftp.OP_NACK else None


class Client:
    """A MAVFTP client over a pymavlink connection to the bench."""

    def __init__(self, bench: Bench, conn, session: int = 3) -> None:
        self.bench = bench
        self.conn = conn
        self.seq = 0
        self.session = session

    def send(self, opcode: int, data: bytes = b"", offset: int = 0, size: int | None = None,
             seq: int | None = None, session: int | None = None) -> int:
        seq = self.seq if seq is None else seq
        self.seq = (seq + 1) & 0xFFFF
        header = HEADER.pack(seq, self.session if session is None else session, opcode,
                             len(data) if size is None else size, 0, 0, 0, offset)
        payload = (header + data).ljust(251, b"\0")[:251]
        self.conn.mav.file_transfer_protocol_send(0, 1, 1, list(payload))
        return seq

    def replies(self, steps: int = 3) -> list[Reply]:
        out = []
        for _ in range(steps):
            self.bench.step()
            out += [Reply(m) for m in drain(self.conn) if m.get_type() == "FILE_TRANSFER_PROTOCOL"]
        return out

    def request(self, opcode: int, data: bytes = b"", **kw) -> Reply:
        seq = self.send(opcode, data, **kw)
        replies = self.replies()
        assert len(replies) == 1, replies
        reply = replies[0]
        assert reply.seq == seq + 1 and reply.req_opcode == opcode
        return reply

    def ok(self, opcode: int, data: bytes = b"", **kw) -> Reply:
        reply = self.request(opcode, data, **kw)
        assert reply.opcode == ftp.OP_ACK, (opcode, reply.data)
        return reply

    def nack(self, opcode: int, data: bytes = b"", **kw) -> int:
        reply = self.request(opcode, data, **kw)
        assert reply.opcode == ftp.OP_NACK
        return reply.data[0]

    def read_all(self, name: bytes, burst: bool = True) -> bytes:
        size = struct.unpack("<I", self.ok(ftp.OP_OPEN_FILE_RO, name).data)[0]
        out = bytearray()
        while True:
            if burst:
                self.send(ftp.OP_BURST_READ_FILE, offset=len(out), size=MAX_DATA_BYTES)
                replies = self.replies(steps=40)
                for r in replies:
                    if r.opcode == ftp.OP_ACK:
                        assert r.offset == len(out)
                        out += r.data
                last = replies[-1]
                assert last.burst_complete
                if last.opcode == ftp.OP_NACK or last.size < MAX_DATA_BYTES:
                    break
            else:
                reply = self.request(ftp.OP_READ_FILE, offset=len(out), size=MAX_DATA_BYTES)
                if reply.opcode == ftp.OP_NACK:
                    assert reply.error == ftp.ERR_EOF
                    break
                out += reply.data
        self.ok(ftp.OP_TERMINATE_SESSION)
        assert len(out) == size
        return bytes(out)


@pytest.fixture
def state(tmp_path):
    root = tmp_path / "state"
    (root / "logs").mkdir(parents=True)
    return root


@pytest.fixture
def client(state):
    b = Bench(state_dir=state)
    conn = b.tcp_client()
    yield Client(b, conn)
    b.close()


def test_list_root_logs_and_param_directory(client, state):
    (state / "logs" / "00000001.BIN").write_bytes(b"x" * 1234)
    (state / "eeprom.parm").write_bytes(b"p" * 10)
    entries = client.ok(ftp.OP_LIST_DIRECTORY, b"/").data.split(b"\0")
    assert entries[:-1] == [b"D@PARAM", b"Feeprom.parm\t10", b"Dlogs"]
    assert client.ok(ftp.OP_LIST_DIRECTORY, b"/logs").data == b"F00000001.BIN\t1234\0"
    assert client.nack(ftp.OP_LIST_DIRECTORY, b"/logs", offset=1) == ftp.ERR_EOF
    assert client.ok(ftp.OP_LIST_DIRECTORY, b"@PARAM").data.startswith(b"Fparam.pck\t")
    assert client.nack(ftp.OP_LIST_DIRECTORY, b"/nothing") == ftp.ERR_FILE_NOT_FOUND


def test_long_listing_continues_by_offset(client, state):
    names = [f"file_{i:03d}_with_a_long_name.dat" for i in range(30)]
    for n in names:
        (state / "logs" / n).write_bytes(b"")
    seen: list[bytes] = []
    while True:
        reply = client.request(ftp.OP_LIST_DIRECTORY, b"logs", offset=len(seen))
        if reply.opcode == ftp.OP_NACK:
            assert reply.error == ftp.ERR_EOF
            break
        assert len(reply.data) <= MAX_DATA_BYTES
        seen += [e for e in reply.data.split(b"\0") if e]
    assert seen == [f"F{n}\t0".encode() for n in names]


@pytest.mark.parametrize("burst", [True, False])
def test_read_a_log_by_burst_and_by_read(client, state, burst):
    data = hashlib.sha256(b"seed").digest() * 1000  # 32000 bytes, several bursts
    (state / "logs" / "00000002.BIN").write_bytes(data)
    assert client.read_all(b"/logs/00000002.BIN", burst=burst) == data


def test_burst_of_an_exact_multiple_ends_with_eof_nack(client, state):
    data = bytes(range(239)) * 3
    (state / "f.bin").write_bytes(data)
    client.ok(ftp.OP_OPEN_FILE_RO, b"f.bin")
    client.send(ftp.OP_BURST_READ_FILE, size=MAX_DATA_BYTES)
    replies = client.replies(steps=5)
    assert [r.opcode for r in replies] == [ftp.OP_ACK] * 3 + [ftp.OP_NACK]
    assert replies[-1].error == ftp.ERR_EOF and replies[-1].burst_complete
    assert b"".join(r.data for r in replies[:3]) == data
    # the burst's packets follow each other's sequence numbers
    assert [r.seq for r in replies] == [replies[0].seq + i for i in range(4)]


def test_burst_is_paced_per_update_and_by_burst_length(client, state):
    (state / "big.bin").write_bytes(b"\x55" * (MAX_DATA_BYTES * (ftp.BURST_PACKETS + 10)))
    client.ok(ftp.OP_OPEN_FILE_RO, b"big.bin")
    client.send(ftp.OP_BURST_READ_FILE, size=MAX_DATA_BYTES)
    per_update = [len(client.replies(steps=1)) for _ in range(ftp.BURST_PACKETS // ftp.BURST_PACKETS_PER_UPDATE + 2)]
    assert max(per_update) == ftp.BURST_PACKETS_PER_UPDATE
    assert sum(per_update) == ftp.BURST_PACKETS  # then the client must ask for more


class Uart:
    """A serial port at `rate_bytes` per step with a `buffer_bytes` transmit buffer."""

    def __init__(self, rate_bytes: int, buffer_bytes: int) -> None:
        self.rate_bytes = rate_bytes
        self.buffer_bytes = buffer_bytes
        self.space = buffer_bytes
        self.inbox = b""
        self.sent = bytearray()

    def read(self) -> bytes:
        data, self.inbox = self.inbox, b""
        return data

    def write(self, data: bytes) -> int:
        if len(data) > self.space:
            return 0
        self.space -= len(data)
        self.sent += data
        return len(data)

    def tx_space(self) -> int:
        return self.space

    def drain(self) -> None:
        self.space = min(self.buffer_bytes, self.space + self.rate_bytes)


def test_burst_on_a_slow_serial_port_leaves_telemetry_its_room(state):
    from gcs_harness import FakeVehicle
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from hytaq_fw.gcs import GCS

    data = bytes(range(256)) * 40
    (state / "log.bin").write_bytes(data)
    vehicle = FakeVehicle()
    uart = Uart(rate_bytes=5760 // 50, buffer_bytes=1024)  # 57600 baud, 50 Hz updates
    gcs = GCS(vehicle, [uart], state)
    gcs.schedule(gcs.channels[0]).set_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, 100_000, 0)
    client = mavlink.MAVLink(None, 255, 190)
    got: list = []

    def request(opcode: int, payload: bytes = b"", offset: int = 0, size: int | None = None) -> None:
        header = HEADER.pack(len(got), 0, opcode, len(payload) if size is None else size, 0, 0, 0, offset)
        msg = client.file_transfer_protocol_encode(0, 1, 1, list((header + payload).ljust(251, b"\0")))
        uart.inbox += msg.pack(client)

    def run(seconds: float) -> None:
        for _ in range(int(seconds * 50)):
            vehicle.now_us += 20_000
            gcs.update()
            uart.drain()
            got.extend(client.parse_buffer(bytes(uart.sent)) or [])
            uart.sent.clear()

    request(ftp.OP_OPEN_FILE_RO, b"log.bin")
    run(0.1)
    received = bytearray()
    for _ in range(20):
        request(ftp.OP_BURST_READ_FILE, offset=len(received), size=MAX_DATA_BYTES)
        run(1.0)
        for m in got:
            if m.get_type() == "FILE_TRANSFER_PROTOCOL":
                r = Reply(m)
                if r.req_opcode == ftp.OP_BURST_READ_FILE and r.opcode == ftp.OP_ACK and r.offset == len(received):
                    received += r.data
        if len(received) == len(data):
            break
    assert bytes(received) == data
    seconds = vehicle.now_us / 1e6
    attitudes = sum(m.get_type() == "ATTITUDE" for m in got)
    assert attitudes >= 9 * seconds  # 10 Hz asked: the burst did not push it out
    assert gcs.stats[0].tx_dropped == 0


def test_sessions_and_their_errors(client, state):
    (state / "a").write_bytes(b"abc")
    assert client.nack(ftp.OP_READ_FILE, size=10) == ftp.ERR_INVALID_SESSION
    client.ok(ftp.OP_OPEN_FILE_RO, b"a")
    assert client.nack(ftp.OP_OPEN_FILE_RO, b"a") == ftp.ERR_NO_SESSIONS_AVAILABLE
    assert client.nack(ftp.OP_READ_FILE, size=10, session=9) == ftp.ERR_INVALID_SESSION
    assert client.nack(ftp.OP_BURST_READ_FILE, size=10, session=9) == ftp.ERR_INVALID_SESSION
    assert client.nack(ftp.OP_TERMINATE_SESSION, session=9) == ftp.ERR_INVALID_SESSION
    assert client.nack(ftp.OP_WRITE_FILE, b"zz") == ftp.ERR_FAIL  # opened for reading
    assert client.ok(ftp.OP_READ_FILE, size=10).data == b"abc"
    assert client.nack(ftp.OP_READ_FILE, size=10, offset=3) == ftp.ERR_EOF
    client.ok(ftp.OP_RESET_SESSIONS)
    assert client.nack(ftp.OP_READ_FILE, size=10) == ftp.ERR_INVALID_SESSION
    # an idle session expires, as ArduPilot's
    client.ok(ftp.OP_OPEN_FILE_RO, b"a")
    client.bench.step(int(ftp.SESSION_TIMEOUT_US / client.bench.dt_us) + 1)
    client.ok(ftp.OP_OPEN_FILE_RO, b"a")


def test_create_write_open_wo_truncate_crc_rename_remove(client, state):
    client.ok(ftp.OP_CREATE_DIRECTORY, b"/work")
    assert client.nack(ftp.OP_CREATE_DIRECTORY, b"/work") == ftp.ERR_FILE_EXISTS
    client.ok(ftp.OP_CREATE_FILE, b"/work/new.txt")
    client.ok(ftp.OP_WRITE_FILE, b"hello ", offset=0)
    client.ok(ftp.OP_WRITE_FILE, b"world", offset=6)
    assert client.nack(ftp.OP_READ_FILE, size=5) == ftp.ERR_FAIL  # opened for writing
    client.ok(ftp.OP_TERMINATE_SESSION)
    assert (state / "work" / "new.txt").read_bytes() == b"hello world"
    client.ok(ftp.OP_OPEN_FILE_WO, b"/work/new.txt")
    client.ok(ftp.OP_WRITE_FILE, b"W", offset=6)
    client.ok(ftp.OP_TERMINATE_SESSION)
    assert (state / "work" / "new.txt").read_bytes() == b"hello World"
    assert client.nack(ftp.OP_OPEN_FILE_WO, b"/work/none") == ftp.ERR_FILE_NOT_FOUND
    crc = struct.unpack("<I", client.ok(ftp.OP_CALC_FILE_CRC32, b"/work/new.txt").data)[0]
    assert crc == zlib.crc32(b"hello World", 0xFFFFFFFF) ^ 0xFFFFFFFF
    client.ok(ftp.OP_TRUNCATE_FILE, b"/work/new.txt", offset=5)
    assert (state / "work" / "new.txt").read_bytes() == b"hello"
    client.ok(ftp.OP_RENAME, b"/work/new.txt\0/work/old.txt")
    assert not (state / "work" / "new.txt").exists()
    assert client.nack(ftp.OP_REMOVE_DIRECTORY, b"/work") == ftp.ERR_FAIL_ERRNO
    client.ok(ftp.OP_REMOVE_FILE, b"/work/old.txt")
    assert client.nack(ftp.OP_REMOVE_FILE, b"/work/old.txt") == ftp.ERR_FILE_NOT_FOUND
    assert client.nack(ftp.OP_CALC_FILE_CRC32, b"/work/old.txt") == ftp.ERR_FILE_NOT_FOUND
    client.ok(ftp.OP_REMOVE_DIRECTORY, b"/work")
    assert not (state / "work").exists()


def test_none_unknown_opcode_and_invalid_size(client):
    client.ok(ftp.OP_NONE)
    assert client.nack(16) == ftp.ERR_UNKNOWN_COMMAND  # ListDirectoryWithTime: not ArduPilot's
    assert client.nack(99) == ftp.ERR_UNKNOWN_COMMAND
    assert client.nack(ftp.OP_LIST_DIRECTORY, b"/", size=240) == ftp.ERR_INVALID_DATA_SIZE


def test_a_repeated_request_gets_the_same_reply_without_running_again(client, state):
    (state / "a").write_bytes(b"")
    seq = client.send(ftp.OP_OPEN_FILE_RO, b"a")
    first = client.replies()
    client.send(ftp.OP_OPEN_FILE_RO, b"a", seq=seq)  # the ack was "lost": ask again
    again = client.replies()
    assert [r.opcode for r in first + again] == [ftp.OP_ACK, ftp.OP_ACK]
    assert again[0].seq == first[0].seq
    assert client.bench.gcs.ftp.stats.resent == 1
    # a new request with the next number runs (the session is taken)
    assert client.nack(ftp.OP_OPEN_FILE_RO, b"a") == ftp.ERR_NO_SESSIONS_AVAILABLE


@pytest.mark.parametrize("query", [b"", b"?withdefaults=1"])
def test_packed_parameters_decode_with_mavproxy(client, query):
    table = client.bench.vehicle.params
    table.set("GRND_SPD_P", 0.35)
    table.set("WENC_CPR", 100_000)
    data = client.read_all(b"@PARAM/param.pck" + query)
    pdata = PARAM_FTP.ftp_param_decode(data)
    assert pdata is not None
    got = {n.decode(): v for n, v, _ in pdata.params}
    assert list(got) == [table.name_at(i) for i in range(len(table))]
    for name, value in got.items():
        assert value == pytest.approx(table.values[name], rel=1e-6)
    if query:
        defaults = {n.decode(): v for n, v, _ in pdata.defaults}
        assert defaults["GRND_SPD_P"] == pytest.approx(0.2)
        assert defaults["WENC_CPR"] == 4096
        assert {n: v for n, v in defaults.items()} == pytest.approx(
            {n: table.default(n) for n in got})
    else:
        assert pdata.defaults is None
    crc = struct.unpack("<I", client.ok(ftp.OP_CALC_FILE_CRC32, b"@PARAM/param.pck" + query).data)[0]
    assert crc == ftp.file_crc32(data)
    assert client.nack(ftp.OP_CREATE_FILE, b"@PARAM/param.pck") == ftp.ERR_FILE_PROTECTED
    assert client.nack(ftp.OP_OPEN_FILE_RO, b"@PARAM/param.pck?bogus=2") == ftp.ERR_FAIL
    assert client.nack(ftp.OP_OPEN_FILE_RO, b"@SYS/uarts.txt") == ftp.ERR_FILE_NOT_FOUND


def test_not_for_us_is_ignored(client, state):
    header = HEADER.pack(0, 0, ftp.OP_LIST_DIRECTORY, 1, 0, 0, 0, 0)
    client.conn.mav.file_transfer_protocol_send(0, 7, 1, list((header + b"/").ljust(251, b"\0")))
    client.conn.mav.file_transfer_protocol_send(0, 1, 99, list((header + b"/").ljust(251, b"\0")))
    assert client.replies() == []


def snapshot(top: Path) -> dict[str, tuple[int, bytes]]:
    """Every path under `top` with its mode and content (for "nothing changed")."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(top):
        for n in dirnames + filenames:
            p = Path(dirpath) / n
            st = os.lstat(p)
            out[str(p)] = (st.st_mode, p.read_bytes() if p.is_file() and not p.is_symlink() else b"")
    return out


def test_path_traversal_corpus_is_refused_and_touches_nothing_outside(client, state, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.txt").write_bytes(b"secret")
    (outside / "dir").mkdir()
    os.symlink(outside, state / "link_dir")
    os.symlink(outside / "secret.txt", state / "link_file")
    os.symlink(outside / "absent.txt", state / "dangling")
    before = snapshot(tmp_path / "outside")
    stats = client.bench.gcs.ftp.stats
    rel = os.path.relpath(outside, state).encode()
    protected = [b"../outside/secret.txt", b"/../outside/secret.txt", b"logs/../../outside/secret.txt",
                 rel + b"/secret.txt", b"..", b"/..", b"logs/..\\..\\outside", b"link_dir/secret.txt",
                 b"link_dir", b"link_file", b"dangling", b"link_dir/new.txt", b"link_dir/dir"]
    malformed = [b"logs/\0../../outside/secret.txt", b"secret\0.txt", b"a" * 239, b"\xff\xfe"]
    ops = [ftp.OP_OPEN_FILE_RO, ftp.OP_CREATE_FILE, ftp.OP_OPEN_FILE_WO, ftp.OP_REMOVE_FILE,
           ftp.OP_CREATE_DIRECTORY, ftp.OP_REMOVE_DIRECTORY, ftp.OP_TRUNCATE_FILE,
           ftp.OP_CALC_FILE_CRC32, ftp.OP_LIST_DIRECTORY]
    refused = 0
    for name in protected + malformed:
        for op in ops:
            code = client.nack(op, name)
            assert code in (ftp.ERR_FILE_PROTECTED, ftp.ERR_FAIL), (name, op, code)
            refused += 1
        for pair in (name + b"\0ok.txt", b"ok.txt\0" + name):
            (state / "ok.txt").write_bytes(b"ok")
            if len(pair) > MAX_DATA_BYTES:
                assert client.nack(ftp.OP_RENAME, pair) == ftp.ERR_INVALID_DATA_SIZE
            else:
                assert client.nack(ftp.OP_RENAME, pair) in (ftp.ERR_FILE_PROTECTED, ftp.ERR_FAIL)
                refused += 1
            assert (state / "ok.txt").read_bytes() == b"ok"
    # absolute host paths are names under the FTP root, the state directory
    for name in (str(outside / "secret.txt").encode(), b"/etc/passwd", str(outside / "dir").encode()):
        assert client.nack(ftp.OP_OPEN_FILE_RO, name) == ftp.ERR_FILE_NOT_FOUND
        assert client.nack(ftp.OP_CREATE_FILE, name) == ftp.ERR_FILE_NOT_FOUND
        assert client.nack(ftp.OP_REMOVE_DIRECTORY, name) == ftp.ERR_FILE_NOT_FOUND
    # the listing shows symlinks as skipped entries, not their targets
    listing = client.ok(ftp.OP_LIST_DIRECTORY, b"/").data
    assert b"secret" not in listing and listing.count(b"S\0") == 3
    assert client.nack(ftp.OP_LIST_DIRECTORY, b"/", size=240) == ftp.ERR_INVALID_DATA_SIZE
    assert stats.refused_paths == refused
    assert snapshot(tmp_path / "outside") == before
    assert (outside / "secret.txt").read_bytes() == b"secret"
    assert sorted(p.name for p in state.iterdir()) == ["dangling", "link_dir", "link_file", "logs", "ok.txt"]


def test_random_requests_never_break_the_gcs_nor_touch_outside(client, state, tmp_path):
    import random

    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "keep.txt").write_bytes(b"keep")
    os.symlink(outside, state / "out")
    before = snapshot(outside)
    rng = random.Random(17)
    names = [b"/", b"logs", b"a.txt", b"../outside/keep.txt", b"out/keep.txt", b"@PARAM/param.pck", b"x\0y"]
    for _ in range(1500):
        opcode = rng.choice(list(range(0, 18)) + [128, 129, 255])
        data = rng.choice(names) if rng.random() < 0.7 else bytes(rng.randrange(256) for _ in range(rng.randrange(60)))
        if opcode == ftp.OP_RENAME:
            data = rng.choice(names) + b"\0" + rng.choice(names)
        client.send(opcode, data, offset=rng.choice([0, 1, 239, 100_000]),
                    size=rng.choice([None, 0, 239, 240, 255]), session=rng.randrange(4),
                    seq=rng.randrange(1 << 16))
        client.bench.step()
    drain(client.conn)
    assert snapshot(outside) == before
    assert client.bench.gcs.ftp.stats.requests > 1000
    client.ok(ftp.OP_RESET_SESSIONS)
    client.ok(ftp.OP_LIST_DIRECTORY, b"/")
