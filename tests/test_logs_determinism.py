"""DataFlash logs: determinism (same input, same bytes) and readability by pymavlink's tools."""

from __future__ import annotations

import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from pymavlink import DFReader

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "examples" / "demo_mission.csv"
MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"
HEADER_TYPES = {"FMT", "FMTU", "UNIT", "MULT"}
#: SPEC section 12: at least these, with the two vehicle messages GRND and SIM.
REQUIRED_TYPES = {"PARM", "MSG", "MODE", "ATT", "BAT", "RCIN", "RCOU", "WENC", "PM", "GRND", "SIM"}


def run_offline(state: Path, *args: str, rc_file: Path = DEMO) -> Path:
    """One emulator run to its --duration; the path of its log."""
    cmd = [sys.executable, "-m", "sitl", "--rc-file", str(rc_file), "--no-out", "--xbee", "none",
           "--tcp", "127.0.0.1:0", "--state-dir", str(state), *args]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return state / "logs" / "00000001.BIN"


def messages(path: Path) -> list[str]:
    log = DFReader.DFReader_binary(str(path))
    return [str(m) for m in iter(log.recv_msg, None)]


def modes(path: Path) -> list[int]:
    log = DFReader.DFReader_binary(str(path))
    return [m.ModeNum for m in iter(lambda: log.recv_match(type="MODE"), None)]


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory) -> Path:
    """The demo mission through take-off, rolling and the turn (40 simulated s)."""
    return run_offline(tmp_path_factory.mktemp("demo"), "--speedup", "0", "--duration", "40")


def test_offline_replay_twice_is_byte_identical(demo_log, tmp_path):
    again = run_offline(tmp_path, "--speedup", "0", "--duration", "40")
    assert again.read_bytes() == demo_log.read_bytes()
    assert modes(demo_log) == [0, 2, 40]


def test_speedup_does_not_change_the_log(tmp_path):
    fast = run_offline(tmp_path / "s0", "--speedup", "0", "--duration", "6")
    paced = run_offline(tmp_path / "s5", "--speedup", "5", "--duration", "6")
    a, b = messages(fast), messages(paced)
    differ = [(x, y) for x, y in zip(a, b) if x != y]
    assert len(a) == len(b) and not [d for d in differ if "SIM_SPEEDUP" not in d[0]], differ[:3]
    assert fast.read_bytes() == paced.read_bytes(), f"logs differ in {differ[:3]}"


def test_another_seed_gives_another_log(tmp_path):
    seed0 = run_offline(tmp_path / "a", "--speedup", "0", "--duration", "6")
    seed1 = run_offline(tmp_path / "b", "--speedup", "0", "--duration", "6", "--seed", "1")
    assert seed0.read_bytes() != seed1.read_bytes()
    imu0 = [m for m in messages(seed0) if m.startswith("IMU")]
    imu1 = [m for m in messages(seed1) if m.startswith("IMU")]
    assert len(imu0) == len(imu1) and imu0 != imu1  # the sensor noise, same schedule
    assert modes(seed0) == modes(seed1)


@pytest.mark.parametrize("fast_index", ["0", "1"], ids=["python-indexer", "cython-indexer"])
def test_dfreader_indexers_read_every_type_without_warnings(demo_log, fast_index, monkeypatch, capfd):
    if fast_index == "1":
        from pymavlink import dfindexer
        if not dfindexer.available:
            pytest.skip("pymavlink built without its Cython indexer")
    monkeypatch.setenv("PYMAVLINK_FAST_INDEX", fast_index)
    log = DFReader.DFReader_binary(str(demo_log))
    counts = Counter(m.get_type() for m in iter(log.recv_msg, None))
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    assert REQUIRED_TYPES <= set(counts)
    assert "BAD_DATA" not in counts
    by_name = {f.name: f for f in log.formats.values()}
    for name in set(counts) - HEADER_TYPES:
        fmt = by_name[name]
        assert fmt.units is not None, f"{name} has no FMTU units"
        assert fmt.units[fmt.colhash["TimeUS"]] == "µs", name
    assert log.mav_type == 2  # the first MSG says Copter: pymavlink shows ArduCopter mode names
    grnd = by_name["GRND"].columns
    assert grnd == ["TimeUS", "TSpd", "Spd", "TPit", "Pit", "UF", "UT", "F1", "F2"]


def test_both_indexers_agree(demo_log, monkeypatch):
    counts = {}
    for fast in ("0", "1"):
        monkeypatch.setenv("PYMAVLINK_FAST_INDEX", fast)
        log = DFReader.DFReader_binary(str(demo_log))
        counts[fast] = Counter(m.get_type() for m in iter(log.recv_msg, None))
    assert counts["0"] == counts["1"]


def test_mavlogdump_reads_every_type_with_units(demo_log):
    done = subprocess.run([sys.executable, str(MAVLOGDUMP), "--verbose", str(demo_log)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    shown = set(re.findall(r"^\S+ \S+: (\w+)$", done.stdout, flags=re.M))
    assert REQUIRED_TYPES <= shown
    for name in shown - HEADER_TYPES:
        block = re.search(rf"^\S+ \S+: {name}\n((?:    .*\n)+)", done.stdout, flags=re.M).group(1)
        assert re.search(r"^    TimeUS: \d+ µs", block, flags=re.M), f"{name}: no units"
    assert re.search(r"^    Spd: -?\d+\.\d+ m/s", done.stdout, flags=re.M)  # GRND speed in m/s


def test_live_session_tlog_replays_to_the_same_modes(hytaq_sitl, tmp_path):
    """A ground station's recording of a live session, fed back as the receiver."""
    v = hytaq_sitl(tlog=True)
    v.wait_ready_to_arm()
    v.set_rc_from_map({4: 2000})  # rudder arming, as a pilot does
    v.wait_armed(timeout_s=5)
    v.set_rc_from_map({4: 1500, 5: 1300})  # ALT_HOLD
    v.wait_mode("ALT_HOLD")
    v.delay_sim_time(1.0)
    v.set_rc(5, 1550)  # ROLLING
    v.wait_mode("ROLLING")
    v.delay_sim_time(2.0)
    v.set_rc(5, 1800)  # BRAKE
    v.wait_mode("BRAKE")
    v.delay_sim_time(1.0)
    live_end_s = v.sim_time_s()
    assert v.stop() == 0
    live = modes(v.log_path)
    assert live == [0, 2, 40, 17]
    tlog = v.state_dir / "session.tlog"
    replayed = run_offline(tmp_path, "--speedup", "0", "--duration", f"{live_end_s:.1f}", rc_file=tlog)
    assert modes(replayed) == live
    texts = [m for m in messages(replayed) if m.startswith("MSG")]
    assert any("Arming motors" in t for t in texts)
