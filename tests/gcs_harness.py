"""Test harness for the GCS library: a fake vehicle and real loopback links.

`FakeVehicle` implements the vehicle facade the GCS is written against;
`Bench` runs `GCS(vehicle, endpoints)` on a simulated clock and connects
pymavlink clients to the endpoints, so that tests read the vehicle's bytes
with an independent MAVLink implementation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.gcs import GCS, gcs_param_defs
from hytaq_fw.modes import MODE_NAMES
from hytaq_fw.params import ParamTable, ParamType, param
from sitl.endpoints import open_endpoint

M = mavlink
MODES = dict(MODE_NAMES)
VEHICLE_DEFS = [
    param("GRND_SPD_P", ParamType.REAL32, 0.2, 0.0, 10.0, "", "Rolling speed P gain"),
    param("FLTMODE1", ParamType.INT8, 0, 0, 40, "", "Flight mode 1"),
    param("RC_OVERRIDE_TIME", ParamType.REAL32, 3.0, -1.0, 120.0, "s", "Override timeout"),
    param("WENC_CPR", ParamType.INT32, 4096, 1, 100_000_000, "", "Encoder counts per revolution"),
]


def make_telemetry() -> SimpleNamespace:
    """Plausible telemetry of a vehicle sitting at home."""
    return SimpleNamespace(
        roll_rad=0.01, pitch_rad=-math.pi / 2, yaw_rad=0.5,
        rollspeed_radps=0.001, pitchspeed_radps=0.002, yawspeed_radps=0.003,
        lat_deg=41.8349, lon_deg=-87.6270, alt_msl_m=181.5, rel_alt_m=1.5,
        pn_m=1.0, pe_m=2.0, pd_m=-1.5, vn_mps=0.5, ve_mps=-0.25, vd_mps=0.1,
        heading_deg=28.6, groundspeed_mps=2.5, airspeed_mps=2.4, climb_mps=-0.1,
        throttle_pct=42.0, home=None,
        gps_fix_type=3, gps_lat_deg=41.83491, gps_lon_deg=-87.62701, gps_alt_msl_m=181.6,
        gps_vel_mps=2.5, gps_cog_deg=350.25, gps_num_sats=10, gps_eph_cm=121,
        imu_gyro=(0.01, -0.02, 0.03), imu_accel=(0.1, -0.2, -9.80665),
        compass_field=(0.2, -0.05, 0.4), baro_pressure_pa=99150.0, baro_temperature_c=24.5,
        battery_voltage_v=12.34, battery_current_a=5.5, battery_consumed_mah=123.4,
        battery_energy_wh=1.5, battery_remaining_pct=88,
        rc_channels_us=[1500, 1500, 1100, 1500, 1000, 1000, 1000, 1000] + [0] * 8,
        rc_rssi=200, servo_pwm_us=[1100, 1200, 1300, 1400],
        wheel_distance_m=12.75, wheel_count=1,
        pid_speed=(2.0, 1.5, 0.1, 0.2, 0.3, 0.4), pid_pitch=(90.0, 88.0, 1.0, 2.0, 3.0, 4.0),
    )


@dataclass
class FakeVehicle:
    """The vehicle facade, recording what the GCS asks of it."""

    num_channels: int = 2
    now_us: int = 0
    mode_number: int = 0
    armed: bool = False
    system_status: int = M.MAV_STATE_STANDBY
    landed_state: int = M.MAV_LANDED_STATE_ON_GROUND
    firmware_version: tuple[int, int, int] = (4, 5, 7)
    firmware_name: str = "HyTAQ"
    sensors_health: tuple[int, int, int] = (0x2F, 0x2E, 0x2D)
    load_permille: int = 123
    prearm_failure: str | None = None
    modes: dict[int, str] = field(default_factory=lambda: dict(MODES))
    telemetry: SimpleNamespace = field(default_factory=make_telemetry)
    calls: list[tuple] = field(default_factory=list)
    gcs: Any = None
    log_dir: Path | None = None
    writing_log: Path | None = None  # the log "being written" (flush_log's answer)

    def __post_init__(self) -> None:
        self.params = ParamTable(gcs_param_defs(self.num_channels) + VEHICLE_DEFS)

    def time_us(self) -> int:
        return self.now_us

    def refuse(self, text: str) -> tuple[bool, str]:
        """As the real vehicle: a refusal is reported by the vehicle itself."""
        if self.gcs is not None:
            self.gcs.send_text(4, text)
        return False, text

    def set_mode(self, number: int, reason: str) -> tuple[bool, str]:
        self.calls.append(("set_mode", number, reason))
        if number not in self.modes:
            return self.refuse(f"No such mode {number}")
        self.mode_number = number
        return True, ""

    def arm(self, force: bool) -> tuple[bool, str]:
        self.calls.append(("arm", force))
        if self.prearm_failure and not force:
            return self.refuse(f"PreArm: {self.prearm_failure}")
        self.armed = True
        return True, ""

    def disarm(self, force: bool) -> tuple[bool, str]:
        self.calls.append(("disarm", force))
        self.armed = False
        return True, ""

    def send_banner(self) -> None:
        self.calls.append(("send_banner",))

    def request_reboot(self) -> None:
        self.calls.append(("reboot",))

    def flush_log(self) -> Path | None:
        self.calls.append(("flush_log",))
        return self.writing_log

    def rc_override(self, channels: list[int | None], now_us: int) -> None:
        self.calls.append(("rc_override", list(channels), now_us))

    def manual_control(self, x: int, y: int, z: int, r: int, now_us: int) -> None:
        self.calls.append(("manual_control", x, y, z, r, now_us))

    def gcs_heartbeat(self, now_us: int) -> None:
        self.calls.append(("gcs_heartbeat", now_us))

    def called(self, name: str) -> list[tuple]:
        return [c for c in self.calls if c[0] == name]


class Bench:
    """A GCS on real endpoints, pumped in simulated time (`dt_us` per update)."""

    def __init__(self, urls: tuple[str, ...] = ("tcp:127.0.0.1:0",), dt_us: int = 20_000,
                 vehicle: FakeVehicle | None = None, state_dir: Path | None = None) -> None:
        self.vehicle = vehicle or FakeVehicle(num_channels=max(2, len(urls)))
        self.endpoints = [open_endpoint(u) for u in urls]
        self.gcs = GCS(self.vehicle, self.endpoints, state_dir)
        self.vehicle.gcs = self.gcs
        self.dt_us = dt_us
        self.clients: list[mavutil.mavfile] = []
        self._inboxes: dict[int, list] = {}

    def tcp_client(self, index: int = 0, dialect: str = "ardupilotmega",
                   source_system: int = 255) -> mavutil.mavfile:
        """A pymavlink client connected to TCP endpoint `index`."""
        port = self.endpoints[index].url.rsplit(":", 1)[1]
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=source_system,
                                          dialect=dialect, autoreconnect=False)
        self.clients.append(conn)
        self.step()
        return conn

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.vehicle.now_us += self.dt_us
            self.gcs.update()

    def _inbox(self, conn: mavutil.mavfile) -> list:
        return self._inboxes.setdefault(id(conn), [])

    def collect(self, conn: mavutil.mavfile, seconds: float) -> list:
        """Every message `conn` gets during `seconds` of simulated time
        (plus any received earlier and not yet consumed)."""
        out = self._inbox(conn)
        self._inboxes[id(conn)] = []
        for _ in range(int(round(seconds * 1e6 / self.dt_us))):
            self.step()
            out.extend(drain(conn))
        out.extend(drain(conn))
        return out

    def wait(self, conn: mavutil.mavfile, mtype: str | list[str], cond=None,
             max_steps: int = 400):
        """Pump until `conn` gets a message of `mtype` satisfying `cond`; None if not.

        Messages received meanwhile stay queued for later calls.
        """
        types = [mtype] if isinstance(mtype, str) else mtype
        inbox = self._inbox(conn)
        for step in range(max_steps + 1):
            if step:
                self.step()
            inbox.extend(drain(conn))
            for k, msg in enumerate(inbox):
                if msg.get_type() in types and (cond is None or cond(msg)):
                    del inbox[:k + 1]
                    return msg
        inbox.clear()
        return None

    def close(self) -> None:
        for conn in self.clients:
            conn.close()
        for ep in self.endpoints:
            ep.close()


def drain(conn: mavutil.mavfile) -> list:
    """Messages already received by `conn` (non-blocking)."""
    out = []
    while True:
        msg = conn.recv_match(blocking=False)
        if msg is None:
            return out
        assert msg.get_type() != "BAD_DATA", f"vehicle sent bad data: {msg}"
        out.append(msg)


def serve(urls: list[str], duration_s: float) -> None:
    """Run a GCS over a fake vehicle at wall-clock pace (for real ground stations).

    Prints ``READY <url> ...`` once the endpoints are open. Test use only: the
    fake vehicle's clock follows the wall clock so interactive clients behave.
    """
    import time

    vehicle = FakeVehicle(num_channels=max(2, len(urls)))
    vehicle.telemetry.home = (41.8349, -87.6270, 180.0)
    endpoints = [open_endpoint(u) for u in urls]
    gcs = GCS(vehicle, endpoints)
    vehicle.gcs = gcs
    print("READY " + " ".join(ep.url for ep in endpoints), flush=True)
    start = time.monotonic()
    while (elapsed := time.monotonic() - start) < duration_s:
        vehicle.now_us = int(elapsed * 1e6)
        gcs.update()
        time.sleep(0.02)
    for ep in endpoints:
        ep.close()


if __name__ == "__main__":
    import sys

    serve(sys.argv[2:], float(sys.argv[1]))
