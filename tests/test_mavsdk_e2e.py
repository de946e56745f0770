"""MAVSDK-Python against the real `hytaq-sitl` process (SPEC §10, CLIENTS.md).

The emulator runs at twice real time (MAVSDK times its requests on the wall
clock) and sends its UDP output through a tap in this process to a MAVSDK
ground station in a subprocess (`mavsdk_client.py`, under a timeout, since
MAVSDK's native calls block in C). The client reports what MAVSDK made of
the vehicle; the tap decodes both directions with pymavlink, so the test
also sees the commands MAVSDK sent and the vehicle's acks and heartbeats;
a pymavlink link on the TCP server checks the end state.
"""

from __future__ import annotations

import json
import select
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

pytest.importorskip("mavsdk", minversion="4.1", reason="MAVSDK-Python 4.x (native) not installed")

from sitl_process import MODES, Link, M, Sitl, free_port  # noqa: E402

pytestmark = [pytest.mark.e2e, pytest.mark.peer]

CLIENT = Path(__file__).with_name("mavsdk_client.py")
CLIENT_TIMEOUT_S = 120.0
SPEEDUP = 2.0
HOME = (47.3977, 8.5456, 488.0, 90.0)  # lat, lon, alt, heading
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED
CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ACCEPTED = M.MAV_RESULT_ACCEPTED


class Tap:
    """A UDP relay between the vehicle and a ground station that decodes what passes.

    The vehicle sends to `vehicle_port`; the relay forwards to the ground
    station on `gcs_port` and sends its answers back to wherever the vehicle
    sends from. `to_gcs` and `to_vehicle` collect the decoded messages.
    """

    def __init__(self, gcs_port: int) -> None:
        self.gcs_addr = ("127.0.0.1", gcs_port)
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.vehicle_port = self.vehicle_side.getsockname()[1]
        self.gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_side.bind(("127.0.0.1", 0))
        self.vehicle_addr: tuple[str, int] | None = None
        self.to_gcs: list = []
        self.to_vehicle: list = []
        self._parsers = {self.vehicle_side: M.MAVLink(None), self.gcs_side: M.MAVLink(None)}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._relay, daemon=True)
        self._thread.start()

    def _relay(self) -> None:
        socks = [self.vehicle_side, self.gcs_side]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.1)
            for sock in ready:
                data, addr = sock.recvfrom(65536)
                if sock is self.vehicle_side:
                    self.vehicle_addr = addr
                    dest, out, seen = self.gcs_addr, self.gcs_side, self.to_gcs
                else:
                    dest, out, seen = self.vehicle_addr, self.vehicle_side, self.to_vehicle
                if dest is not None:
                    try:
                        out.sendto(data, dest)
                    except OSError:  # nobody listening yet
                        pass
                seen.extend(self._parsers[sock].parse_buffer(data) or [])

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.vehicle_side.close()
        self.gcs_side.close()


def run_client(port: int, out_dir: Path) -> dict[str, dict]:
    """Run the MAVSDK client; its reports by step."""
    stderr_path = out_dir / "mavsdk.stderr"
    with open(stderr_path, "wb") as err:
        try:
            done = subprocess.run([sys.executable, str(CLIENT), str(port)], stdout=subprocess.PIPE,
                                  stderr=err, timeout=CLIENT_TIMEOUT_S, stdin=subprocess.DEVNULL)
            stdout, code = done.stdout, done.returncode
        except subprocess.TimeoutExpired as e:
            stdout, code = e.stdout or b"", "timeout"
    lines = stdout.decode(errors="replace").splitlines()
    steps = {r["step"]: r for r in map(json.loads, lines)}
    log_tail = stderr_path.read_text(errors="replace")[-3000:]
    assert code == 0 and "done" in steps, f"client: {code}\n" + "\n".join(lines) + "\n" + log_tail
    return steps


def acks(tap: Tap, command: int) -> list[int]:
    return [m.result for m in tap.to_gcs if m.get_type() == "COMMAND_ACK" and m.command == command]


def commands(tap: Tap, command: int) -> list:
    return [m for m in tap.to_vehicle if m.get_type() == "COMMAND_LONG" and m.command == command]


def mode_states(tap: Tap) -> list[tuple[int, bool]]:
    """The vehicle's (custom_mode, armed) as its heartbeats went by, repeats dropped."""
    states: list[tuple[int, bool]] = []
    for m in tap.to_gcs:
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
            state = (m.custom_mode, bool(m.base_mode & ARMED))
            if not states or states[-1] != state:
                states.append(state)
    return states


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """One emulator, the tap and the MAVSDK client's reports."""
    tmp = tmp_path_factory.mktemp("mavsdk")
    tap = Tap(free_port())
    home = ",".join(f"{x:g}" for x in HOME)
    sitl = Sitl(tmp / "vehicle", "--out", f"udpout:127.0.0.1:{tap.vehicle_port}", "--home", home,
                speedup=SPEEDUP)
    try:
        steps = run_client(tap.gcs_addr[1], tmp)
        link = Link(sitl.tcp_url)
        yield steps, tap, link
        link.close()
    finally:
        tap.close()
        assert sitl.stop() == 0


def test_autopilot_discovered(session):
    steps, _, _ = session
    found = steps["discovered"]
    assert found["sysid"] == 1
    assert found["autopilot"] == "ARDUPILOT" and found["vehicle"] == "MULTICOPTER"


def test_telemetry(session):
    tel = session[0]["telemetry"]
    assert tel["lat_deg"] == pytest.approx(HOME[0], abs=1e-5)
    assert tel["lon_deg"] == pytest.approx(HOME[1], abs=1e-5)
    assert tel["alt_m"] == pytest.approx(HOME[2], abs=1.5) and abs(tel["rel_alt_m"]) < 0.5
    assert abs(tel["roll_deg"]) < 3 and abs(tel["pitch_deg"]) < 3
    assert tel["yaw_deg"] == pytest.approx(HOME[3], abs=3)
    assert 12.4 < tel["voltage_v"] < 12.7 and 90 <= tel["remaining_percent"] <= 100
    assert tel["in_air"] is False and tel["landed_state"] == "ON_GROUND"
    assert tel["flight_mode"] == "STABILIZED" and tel["armed"] is False


def test_set_rate_is_acked_and_applied(session):
    steps, tap, _ = session
    rates = steps["rates"]
    # Rates from the vehicle's timestamps: simulated seconds.
    assert rates["default_attitude_hz"] == pytest.approx(10.0, rel=0.05)
    assert rates["slow_attitude_hz"] == pytest.approx(2.0, rel=0.05)
    asked = {(int(c.param1), c.param2) for c in commands(tap, M.MAV_CMD_SET_MESSAGE_INTERVAL)}
    assert {(M.MAVLINK_MSG_ID_ATTITUDE, 500_000.0), (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 500_000.0),
            (M.MAVLINK_MSG_ID_BATTERY_STATUS, 1_000_000.0)} <= asked, asked
    results = acks(tap, M.MAV_CMD_SET_MESSAGE_INTERVAL)
    assert results and set(results) == {ACCEPTED}


def test_params_typed_and_set(session):
    steps, _, link = session
    params = steps["params"]
    assert params["sr0_extra1"] == 10
    assert params["grnd_spd_p"] == pytest.approx(0.6)
    assert params["grnd_spd_p_after"] == pytest.approx(0.75)
    assert params["wrong_getter"] == {"get_param_float:SR0_EXTRA1": "WRONG_TYPE",
                                      "get_param_int:GRND_SPD_P": "WRONG_TYPE"}
    # The value is the vehicle's, not MAVSDK's cache: read back on another channel.
    value = link.param_request("GRND_SPD_P")
    assert value.param_value == pytest.approx(0.75) and value.param_type == M.MAV_PARAM_TYPE_REAL32


def test_arm_hold_disarm(session):
    steps, tap, link = session
    assert steps["armed"]["attempts"] >= 1 and steps["hold"]["flight_mode"] == "HOLD"
    stab, brake = MODES["STABILIZE"], MODES["BRAKE"]
    assert mode_states(tap) == [(stab, False), (stab, True), (brake, True), (brake, False)]
    holds = commands(tap, M.MAV_CMD_DO_SET_MODE)
    assert [(c.param1, c.param2) for c in holds] == [(CUSTOM | ARMED, float(brake))]
    assert acks(tap, M.MAV_CMD_DO_SET_MODE) == [ACCEPTED]
    arming = [(c.param1, r) for c, r in zip(commands(tap, M.MAV_CMD_COMPONENT_ARM_DISARM),
                                            acks(tap, M.MAV_CMD_COMPONENT_ARM_DISARM), strict=True)]
    assert arming[-2:] == [(1.0, ACCEPTED), (0.0, ACCEPTED)], arming
    hb = link.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1)
    assert hb.custom_mode == brake and not hb.base_mode & ARMED
