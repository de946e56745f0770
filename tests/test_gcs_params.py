"""The MAVLink parameter protocol, seen by pymavlink clients."""

from __future__ import annotations

import math
import struct

import pytest
from gcs_harness import Bench, drain
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


def param_value(bench, conn, name, max_steps=50):
    return bench.wait(conn, "PARAM_VALUE", lambda m: m.param_id == name, max_steps=max_steps)


def test_param_list_complete_paced_within_two_seconds(bench):
    conn = bench.tcp_client()
    table = bench.vehicle.params
    conn.mav.param_request_list_send(1, 0)
    got = {}
    per_update = []
    for _ in range(100):  # 2 simulated seconds at 50 Hz
        bench.step()
        batch = [m for m in drain(conn) if m.get_type() == "PARAM_VALUE"]
        per_update.append(len(batch))
        for m in batch:
            got[m.param_id] = m
        if len(got) == len(table):
            break
    assert set(got) == set(table.names)
    assert max(per_update) <= 5 and sum(per_update) == len(table)  # paced, each once
    for name, m in got.items():
        assert m.param_count == len(table)
        assert m.param_index == table.index_of(name)
        d = table.definition(name)
        assert m.param_type == int(d.ptype)
        assert m.param_value == f32(float(table.get(name)))
    assert got["GRND_SPD_P"].param_type == M.MAV_PARAM_TYPE_REAL32
    assert got["SR0_EXTRA1"].param_type == M.MAV_PARAM_TYPE_INT16
    assert got["FLTMODE1"].param_type == M.MAV_PARAM_TYPE_INT8


def test_param_list_with_pymavlink_fetch_all(bench):
    conn = bench.tcp_client()
    conn.param_fetch_all()
    for _ in range(150):
        bench.step()
        drain(conn)
        if len(conn.params) == len(bench.vehicle.params):
            break
    assert conn.params["SR0_EXTRA1"] == 10.0
    assert conn.params["GRND_SPD_P"] == pytest.approx(0.2)


def test_param_read_by_name_and_by_index(bench):
    conn = bench.tcp_client()
    table = bench.vehicle.params
    conn.mav.param_request_read_send(1, 0, b"WENC_CPR", -1)
    m = param_value(bench, conn, "WENC_CPR")
    assert m.param_value == 4096.0 and m.param_index == table.index_of("WENC_CPR")
    conn.mav.param_request_read_send(1, 0, b"", 3)
    m = bench.wait(conn, "PARAM_VALUE")
    assert m.param_id == table.name_at(3) and m.param_index == 3
    conn.mav.param_request_read_send(1, 0, b"NO_SUCH_PARAM", -1)
    conn.mav.param_request_read_send(1, 0, b"", len(table) + 5)
    assert bench.wait(conn, "PARAM_VALUE", max_steps=20) is None


def test_param_set_converts_and_broadcasts_to_every_channel():
    b = Bench(urls=("tcp:127.0.0.1:0", "udpin:127.0.0.1:0"))
    try:
        tcp = b.tcp_client()
        port = b.endpoints[1].url.rsplit(":", 1)[1]
        udp = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                         dialect="ardupilotmega")
        b.clients.append(udp)
        udp.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        b.step(2)
        table = b.vehicle.params
        # REAL32: the float32 0.1 from the wire is stored as 0.1.
        tcp.mav.param_set_send(1, 1, b"GRND_SPD_P", 0.1, M.MAV_PARAM_TYPE_REAL32)
        m_tcp = param_value(b, tcp, "GRND_SPD_P")
        m_udp = param_value(b, udp, "GRND_SPD_P")
        assert table.get("GRND_SPD_P") == 0.1
        assert m_tcp.param_value == m_udp.param_value == f32(0.1)
        # An integer parameter accepts an integral float.
        tcp.mav.param_set_send(1, 1, b"FLTMODE1", 17.0, M.MAV_PARAM_TYPE_REAL32)
        m = param_value(b, udp, "FLTMODE1")
        assert table.get("FLTMODE1") == 17 and isinstance(table.get("FLTMODE1"), int)
        assert m.param_value == 17.0 and m.param_type == M.MAV_PARAM_TYPE_INT8
        # A change made on board is announced too.
        table.set("WENC_CPR", 2048)
        assert param_value(b, tcp, "WENC_CPR").param_value == 2048.0
        assert param_value(b, udp, "WENC_CPR").param_value == 2048.0
        # Setting the same value is still answered.
        tcp.mav.param_set_send(1, 0, b"WENC_CPR", 2048.0, M.MAV_PARAM_TYPE_INT32)
        assert param_value(b, tcp, "WENC_CPR") is not None
    finally:
        b.close()


@pytest.mark.parametrize("name, value, why", [
    ("FLTMODE1", 3.5, "not an integer"),
    ("FLTMODE1", 41.0, "out of range"),
    ("GRND_SPD_P", math.nan, "not a finite number"),
    ("GRND_SPD_P", math.inf, "not a finite number"),
    ("GRND_SPD_P", -1.0, "out of range"),
])
def test_param_set_refused_answers_current_value_and_statustext(bench, name, value, why):
    conn = bench.tcp_client()
    before = bench.vehicle.params.get(name)
    conn.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    msgs = bench.collect(conn, 0.1)
    values = [m for m in msgs if m.get_type() == "PARAM_VALUE"]
    texts = [m for m in msgs if m.get_type() == "STATUSTEXT"]
    assert bench.vehicle.params.get(name) == before
    assert len(values) == 1 and values[0].param_value == f32(float(before))
    assert texts and name in texts[0].text
    assert why in "".join(t.text for t in texts)


def test_param_set_unknown_name_or_other_target_ignored(bench):
    conn = bench.tcp_client()
    conn.mav.param_set_send(1, 1, b"NOT_A_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
    conn.mav.param_set_send(2, 1, b"WENC_CPR", 100.0, M.MAV_PARAM_TYPE_INT32)
    conn.mav.param_set_send(1, 154, b"WENC_CPR", 100.0, M.MAV_PARAM_TYPE_INT32)
    msgs = bench.collect(conn, 0.2)
    assert not [m for m in msgs if m.get_type() in ("PARAM_VALUE", "STATUSTEXT")]
    assert bench.vehicle.params.get("WENC_CPR") == 4096


def test_large_int32_is_c_cast_to_float(bench):
    conn = bench.tcp_client()
    bench.vehicle.params.set("WENC_CPR", 16_777_217)  # 2**24 + 1: no float32 holds it
    m = param_value(bench, conn, "WENC_CPR")
    assert m.param_value == 16_777_216.0 and m.param_type == M.MAV_PARAM_TYPE_INT32
