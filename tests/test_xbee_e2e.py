"""End to end: the vehicle's XBee records, read by real host software, against its own log.

The real `hytaq-sitl` runs an RC command file (ROLLING from the mode switch
at boot) with the station radio on a pty or a TCP port. Digi's `digi-xbee`
library opens the pty in both API modes and with both radio firmwares
(802.15.4 and ZigBee), `tools/xbee_monitor.py` reads the TCP form. Once the
client has a record (and 3 s after boot at the earliest), a ground station
arms the vehicle with the rudder (2 s hold) and, in the long run, asks for
3 m/s 3 s after arming;
every record is then compared with the vehicle's DataFlash log at the
record's `time_boot_ms`: mode, armed, pitch, encoder speed and count,
battery. However long the client takes to start, it sees the vehicle at rest
first: the timeline starts from its first record. Waits go by the records'
own simulated time; the wall clock only guards against a stalled emulator.
"""

from __future__ import annotations

import bisect
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from digi.xbee.devices import Raw802Device, XBeeDevice, ZigBeeDevice
from digi.xbee.models.mode import OperatingMode
from digi.xbee.models.protocol import XBeeProtocol
from pymavlink import DFReader
from test_xbee_clients import open_with_retries

from hytaq_fw.xbee_record import FIELDS, FLAG_ARMED, FLAG_FAILSAFE, FLAG_ON_GROUND, unpack_record
from sitl.vehicle_handle import SitlProcess, Vehicle

pytestmark = [pytest.mark.e2e, pytest.mark.peer]

ROOT = Path(__file__).resolve().parents[1]
HYTAQ_SITL = Path(sys.executable).with_name("hytaq-sitl")
MONITOR = ROOT / "tools" / "xbee_monitor.py"
ROLLING = 40
VEHICLE_ADDR = "0013A20040C0FFED"
# digi-xbee gives each AT query 4 wall-clock s; the radio answers within a
# loop or two (10 ms simulated each), so the speedup does not matter to it.
SPEEDUP = 4

# Mode switch in band 4 (ROLLING) from boot, sticks centred, throttle low.
RC_CSV = """\
time_s,ch1,ch2,ch3,ch4,ch5
0,1500,1500,1000,1500,1550
"""
RUDDER_S = 3.0        # the earliest time to arm: the vehicle has settled on its cage since boot
ARM_HOLD_S = 2.0      # throttle low + yaw right for 2 s arms
# Throttle 1500 asks for (1500-1100)/800 * 6 = 3 m/s; it goes in 3 s after arming.
DRIVE_AFTER_ARM_S = 3.0
ROLLING_AFTER_ARM_S = 13.0   # the long run: 3 m/s reached 8 s after the throttle
SHORT_AFTER_ARM_S = 0.5      # short runs go on until records show the vehicle armed


class Trace:
    """One logged field against time, read at any time by linear interpolation."""

    def __init__(self) -> None:
        self.t_s: list[float] = []
        self.values: list[float] = []

    def add(self, t_s: float, value: float) -> None:
        self.t_s.append(t_s)
        self.values.append(value)

    def at(self, t_s: float) -> float:
        """The value at `t_s` (interpolated; held before the first and after the last sample)."""
        i = bisect.bisect_right(self.t_s, t_s)
        if i == 0:
            return self.values[0]
        if i == len(self.t_s):
            return self.values[-1]
        t0, t1 = self.t_s[i - 1], self.t_s[i]
        v0, v1 = self.values[i - 1], self.values[i]
        return v0 + (v1 - v0) * (t_s - t0) / (t1 - t0)

    def last_before(self, t_s: float, default: float) -> float:
        """The last value logged at or before `t_s` (a state: mode, armed)."""
        i = bisect.bisect_right(self.t_s, t_s)
        return self.values[i - 1] if i else default

    def exact(self, t_s: float) -> float | None:
        """The value logged at exactly `t_s` (same loop), if any."""
        i = bisect.bisect_left(self.t_s, t_s - 1e-7)
        if i < len(self.t_s) and abs(self.t_s[i] - t_s) < 1e-6:
            return self.values[i]
        return None


def read_log(path: Path) -> dict[str, Trace]:
    """The fields compared with the records, from the vehicle's DataFlash log."""
    traces = {name: Trace() for name in ("mode", "armed", "pitch", "wenc_spd", "wenc_cnt", "grnd_spd",
                                         "grnd_f1", "grnd_f2", "volt", "gnd", "err")}
    log = DFReader.DFReader_binary(str(path))
    want = ["MODE", "MSG", "ATT", "WENC", "GRND", "BAT", "SIM", "ERR"]
    while (m := log.recv_match(type=want)) is not None:
        t_s = m.TimeUS * 1e-6
        kind = m.get_type()
        if kind == "MODE":
            traces["mode"].add(t_s, m.ModeNum)
        elif kind == "MSG":
            if m.Message in ("Arming motors", "Disarming motors"):
                traces["armed"].add(t_s, m.Message == "Arming motors")
        elif kind == "ATT":
            traces["pitch"].add(t_s, m.Pitch)
        elif kind == "WENC":
            traces["wenc_spd"].add(t_s, m.Spd)
            traces["wenc_cnt"].add(t_s, m.Cnt)
        elif kind == "GRND":
            traces["grnd_spd"].add(t_s, m.Spd)
            traces["grnd_f1"].add(t_s, m.F1)
            traces["grnd_f2"].add(t_s, m.F2)
        elif kind == "BAT":
            traces["volt"].add(t_s, m.Volt)
        elif kind == "SIM":
            traces["gnd"].add(t_s, m.Gnd)
        else:
            traces["err"].add(t_s, m.ECode)
    return traces


class Run:
    """One emulator with the RC file above and a ground station; its DataFlash log once stopped."""

    def __init__(self, tmp: Path, xbee: str, params: dict[str, float]) -> None:
        (tmp / "rc.csv").write_text(RC_CSV)
        (tmp / "extra.parm").write_text("".join(f"{k} {v:g}\n" for k, v in params.items()))
        self.proc = SitlProcess(["--speedup", str(SPEEDUP), "--tcp", "127.0.0.1:0", "--no-out",
                                 "--xbee", xbee, "--rc-file", str(tmp / "rc.csv"),
                                 "--defaults", str(ROOT / "params" / "hytaq.parm"),
                                 "--defaults", str(tmp / "extra.parm")],
                                tmp / "state", command=[str(HYTAQ_SITL)])
        self.port = self.proc.ready["xbee"][0]
        try:
            self.gcs = Vehicle(self.proc.tcp_url, process=self.proc, speedup=SPEEDUP)
        except BaseException:
            self.proc.kill()
            raise
        self.stage = "at rest"
        self.armed_s: float | None = None

    def drive(self, records: list[dict], rolling_run: bool) -> bool:
        """Advance the ground station's timeline by the records so far; True once the run is over.

        The timeline starts at the client's first record (at RUDDER_S at the
        earliest), so the client sees the vehicle at rest first however long
        it took to start.
        """
        if not records:
            return False
        if self.stage == "at rest" and records[-1]["time_boot_ms"] * 1e-3 >= RUDDER_S:
            self.gcs.set_rc_from_map({3: 1000, 4: 2000})   # rudder arm: 2 s hold
            self.stage = "arming"
        armed = [r for r in records if r["flags"] & FLAG_ARMED]
        if self.stage == "arming" and armed:
            self.armed_s = armed[0]["time_boot_ms"] * 1e-3
            self.gcs.set_rc_from_map({4: 1500})
            self.stage = "armed"
        if self.armed_s is None:
            return False
        now_s = records[-1]["time_boot_ms"] * 1e-3
        if not rolling_run:
            return now_s >= self.armed_s + SHORT_AFTER_ARM_S
        if self.stage == "armed" and now_s >= self.armed_s + DRIVE_AFTER_ARM_S:
            self.gcs.set_rc_from_map({3: 1500})
            self.stage = "driving"
        return now_s >= self.armed_s + ROLLING_AFTER_ARM_S

    def stop(self) -> dict[str, Trace]:
        """SIGTERM (clean exit, log flushed); the log's traces."""
        code = self.proc.stop()
        self.gcs.close()
        assert code == 0, self.proc.stderr_tail()
        return read_log(self.proc.log_path)


def wait_for(predicate, wall_timeout_s: float) -> bool:
    """Poll `predicate` (a guard against a stalled emulator, not a timing)."""
    end = time.monotonic() + wall_timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def receive_with_digi(run: Run, device_class: type, rolling_run: bool, api_mode: int, protocol: int) -> list[dict]:
    """Open the station port with digi-xbee; the records until the run's timeline is over."""
    device = device_class(run.port, 57600)
    # No bound on how long this takes: under CPU load digi-xbee itself can miss
    # the wake-up for a reply that came quickly and sit out its 4 s timeout
    # (it then finds the reply, or gives up and opens again); the reply timing
    # is tested in simulated time in test_xbee_link.
    open_with_retries(device)
    try:
        assert device.operating_mode == (OperatingMode.ESCAPED_API_MODE if api_mode == 2
                                         else OperatingMode.API_MODE)
        assert device.get_protocol() == (XBeeProtocol.ZIGBEE if protocol else XBeeProtocol.RAW_802_15_4)
        # The callback runs on the library's reader thread: keep what came, check it
        # here (a record that fails to unpack is missing, and the sequence shows it).
        received: list[tuple[str, dict]] = []

        def on_data(msg) -> None:
            received.append((str(msg.remote_device.get_64bit_addr()), unpack_record(bytes(msg.data))))

        device.add_data_received_callback(on_data)
        until_s = RUDDER_S + ARM_HOLD_S + (ROLLING_AFTER_ARM_S if rolling_run else SHORT_AFTER_ARM_S)
        wall_guard_s = 30.0 + 3.0 * until_s / SPEEDUP
        assert wait_for(lambda: run.drive([r for _, r in received], rolling_run), wall_guard_s), \
            f"records stopped at {received[-1:] or 'none'} ({run.stage})\n{run.proc.stderr_tail()}"
    finally:
        device.close()
    assert {addr for addr, _ in received} == {VEHICLE_ADDR}
    return [record for _, record in received]


def check_stream(records: list[dict], rate_hz: float) -> None:
    """No record lost, and one every 1/XBEE_RATE simulated seconds.

    The rates used here divide the 50 Hz radio task's rate, so the period
    is exact (other rates are met on average with a 20 ms jitter).
    """
    assert len(records) > 10
    seqs = [r["seq"] for r in records]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    steps_ms = {b["time_boot_ms"] - a["time_boot_ms"] for a, b in zip(records, records[1:])}
    assert steps_ms == {round(1000 / rate_hz)}


def check_against_log(records: list[dict], log: dict[str, Trace], rolling_run: bool) -> None:
    """Each record against the log at its time.

    GRND is logged every loop while the vehicle rolls armed, so it has the
    record's own loop: speed and thrusts must agree to the record's rounding.
    ATT (25 Hz), WENC and BAT (10 Hz) are logged at other loops and are
    interpolated to the record's time.
    """
    exact = 0
    armed_s = log["armed"].t_s[0] if log["armed"].t_s else math.inf  # one arming per run
    for r in records:
        t_s = r["time_boot_ms"] * 1e-3
        where = f"record {r['seq']} at {t_s:.2f} s: {r}"
        assert r["custom_mode"] == log["mode"].last_before(t_s, 0), where
        armed = bool(log["armed"].last_before(t_s, False))
        assert bool(r["flags"] & FLAG_ARMED) == armed, where
        # Rolling on linoleum: always on the ground; no failsafe in this run.
        assert r["flags"] & FLAG_ON_GROUND and log["gnd"].at(t_s) == 1, where
        assert not r["flags"] & FLAG_FAILSAFE and not log["err"].t_s, where

        pitch_err = abs(r["pitch_cd"] / 100 - log["pitch"].at(t_s))
        assert pitch_err < 1.0, where
        speed_mps = r["ground_speed_mmps"] / 1000
        logged_mps = log["grnd_spd"].exact(t_s)
        if logged_mps is None:
            # Disarmed (or armed in this very loop, after GRND's turn): motors stopped.
            assert not armed or log["armed"].exact(t_s) is not None, where
            assert r["f1_mn"] == r["f2_mn"] == 0, where
            speed_err = abs(speed_mps - log["wenc_spd"].at(t_s))
            assert speed_err < 0.1, where
        else:
            exact += 1
            speed_err = abs(speed_mps - logged_mps)
            assert speed_err <= 0.0005 + 1e-6, where
            thrust_err = max(abs(r["f1_mn"] / 1000 - log["grnd_f1"].exact(t_s)),
                             abs(r["f2_mn"] / 1000 - log["grnd_f2"].exact(t_s)))
            assert thrust_err <= 0.0005 + 1e-6, where
        # WENC is logged at 10 Hz and interpolated; in the first second after
        # arming the cage rocks as the body pitches up, and the count turns
        # between two samples by up to a few counts more.
        count_err = abs(r["encoder_count"] - log["wenc_cnt"].at(t_s))
        assert count_err < (10 if 0.0 <= t_s - armed_s < 1.0 else 5), where
        volt_err = abs(r["voltage_mv"] / 1000 - log["volt"].at(t_s))
        assert volt_err < 0.05, where

    # The records saw what the ground station did: ROLLING from boot, at rest
    # until armed by the 2 s rudder hold, and in the long run 3 m/s at the
    # 90 deg rolling pitch (aviation -90).
    first_armed = next(r for r in records if r["flags"] & FLAG_ARMED)
    assert exact >= len([r for r in records if r["flags"] & FLAG_ARMED]) - 1 > 0
    assert all(r["custom_mode"] == ROLLING for r in records)
    at_rest = records[:records.index(first_armed)]
    assert (first_armed["time_boot_ms"] - records[0]["time_boot_ms"]) * 1e-3 > ARM_HOLD_S - 0.2
    assert all(abs(r["pitch_cd"]) < 200 and r["encoder_count"] == 0 for r in at_rest)
    assert 11_000 < records[0]["voltage_mv"] < 13_000
    if rolling_run:
        late = [r for r in records if r["time_boot_ms"] * 1e-3 >= first_armed["time_boot_ms"] * 1e-3 + 11.0]
        assert late
        assert all(abs(r["ground_speed_mmps"] - 3000) < 400 for r in late), \
            [(r["time_boot_ms"], r["ground_speed_mmps"]) for r in late]
        assert all(r["pitch_cd"] < -8500 for r in late), late
        assert late[-1]["encoder_count"] > 10_000     # ~100 counts per m (WENC_CPR, WENC_RADIUS)
        # Drawing current while rolling: the voltage sags from its value at rest.
        assert late[-1]["voltage_mv"] < records[0]["voltage_mv"] - 50


CASES = [  # api mode, firmware, the digi-xbee class, the long rolling run, XBEE_RATE
    pytest.param(2, 0, Raw802Device, True, 10, id="api2-802.15.4-rolling", marks=pytest.mark.slow),
    pytest.param(1, 0, XBeeDevice, False, 10, id="api1-802.15.4"),
    pytest.param(1, 1, ZigBeeDevice, False, 25, id="api1-zigbee"),
    pytest.param(2, 1, XBeeDevice, False, 5, id="api2-zigbee"),
]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("api_mode,protocol,device_class,rolling_run,rate_hz", CASES)
def test_digi_xbee_records_match_the_vehicle_log(tmp_path, api_mode, protocol, device_class, rolling_run,
                                                 rate_hz):
    run = Run(tmp_path, f"pty:{tmp_path}/xbee",
              {"XBEE_API": api_mode, "XBEE_PROTO": protocol, "XBEE_RATE": rate_hz})
    try:
        records = receive_with_digi(run, device_class, rolling_run, api_mode, protocol)
    finally:
        log = run.stop()
    check_stream(records, rate_hz)
    check_against_log(records, log, rolling_run)


@pytest.mark.timeout(120)
def test_monitor_csv_over_tcp_matches_the_vehicle_log(tmp_path):
    run = Run(tmp_path, "tcp:127.0.0.1:0", {"XBEE_API": 1, "XBEE_PROTO": 1})
    try:
        assert run.port.startswith("tcp:")
        url = "socket://" + run.port.removeprefix("tcp:")
        monitor = subprocess.Popen([sys.executable, str(MONITOR), url, "--api", "1"],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(monitor.stdout), daemon=True)
        reader.start()

        def records() -> list[dict]:
            return [dict(zip(FIELDS, map(int, line.split(",")))) for line in lines[1:]]
        try:
            wall_guard_s = 30.0 + 3.0 * (RUDDER_S + ARM_HOLD_S + SHORT_AFTER_ARM_S) / SPEEDUP
            assert wait_for(lambda: run.drive(records(), rolling_run=False), wall_guard_s), \
                f"monitor stopped at {lines[-1:]} ({run.stage})\n{run.proc.stderr_tail()}"
        finally:
            monitor.send_signal(signal.SIGINT)  # Ctrl-C: the summary, exit code 0
            monitor.wait(timeout=30)
            reader.join(5)
            err = monitor.stderr.read()
    finally:
        log = run.stop()
    assert monitor.returncode == 0, err
    assert tuple(lines[0].strip().split(",")) == FIELDS
    got = records()
    assert f"{len(got)} records, 0 missed (sequence gaps), 0 bad records" in err
    check_stream(got, 10)
    check_against_log(got, log, rolling_run=False)
