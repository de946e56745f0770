"""MAVLink endpoints from URLs, exercised with real pymavlink clients on loopback."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.mavlink_framing import MAX_FRAME_BYTES
from sitl.endpoints import (
    CLIENT_BACKLOG_BYTES,
    MAX_TCP_CLIENTS,
    READ_BUDGET_BYTES,
    open_endpoint,
    parse_host_port,
)
from sitl.simulation import SimOptions, Simulation

M = mavlink
VEHICLE = M.MAVLink(None, 1, 1)


def heartbeat(custom_mode: int = 0) -> bytes:
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                       M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode, 3,
                                       3).pack(VEHICLE)


def decode(data: bytes) -> list:
    mav = M.MAVLink(None)
    mav.robust_parsing = True
    msgs = mav.parse_buffer(data) or []
    assert not [m for m in msgs if m.get_type() == "BAD_DATA"]
    return msgs


GUARD_S = 10.0  # wall-clock bound of a wait for the kernel: only a failing test waits that long


def polls(guard_s: float = GUARD_S):
    """Yield until `guard_s` wall-clock seconds have passed, with a tiny pause between."""
    end = time.monotonic() + guard_s
    yield
    while time.monotonic() < end:
        time.sleep(0.001)
        yield


def pump_read(ep, want: int) -> list:
    """Read the endpoint until `want` messages arrived (bounded, tiny waits for the kernel)."""
    msgs = []
    for _ in polls():
        msgs += decode(ep.read())
        if len(msgs) >= want:
            return msgs
    return msgs


def client_wait(conn, mtype: str, ep=None, guard_s: float = GUARD_S):
    """Bounded wait for `mtype` at a pymavlink client (the endpoint accepts on read)."""
    for _ in polls(guard_s):
        if ep is not None:
            ep.read()
        msg = conn.recv_match(type=mtype, blocking=False)
        if msg is not None:
            return msg
    return None


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture
def tcp():
    ep = open_endpoint("tcp:127.0.0.1:0")
    yield ep
    ep.close()


def connect(ep, source_system: int = 255):
    """A pymavlink client, once the endpoint has accepted it."""
    port = ep.url.rsplit(":", 1)[1]
    before = ep.client_count
    conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=source_system,
                                      dialect="ardupilotmega", autoreconnect=False)
    for _ in polls():
        ep.read()
        if ep.client_count > before:
            return conn
    raise AssertionError("client not accepted")


def test_port_zero_picks_a_free_port_and_url_shows_it(tcp):
    scheme, host, port = tcp.url.split(":")
    assert (scheme, host) == ("tcp", "127.0.0.1") and int(port) > 0
    other = open_endpoint("tcpin:0")
    try:
        assert other.url.startswith("tcpin:127.0.0.1:") and other.url != tcp.url
    finally:
        other.close()
    udp = open_endpoint("udpin:127.0.0.1:0")
    try:
        assert int(udp.url.rsplit(":", 1)[1]) > 0
    finally:
        udp.close()


def test_tcp_two_clients_at_once_each_get_everything_and_are_heard(tcp):
    a = connect(tcp, 250)
    b = connect(tcp, 251)
    try:
        assert tcp.client_count == 2
        assert tcp.write(heartbeat(40)) > 0
        assert client_wait(a, "HEARTBEAT").custom_mode == 40
        assert client_wait(b, "HEARTBEAT").custom_mode == 40
        a.mav.param_request_list_send(1, 1)
        b.mav.param_request_list_send(1, 1)
        got = pump_read(tcp, 2)
        assert sorted(m.get_srcSystem() for m in got) == [250, 251]
    finally:
        a.close()
        b.close()


def test_tcp_reconnect_and_dead_client_dropped(tcp):
    a = connect(tcp)
    a.close()
    for _ in polls():
        tcp.read()
        tcp.write(heartbeat())
        if tcp.client_count == 0:
            break
    assert tcp.client_count == 0
    assert tcp.write(heartbeat()) == 0  # nobody to take it
    again = connect(tcp)
    try:
        tcp.write(heartbeat(17))
        assert client_wait(again, "HEARTBEAT").custom_mode == 17
        again.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert [m.get_type() for m in pump_read(tcp, 1)] == ["HEARTBEAT"]
    finally:
        again.close()


def test_tcp_client_that_never_reads_does_not_block_the_others(tcp):
    port = int(tcp.url.rsplit(":", 1)[1])
    stalled = socket.create_connection(("127.0.0.1", port))
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    reader = socket.create_connection(("127.0.0.1", port))
    reader.setblocking(False)
    for _ in polls():
        tcp.read()
        if tcp.client_count == 2:
            break
    assert tcp.client_count == 2
    chunk = heartbeat(2) * 200
    writes = 12 * CLIENT_BACKLOG_BYTES // len(chunk)
    got = bytearray()
    try:
        # Far more than the stalled client's buffers: writes never block, and
        # the reader, drained now and then, loses nothing.
        for _ in range(writes):
            assert tcp.write(chunk) == len(chunk)
            while True:
                try:
                    data = reader.recv(1 << 20)
                except BlockingIOError:
                    break
                got += data
        for _ in polls():
            try:
                got += reader.recv(1 << 20)
            except BlockingIOError:
                if len(got) >= writes * len(chunk):
                    break
        assert len(got) == writes * len(chunk)
        assert len(decode(bytes(got[-len(chunk):]))) == 200
        stalled.setblocking(False)
        received = bytearray()
        while True:
            try:
                data = stalled.recv(1 << 20)
            except BlockingIOError:
                break
            received += data
        # Its output was dropped, whole writes at a time: no frame is cut.
        assert 0 < len(received) < writes * len(chunk) / 2
        assert len(decode(bytes(received))) == len(received) // len(heartbeat())
    finally:
        stalled.close()
        reader.close()


def test_tcp_interleaved_partial_frames_of_two_clients_come_out_whole(tcp):
    port = int(tcp.url.rsplit(":", 1)[1])
    one = socket.create_connection(("127.0.0.1", port))
    two = socket.create_connection(("127.0.0.1", port))
    enc1, enc2 = M.MAVLink(None, 201, 1), M.MAVLink(None, 202, 1)
    f1 = M.MAVLink_param_request_read_message(1, 1, b"ONE", -1).pack(enc1)
    f2 = M.MAVLink_param_request_read_message(1, 1, b"TWO", -1).pack(enc2)
    out = b""
    try:
        for i in range(0, max(len(f1), len(f2)), 3):
            one.sendall(f1[i:i + 3])
            two.sendall(f2[i:i + 3])
            time.sleep(0.002)
            out += tcp.read()
        for _ in polls():
            if len(decode(out)) >= 2:
                break
            out += tcp.read()
        assert sorted(m.param_id for m in decode(out)) == ["ONE", "TWO"]
    finally:
        one.close()
        two.close()


def test_udpout_reaches_a_pymavlink_udpin_and_reads_its_replies():
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                     dialect="ardupilotmega")
    ep = open_endpoint(f"udpout:127.0.0.1:{port}")
    try:
        assert ep.url == f"udpout:127.0.0.1:{port}"
        assert ep.write(heartbeat(40)) > 0
        assert client_wait(gcs, "HEARTBEAT").custom_mode == 40
        gcs.mav.param_request_list_send(1, 1)
        assert [m.get_type() for m in pump_read(ep, 1)] == ["PARAM_REQUEST_LIST"]
    finally:
        ep.close()
        gcs.close()


def test_udpin_cannot_send_before_a_peer_then_answers_the_last_peer():
    ep = open_endpoint("udpin:127.0.0.1:0")
    port = ep.url.rsplit(":", 1)[1]
    first = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250,
                                       dialect="ardupilotmega")
    second = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=251,
                                        dialect="ardupilotmega")
    try:
        assert ep.write(heartbeat()) == 0 and ep.peer is None
        first.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert pump_read(ep, 1)[0].get_srcSystem() == 250
        assert ep.write(heartbeat(2)) > 0
        assert client_wait(first, "HEARTBEAT").custom_mode == 2
        second.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert pump_read(ep, 1)[0].get_srcSystem() == 251
        ep.write(heartbeat(9))
        assert client_wait(second, "HEARTBEAT").custom_mode == 9
        assert client_wait(first, "HEARTBEAT", guard_s=0.02) is None  # none comes
    finally:
        ep.close()
        first.close()
        second.close()


def test_udp_alias_listens_like_udpin():
    ep = open_endpoint("udp:127.0.0.1:0")
    try:
        assert ep.url.startswith("udp:127.0.0.1:") and ep.write(b"x") == 0
    finally:
        ep.close()


@pytest.mark.parametrize("url", ["serial:/dev/ttyS0", "tcp:127.0.0.1:notaport", "udpout:h:0",
                                 "tcp:127.0.0.1:70000", "5760"])
def test_bad_urls_are_refused(url):
    with pytest.raises(ValueError):
        open_endpoint(url)


def test_address_in_use_is_an_oserror(tcp):
    port = tcp.url.rsplit(":", 1)[1]
    with pytest.raises(OSError):
        open_endpoint(f"tcp:127.0.0.1:{port}")


def test_host_port_parsing_is_one_function_for_urls_and_the_command_line():
    assert parse_host_port("10.0.0.2:5760", "--tcp") == ("10.0.0.2", 5760)
    assert parse_host_port(":14550", "x") == ("127.0.0.1", 14550)
    assert parse_host_port("5760", "x") == ("127.0.0.1", 5760)
    for bad in ("h:", "h:1_0", "h:+5", "h: 5", "h:70000", "h:٥"):
        with pytest.raises(ValueError, match="--tcp"):
            parse_host_port(bad, "--tcp")


def wait_accepted(ep, count: int) -> None:
    for _ in range(400):
        ep.read()
        if ep.client_count >= count:
            return
        time.sleep(0.001)
    raise AssertionError(f"{ep.client_count} clients accepted, expected {count}")


def test_tcp_read_takes_a_bounded_budget_and_the_rest_waits_in_the_kernel(tcp):
    """A client sending far more than one update's worth: each read takes at
    most the budget, and every frame still arrives, whole and in order."""
    port = int(tcp.url.rsplit(":", 1)[1])
    sender = socket.create_connection(("127.0.0.1", port))
    enc = M.MAVLink(None, 250, 1)
    frames = [M.MAVLink_param_request_read_message(1, 1, b"P%d" % i, -1).pack(enc) for i in range(4000)]
    data = b"".join(frames)
    try:
        wait_accepted(tcp, 1)
        sender.sendall(data)  # the loopback buffers take it all
        reads = []
        got = bytearray()
        for _ in range(5000):
            chunk = tcp.read()
            reads.append(len(chunk))
            got += chunk
            if len(got) >= len(data):
                break
            if not chunk:
                time.sleep(0.001)
        assert bytes(got) == data
        assert max(reads) <= READ_BUDGET_BYTES + MAX_FRAME_BYTES
        assert len([r for r in reads if r]) >= len(data) // (READ_BUDGET_BYTES + MAX_FRAME_BYTES)
    finally:
        sender.close()


def test_tcp_client_cap_refuses_extra_connections_and_keeps_descriptors_free(tcp):
    port = int(tcp.url.rsplit(":", 1)[1])
    fds_before = len(os.listdir("/proc/self/fd"))
    socks = []
    try:
        for _ in range(MAX_TCP_CLIENTS + 30):
            socks.append(socket.create_connection(("127.0.0.1", port)))
            tcp.read()
        for _ in range(100):
            tcp.read()
        assert tcp.client_count == MAX_TCP_CLIENTS
        assert tcp.refused_clients == 30
        # The test's own sockets are descriptors of this process too: beyond
        # them the endpoint holds only its capped clients.
        assert len(os.listdir("/proc/self/fd")) - fds_before <= len(socks) + MAX_TCP_CLIENTS
        # A refused client sees its connection closed at once.
        late = socks[-1]
        late.settimeout(2.0)
        assert late.recv(100) == b""
        # The ones in are served.
        assert tcp.write(heartbeat(5)) > 0
        socks[0].settimeout(2.0)
        assert decode(socks[0].recv(100))[0].custom_mode == 5
    finally:
        for s in socks:
            s.close()


def test_refused_tcp_clients_are_reported_by_statustext(tmp_path: Path):
    ep = open_endpoint("tcp:127.0.0.1:0")
    sim = Simulation(SimOptions(state_dir=tmp_path, log=False), [ep])
    port = int(ep.url.rsplit(":", 1)[1])
    socks = []
    try:
        for _ in range(MAX_TCP_CLIENTS + 2):
            socks.append(socket.create_connection(("127.0.0.1", port), timeout=5.0))
            for _ in range(3):  # the GCS accepts at 50 Hz
                sim.step()
        for _ in range(150):  # 1.5 simulated seconds
            sim.step()
        texts = [text for _, _, text in sim.firmware.messages]
        assert f"TCP: 2 client(s) refused, {MAX_TCP_CLIENTS} at most" in texts
        assert ep.client_count == MAX_TCP_CLIENTS
    finally:
        for s in socks:
            s.close()
        sim.close()
        ep.close()


def test_tcp_half_closed_client_keeps_receiving_until_it_closes(tcp):
    port = int(tcp.url.rsplit(":", 1)[1])
    client = socket.create_connection(("127.0.0.1", port))
    client.sendall(M.MAVLink_param_request_list_message(1, 1).pack(M.MAVLink(None, 255, 190)))
    client.shutdown(socket.SHUT_WR)
    try:
        assert [m.get_type() for m in pump_read(tcp, 1)] == ["PARAM_REQUEST_LIST"]
        for _ in range(20):
            tcp.read()  # sees the end of the client's stream
        assert tcp.client_count == 1
        assert tcp.write(heartbeat(7)) > 0
        client.settimeout(2.0)
        assert decode(client.recv(100))[0].custom_mode == 7
    finally:
        client.close()
    # Closed fully: the next writes fail and it is dropped.
    for _ in range(200):
        tcp.read()
        tcp.write(heartbeat())
        if tcp.client_count == 0:
            break
        time.sleep(0.001)
    assert tcp.client_count == 0


def test_udpin_a_stray_datagram_without_a_valid_message_never_takes_the_channel():
    ep = open_endpoint("udpin:127.0.0.1:0")
    addr = ("127.0.0.1", int(ep.url.rsplit(":", 1)[1]))
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    stray.bind(("127.0.0.1", 0))
    gcs.settimeout(2.0)
    enc = M.MAVLink(None, 255, 190)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(enc)
    bad_crc = bytearray(hb)
    bad_crc[-1] ^= 0xFF

    def settle():
        for _ in range(50):
            ep.read()
            time.sleep(0.001)

    try:
        stray.sendto(b"\x00", addr)  # before any peer: still nobody to send to
        settle()
        assert ep.peer is None and ep.write(heartbeat()) == 0
        gcs.sendto(hb, addr)
        settle()
        assert ep.peer == gcs.getsockname()
        for junk in (b"x", b"\xfe", bytes(bad_crc), b"\xfd\xff\x00" * 100):
            stray.sendto(junk, addr)
            settle()
            assert ep.peer == gcs.getsockname(), junk
        assert ep.write(heartbeat(3)) > 0
        assert decode(gcs.recv(100))[0].custom_mode == 3
        # A real ground station on another socket takes over, as with pymavlink.
        stray.sendto(hb, addr)
        settle()
        assert ep.peer == stray.getsockname()
    finally:
        ep.close()
        gcs.close()
        stray.close()


def test_tcp_a_request_after_garbage_is_passed_on_at_once(tcp):
    """What cannot begin a message is not held back waiting for a frame's length
    (a trailing 0xFE claims 262 bytes): the request behind it arrives now."""
    port = int(tcp.url.rsplit(":", 1)[1])
    client = socket.create_connection(("127.0.0.1", port))
    request = M.MAVLink_param_request_read_message(1, 1, b"FLTMODE1", -1).pack(M.MAVLink(None, 255, 190))
    try:
        for junk in (b"\xfe" * 1000, b"\xfd\xff\x00" * 100, b"\xfe", b"\xfe\x83" * 100):
            client.sendall(junk + request)
            got = bytearray()
            for _ in range(400):
                got += tcp.read()
                if got.endswith(request):
                    break
                time.sleep(0.001)
            assert got.endswith(request), junk[:6]
    finally:
        client.close()


def test_udp_one_sources_partial_frame_never_holds_up_anothers():
    ep = open_endpoint("udpin:127.0.0.1:0")
    addr = ("127.0.0.1", int(ep.url.rsplit(":", 1)[1]))
    stray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    request = M.MAVLink_param_request_read_message(1, 1, b"FLTMODE1", -1).pack(M.MAVLink(None, 255, 190))
    try:
        # A plausible start of a 263-byte ENCAPSULATED_DATA frame, never finished.
        stray.sendto(b"\xfe\xff\x00\x00\x00\x83\x00", addr)
        gcs.sendto(request, addr)
        got = bytearray()
        for _ in range(400):
            got += ep.read()
            if request in got:
                break
            time.sleep(0.001)
        assert got == request
    finally:
        ep.close()
        stray.close()
        gcs.close()
