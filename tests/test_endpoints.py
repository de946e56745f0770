"""MAVLink endpoints from URLs, exercised with real pymavlink clients on loopback."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.endpoints import CLIENT_BACKLOG_BYTES, open_endpoint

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
        for _i in range(writes):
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
