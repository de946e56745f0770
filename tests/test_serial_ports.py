"""MAVLink on a pty paced at its baud rate, and the simulated telemetry radio (SPEC §3, §10).

In-process: the simulation and a ground station on the pty's slave run in
lockstep in one thread (the station reads after every main loop), so every
figure is counted in simulated time and none depends on the host's speed.
"""

from __future__ import annotations

import os
import termios
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.gcs.streams import FRAME_BYTES, StreamSchedule
from hytaq_fw.hal import SerialPort
from sitl.endpoints import open_endpoint
from sitl.rcfile import load_rc_file
from sitl.serial_endpoint import PtyEndpoint, SerialLine, parse_pty_url
from sitl.simulation import SimOptions, Simulation

M = mavlink
ROOT = Path(__file__).resolve().parents[1]
VEHICLE_DEFAULTS = ROOT / "params" / "hytaq.parm"
DEMO = ROOT / "examples" / "demo_mission.csv"


class Host:
    """A ground station on the slave side of a pty, read without blocking."""

    def __init__(self, device: str, sysid: int = 255) -> None:
        self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        self.mav = M.MAVLink(self, sysid, M.MAV_COMP_ID_MISSIONPLANNER)
        self.mav.robust_parsing = True
        self.received: list = []
        self.bytes_in = 0
        self.first_bytes = b""
        self.bad_data = 0

    def write(self, data: bytes) -> None:
        os.write(self.fd, data)

    def pump(self) -> list:
        """Messages that arrived since the last call (also kept in `received`)."""
        chunks = []
        while True:
            try:
                chunk = os.read(self.fd, 65536)
            except BlockingIOError:
                break
            if not chunk:
                break
            chunks.append(chunk)
        data = b"".join(chunks)
        if not self.bytes_in:
            self.first_bytes = data[:4]
        self.bytes_in += len(data)
        msgs = self.mav.parse_buffer(data) or []
        self.bad_data += sum(1 for m in msgs if m.get_type() == "BAD_DATA")
        msgs = [m for m in msgs if m.get_type() != "BAD_DATA"]
        self.received += msgs
        return msgs

    def send(self, msg) -> None:
        self.mav.send(msg)

    def close(self) -> None:
        os.close(self.fd)


def make_sim(tmp_path: Path, *urls: str, params: dict | None = None, seed: int = 0, rc_file: Path | None = None,
             log: bool = False) -> tuple[Simulation, list[PtyEndpoint]]:
    """A simulation whose MAVLink channels are the given pty URLs (channel 0 first)."""
    parm = tmp_path / "test.parm"
    parm.write_text("".join(f"{k} {v}\n" for k, v in (params or {}).items()))
    ports = [PtyEndpoint(url) for url in urls]
    options = SimOptions(state_dir=tmp_path, defaults_files=[VEHICLE_DEFAULTS, parm], seed=seed, log=log,
                         rc_script=load_rc_file(rc_file) if rc_file else None, speedup=0.0)
    gcs_ports: list[SerialPort] = [*ports]
    return Simulation(options, gcs_ports), ports


def run(sim: Simulation, seconds: float, hosts: tuple[Host, ...] = (), each=None) -> None:
    """Step `seconds` of simulated time, the hosts reading after every loop."""
    end_s = sim.time_s + seconds
    while sim.time_s < end_s - 1e-9:
        sim.step()
        for host in hosts:
            host.pump()
        if each is not None:
            each()


def close(sim: Simulation, ports: list[PtyEndpoint], *hosts: Host) -> None:
    sim.close()
    for host in hosts:
        host.close()
    for port in ports:
        port.close()


def rate_hz(msgs: list, mtype: str, seconds: float) -> float:
    return sum(1 for m in msgs if m.get_type() == mtype) / seconds


# ---- the URL and the device ----------------------------------------------------------

@pytest.mark.parametrize("url, expected", [
    ("pty", (None, 115200)), ("pty,57600", (None, 57600)),
    ("pty:/tmp/ttyHYTAQ", ("/tmp/ttyHYTAQ", 115200)), ("pty:/tmp/ttyHYTAQ,57600", ("/tmp/ttyHYTAQ", 57600)),
])
def test_url_forms(url, expected):
    assert parse_pty_url(url) == expected


@pytest.mark.parametrize("url", ["pty,fast", "pty:/tmp/x,0", "pty:/tmp/x,99999999", "ptyx", "pty,"])
def test_bad_url_refused(url):
    with pytest.raises(ValueError, match="pty"):
        parse_pty_url(url)


def test_link_raw_mode_and_url(tmp_path):
    link = tmp_path / "ttyACM0"
    ep = open_endpoint(f"pty:{link},57600")
    try:
        assert ep.url.startswith("pty:/dev/pts/") and ep.url == f"pty:{os.readlink(link)}"
        fd = os.open(link, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        iflag, _, _, lflag, *_ = termios.tcgetattr(fd)
        assert not iflag & (termios.IXON | termios.IXOFF | termios.ICRNL)
        assert not lflag & (termios.ECHO | termios.ICANON | termios.ISIG)
        os.close(fd)
    finally:
        ep.close()
    assert not os.path.lexists(link)


def test_link_that_is_not_ours_is_refused(tmp_path):
    with pytest.raises(ValueError, match="no directory"):
        open_endpoint(f"pty:{tmp_path / 'missing' / 'tty'}")
    taken = tmp_path / "file"
    taken.write_text("keep me")
    with pytest.raises(ValueError, match="not ours"):
        open_endpoint(f"pty:{taken}")
    assert taken.read_text() == "keep me"
    first = open_endpoint(f"pty:{tmp_path / 'port'}")
    try:
        # A live link (another emulator's port) is not taken over.
        with pytest.raises(ValueError, match="not ours"):
            open_endpoint(f"pty:{tmp_path / 'port'}")
        assert os.readlink(tmp_path / "port") == first.url[4:]
    finally:
        first.close()
    # A dangling link elsewhere is not ours either.
    (tmp_path / "elsewhere").symlink_to(tmp_path / "gone")
    with pytest.raises(ValueError, match="not ours"):
        open_endpoint(f"pty:{tmp_path / 'elsewhere'}")
    # A dangling link to a closed pty, left by a run that could not clean up, is replaced.
    (tmp_path / "stale").symlink_to("/dev/pts/999999")
    again = open_endpoint(f"pty:{tmp_path / 'stale'}")
    assert os.readlink(tmp_path / "stale") == again.url[4:]
    again.close()


def test_control_bytes_cross_both_ways(tmp_path):
    """XON, XOFF, CR and ^C inside frames reach the other side untouched."""
    ep = PtyEndpoint("pty,115200")
    host = Host(ep.device)
    sender = M.MAVLink(None, 255, 190)
    frame = M.MAVLink_param_request_read_message(1, 1, b"\x11\x13\r\x03\x7f", -1).pack(sender)
    try:
        ep.update(0)
        host.write(frame)
        got = b""
        for step in range(1, 20):
            ep.update(step * 10_000)
            got += ep.read()
        assert got == frame
        assert ep.write(frame) == len(frame)
        for step in range(20, 40):
            ep.update(step * 10_000)
        host.pump()
        assert host.received[-1].param_id == "\x11\x13\r\x03\x7f"
    finally:
        host.close()
        ep.close()


# ---- the line --------------------------------------------------------------------------

def test_serial_line_carries_exactly_baud_over_10_per_second():
    line = SerialLine(9600, 1 << 20)
    line.push(b"x" * 5000, 0)
    carried = [len(line.pull(t_us)) for t_us in range(10_000, 3_000_001, 10_000)]
    per_s = [sum(carried[i:i + 100]) for i in range(len(carried) - 99)]
    assert max(per_s) == 960 and sum(carried) == 2880
    # Idle time is not saved up: after a pause the line is no faster.
    line.pull(10_000_000)
    line.push(b"y" * 2000, 10_000_000)
    assert len(line.pull(11_000_000)) == 960


def test_nothing_blocks_without_a_host_and_a_stalled_host_stalls_only_its_port(tmp_path):
    sim, ports = make_sim(tmp_path, "pty,115200", "pty,115200")
    hosts: list[Host] = []
    try:
        run(sim, 5.0)  # nobody has opened either port
        assert ports[0].bytes_to_host > 12_000 and ports[0].host_connections == 0
        hosts += [Host(ports[0].device), Host(ports[1].device)]
        stalled, reader = hosts
        run(sim, 30.0, (reader,))  # `stalled` never reads
        assert rate_hz(reader.received, "HEARTBEAT", 30.0) >= 0.95
        assert rate_hz(reader.received, "ATTITUDE", 30.0) >= 9.5
        assert ports[0].bytes_to_host - ports[1].bytes_to_host < 2000  # its line ran on
        stalled.pump()  # the stalled host resumes and still gets frames, whole ones only
        before = len(stalled.received)
        run(sim, 2.0, (stalled, reader))
        assert rate_hz(stalled.received[before:], "ATTITUDE", 2.0) >= 9
        assert stalled.bad_data == 0 and stalled.first_bytes[:1] == b"\xfd"
        assert "0 frames it did not read" not in ports[0].summary()
        assert "0 frames it did not read" in ports[1].summary()
    finally:
        close(sim, ports, *hosts)


def test_host_opening_mid_frame_gets_whole_frames_only(tmp_path):
    sim, ports = make_sim(tmp_path, "pty,115200")
    try:
        for _ in range(20):
            run(sim, 0.37)  # nobody there; the line is often mid-frame
            host = Host(ports[0].device)
            run(sim, 0.5, (host,))
            host.close()
            assert host.first_bytes[:1] == b"\xfd" and host.bad_data == 0, host.first_bytes
            assert any(m.get_type() == "ATTITUDE" for m in host.received)
    finally:
        close(sim, ports)


def test_reopened_port_keeps_the_first_request(tmp_path):
    sim, ports = make_sim(tmp_path, "pty,57600")
    try:
        for attempt in range(5):
            host = Host(ports[0].device)
            host.send(host.mav.param_request_read_encode(1, 1, b"WENC_CPR", -1))
            run(sim, 1.0, (host,))
            values = [m for m in host.received if m.get_type() == "PARAM_VALUE"]
            assert [m.param_id for m in values] == ["WENC_CPR"], attempt
            host.close()
            run(sim, 0.3)
        assert ports[0].host_connections == 5
    finally:
        close(sim, ports)


# ---- pacing and stream priorities -----------------------------------------------------

def test_parameter_download_at_57600_never_exceeds_5760_bytes_per_second(tmp_path):
    sim, ports = make_sim(tmp_path, "pty,57600")
    host = Host(ports[0].device)
    try:
        run(sim, 2.0, (host,))
        host.send(host.mav.param_request_list_encode(1, 1))
        count = None
        seen: set[int] = set()
        while count is None or len(seen) < count:
            run(sim, 0.5, (host,))
            for m in host.received:
                if m.get_type() == "PARAM_VALUE":
                    count = m.param_count
                    seen.add(m.param_index)
            assert sim.time_s < 30.0
        assert ports[0].peak_bytes_per_s <= 5760
        assert ports[0].peak_bytes_per_s >= 5500  # the download filled the line
        # The streams gave way, but the heartbeat and the vehicle's state did not.
        assert rate_hz(host.received, "HEARTBEAT", sim.time_s) >= 0.9
    finally:
        close(sim, ports, host)


def test_slow_link_thins_low_priority_streams_first(tmp_path):
    sim, ports = make_sim(tmp_path, "pty,9600")
    host = Host(ports[0].device)
    try:
        run(sim, 20.0, (host,))
        msgs = host.received
        assert ports[0].peak_bytes_per_s <= 960
        assert rate_hz(msgs, "HEARTBEAT", 20.0) >= 0.95
        assert rate_hz(msgs, "SYS_STATUS", 20.0) >= 3.8        # EXT_STAT: first served
        assert rate_hz(msgs, "GLOBAL_POSITION_INT", 20.0) >= 3.8
        assert rate_hz(msgs, "RAW_IMU", 20.0) < 1.0            # RAW_SENS: last
        gcs = sim.firmware.gcs
        assert gcs.schedule(gcs.channels[0]).thinned > 50
        # Commands and parameter reads are answered promptly on the full link.
        host.send(host.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                               M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 40, 0, 0, 0, 0, 0))
        host.send(host.mav.param_request_read_encode(1, 1, b"GRND_PITCH", -1))
        before = len(host.received)
        run(sim, 1.0, (host,))  # a 512-byte UART buffer is half a second at 9600 baud
        later = host.received[before:]
        assert any(m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_DO_SET_MODE
                   and m.result == M.MAV_RESULT_ACCEPTED for m in later)
        assert any(m.get_type() == "PARAM_VALUE" and m.param_id == "GRND_PITCH" for m in later)
        assert ports[0].frames_refused == 0
    finally:
        close(sim, ports, host)


def test_each_pty_is_its_own_channel(tmp_path):
    sim, ports = make_sim(tmp_path, "pty,115200", "pty,115200", params={"SR1_EXTRA1": 0})
    hosts = (Host(ports[0].device), Host(ports[1].device))
    try:
        run(sim, 5.0, hosts)
        assert rate_hz(hosts[0].received, "ATTITUDE", 5.0) >= 9.5
        assert rate_hz(hosts[1].received, "ATTITUDE", 5.0) == 0
        assert rate_hz(hosts[1].received, "HEARTBEAT", 5.0) >= 0.95
    finally:
        close(sim, ports, *hosts)


def test_stream_schedule_frame_sizes_cover_real_frames():
    mav = M.MAVLink(None, 1, 1)
    msg = M.MAVLink_attitude_message(1, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)
    assert len(msg.pack(mav)) <= FRAME_BYTES[M.MAVLINK_MSG_ID_ATTITUDE]


def test_streams_that_do_not_fit_are_late_not_lost():
    values = {f"SR0_{g}": 4 for g in ("RAW_SENS", "EXT_STAT", "RC_CHAN", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3")}
    s = StreamSchedule(0)
    sys_status_group = FRAME_BYTES[M.MAVLINK_MSG_ID_SYS_STATUS] + FRAME_BYTES[M.MAVLINK_MSG_ID_GPS_RAW_INT] \
        + FRAME_BYTES[M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE]
    # Room for the first group only: HEARTBEAT (always) and EXT_STAT, nothing after it.
    first = s.due(0, values, sys_status_group)
    assert first == [M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
                     M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE]
    # The rest is still due on the next call, in priority order, raw sensors last.
    later = s.due(20_000, values)
    assert later[:2] == [M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
    assert later[-2:] == [M.MAVLINK_MSG_ID_RAW_IMU, M.MAVLINK_MSG_ID_SCALED_PRESSURE]
    assert s.thinned == 0  # late by less than an interval: nothing skipped
    assert s.due(40_000, values) == []
    # Held back for more than an interval: the sends it missed are counted.
    assert M.MAVLINK_MSG_ID_RAW_IMU not in s.due(250_000, values, sys_status_group)
    assert M.MAVLINK_MSG_ID_RAW_IMU in s.due(800_000, values)
    assert s.thinned == 2 * 6  # two sends each of the six groups held back


def test_radio_status_slowdown_follows_ardupilot():
    s = StreamSchedule(0)
    for _ in range(40):
        s.radio_status(10)
    assert s.slowdown_us == 2_040_000  # +60 ms while below 2 s
    s.radio_status(40)
    assert s.slowdown_us == 2_040_000
    s.radio_status(93)
    assert s.slowdown_us == 2_020_000
    for _ in range(100):
        s.radio_status(99)
    assert s.slowdown_us == 0
    s.radio_status(70)
    assert s.slowdown_us == 0


# ---- the telemetry radio --------------------------------------------------------------

def test_radio_status_on_both_sides_and_flow_control(tmp_path):
    """A narrow air link fills the radio's buffer; RADIO_STATUS slows the streams, and back."""
    sim, ports = make_sim(tmp_path, "pty,57600", params={"SIM_RADIO_PORT": 0, "SIM_RADIO_AIR": 16})
    host = Host(ports[0].device)
    gcs = sim.firmware.gcs
    schedule = gcs.schedule(gcs.channels[0])
    try:
        run(sim, 30.0, (host,))
        status = [m for m in host.received if m.get_type() == "RADIO_STATUS"]
        assert 28 <= len(status) <= 31
        assert {(m.get_srcSystem(), m.get_srcComponent()) for m in status} == {(51, 68)}
        assert all(0 <= m.txbuf <= 100 and m.rssi > m.noise for m in status)
        assert schedule.slowdown_us >= 400_000
        radio = ports[0].radio
        assert radio is not None
        dropped = radio.down.frames_dropped
        # Once the streams have slowed, the radio's buffer stops overflowing.
        run(sim, 20.0, (host,))
        assert radio.down.frames_dropped - dropped < dropped / 4 + 5
        sim.firmware.params.set("SIM_RADIO_AIR", 250, source="test")
        run(sim, 60.0, (host,))
        assert schedule.slowdown_us == 0
        assert ports[0].radio is radio
    finally:
        close(sim, ports, host)


def _lossy_download(tmp_path: Path, seed: int) -> tuple[Simulation, list[PtyEndpoint], Host, dict[int, str]]:
    sim, ports = make_sim(tmp_path, "pty,57600", seed=seed,
                          params={"SIM_RADIO_PORT": 0, "SIM_RADIO_LOSS": 20, "SIM_RADIO_LAT_MS": 60})
    host = Host(ports[0].device)
    run(sim, 1.0, (host,))
    host.send(host.mav.param_request_list_encode(1, 1))
    values: dict[int, str] = {}
    count = None
    while count is None or len(values) < count:
        run(sim, 3.0, (host,))
        for m in host.received:
            if m.get_type() == "PARAM_VALUE":
                count = m.param_count
                values[m.param_index] = m.param_id
        host.received = [m for m in host.received if m.get_type() != "PARAM_VALUE"]
        if count is not None:
            # As a ground station does: ask again for each missing index.
            for index in sorted(set(range(count)) - set(values))[:20]:
                host.send(host.mav.param_request_read_encode(1, 1, b"", index))
        assert sim.time_s < 90.0, f"{len(values)} of {count} parameters"
    return sim, ports, host, values


def test_lossy_radio_gets_every_parameter_by_retries_and_heartbeats(tmp_path):
    sim, ports, host, values = _lossy_download(tmp_path, seed=3)
    try:
        assert sorted(values) == list(range(len(sim.firmware.params)))
        start = sim.time_s
        before = len([m for m in host.received if m.get_type() == "HEARTBEAT"])
        run(sim, 60.0, (host,))
        beats = len([m for m in host.received if m.get_type() == "HEARTBEAT"]) - before
        assert beats / (sim.time_s - start) >= 0.7
        radio = ports[0].radio
        assert radio is not None
        lost = radio.down.frames_lost / (radio.down.frames_lost + radio.down.frames_sent)
        assert 0.17 < lost < 0.23
        assert "20 % loss" in ports[0].summary() and f"{radio.down.frames_lost} lost" in ports[0].summary()
    finally:
        close(sim, ports, host)


def test_radio_loss_is_seeded(tmp_path):
    def lost(seed: int, where: str) -> tuple[int, int]:
        sim, ports = make_sim(tmp_path / where, "pty,57600", seed=seed,
                              params={"SIM_RADIO_PORT": 0, "SIM_RADIO_LOSS": 30})
        run(sim, 10.0)
        radio = ports[0].radio
        assert radio is not None
        close(sim, ports)
        return radio.down.frames_lost, radio.down.frames_sent

    for where in ("a", "b", "c"):
        (tmp_path / where).mkdir()
    assert lost(5, "a") == lost(5, "b") != lost(6, "c")


def test_gcs_failsafe_over_the_lossy_radio(tmp_path):
    sim, ports = make_sim(tmp_path, "pty,57600", params={
        "SIM_RADIO_PORT": 0, "SIM_RADIO_LOSS": 20, "SIM_RADIO_LAT_MS": 150, "FS_GCS_ENABLE": 1})
    host = Host(ports[0].device)
    fw = sim.firmware
    beat = {"next_s": 0.0, "on": True}

    def heartbeat() -> None:
        if beat["on"] and sim.time_s >= beat["next_s"]:
            beat["next_s"] += 1.0
            host.send(host.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    try:
        # The ground station's heartbeats cross the lossy radio: no false alarm.
        run(sim, 60.0, (host,), heartbeat)
        assert not fw.failsafes.gcs
        beat["on"] = False
        stopped_s = sim.time_s
        while not fw.failsafes.gcs:
            run(sim, 0.1, (host,))
            assert sim.time_s - stopped_s < 8.0
        # FS_GCS_TIMEOUT (5 s) after the last heartbeat that got through.
        assert sim.time_s - stopped_s >= 5.0 - 1.0
        beat["on"], beat["next_s"] = True, sim.time_s
        run(sim, 5.0, (host,), heartbeat)
        assert not fw.failsafes.gcs
    finally:
        close(sim, ports, host)


def test_host_reopening_ten_times_changes_nothing_in_the_log(tmp_path):
    """A rolling run with a host that comes and goes logs what a run without one logs."""
    def rolling(where: str, with_host: bool) -> bytes:
        state = tmp_path / where
        state.mkdir()
        sim, ports = make_sim(state, "pty:" + str(state / "ttyACM0") + ",115200", rc_file=DEMO, log=True)
        opened: list[Host] = []
        try:
            for _ in range(10):
                if with_host:
                    opened.append(Host(str(state / "ttyACM0")))
                    opened[-1].send(opened[-1].mav.heartbeat_encode(M.MAV_TYPE_GCS, 8, 0, 0, 0))
                run(sim, 2.0, tuple(opened))
                if opened:
                    opened.pop().close()
                run(sim, 2.0)
            assert sim.firmware.mode_number == 40  # ROLLING
            if with_host:
                assert ports[0].host_connections == 10
            logs = sorted((state / "logs").glob("*.BIN"))
        finally:
            close(sim, ports, *opened)
        return logs[-1].read_bytes()

    assert rolling("host", True) == rolling("alone", False)
