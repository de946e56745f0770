"""The firmware's building blocks on their own: scheduler, PID, mixer, AHRS."""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from pathlib import Path

import pytest

from hytaq_fw.ahrs import PARAMS as AHRS_PARAMS
from hytaq_fw.ahrs import Ahrs
from hytaq_fw.motors import PARAMS as MOTOR_PARAMS
from hytaq_fw.motors import Mixer, ThrustCurve, pair_thrusts_for_rolling
from hytaq_fw.params import ParamTable, ParamType
from hytaq_fw.pid import Pid
from hytaq_fw.scheduler import Scheduler, Task
from sitl.plant import PlantModel

ROOT = Path(__file__).resolve().parent.parent


def test_firmware_never_imports_the_simulator():
    offenders = []
    for path in (ROOT / "hytaq_fw").rglob("*.py"):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            offenders += [f"{path.name}: {n}" for n in names if n == "sitl" or n.startswith("sitl.")]
    assert offenders == []


def test_parameter_reference_is_up_to_date():
    result = subprocess.run([sys.executable, str(ROOT / "tools" / "gen_param_docs.py"), "--check"],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_scheduler_runs_each_task_at_its_rate_in_priority_order():
    calls = []
    tasks = [
        Task(lambda: calls.append("slow"), "slow", 10, 100, 5),
        Task(lambda: calls.append("fast"), "fast", 0, 100, 1),
        Task(lambda: calls.append("mid"), "mid", 50, 100, 2),
    ]
    sched = Scheduler(tasks, 100, measure_host_time=False)
    for tick in range(100):
        sched.tick(tick * 10_000)
    assert calls.count("fast") == 100
    assert calls.count("mid") == 50
    assert calls.count("slow") == 10
    first_tick = calls[:3]
    assert first_tick == ["fast", "mid", "slow"]
    assert sched.take_period_stats().slips == 0


def test_scheduler_counts_slips_in_simulated_time_and_overruns_in_host_time():
    tasks = [Task(lambda: None, "ten_hz", 10, 100, 1), Task(lambda: sum(range(20000)), "heavy", 0, 1, 2)]
    sched = Scheduler(tasks, 100)
    for tick in range(10):
        sched.tick(tick * 10_000)
    sched.tick(500_000)  # the loop stalled for 0.4 s: both tasks slipped
    stats = sched.take_period_stats()
    assert stats.slips == 2
    assert stats.overruns >= 10  # "heavy" takes more than its 1 us budget
    assert stats.loops == 11


@pytest.fixture
def pid_values():
    return {"T_P": 2.0, "T_I": 1.0, "T_D": 0.5, "T_FF": 0.1, "T_IMAX": 0.3}


def test_pid_terms_and_integrator_limit(pid_values):
    pid = Pid(pid_values, "T_")
    out = pid.update(1.0, 0.0, 0.1)
    assert pid.terms.p == pytest.approx(2.0)
    assert pid.terms.ff == pytest.approx(0.1)
    assert out == pytest.approx(2.0 + 0.1 + 0.1)
    for _ in range(100):
        pid.update(1.0, 0.0, 0.1)
    assert pid.integrator == pytest.approx(0.3)
    pid.update(1.0, 0.5, 0.1)
    assert pid.terms.d == pytest.approx(0.5 * (0.5 - 1.0) / 0.1)


def test_pid_integrator_freezes_while_the_output_is_limited(pid_values):
    pid = Pid(pid_values, "T_")
    pid.update(1.0, 0.0, 0.1)
    held = pid.integrator
    pid.update(1.0, 0.0, 0.1, limit=True)
    assert pid.integrator == held
    pid.update(-1.0, 0.0, 0.1, limit=True)
    assert pid.integrator < held


def _motor_values():
    return dict(ParamTable(MOTOR_PARAMS).values)


def test_mixer_roll_and_yaw_leave_the_pairs_unchanged():
    mixer = Mixer(_motor_values())
    mixer.output(6.0, 0.0, 0.1, 0.0)
    front, rear = mixer.front_pair_n, mixer.rear_pair_n
    assert front - rear == pytest.approx(0.1 / 0.13, rel=1e-6)  # nose-up moment: front pair pushes more
    mixer.output(6.0, 0.05, 0.1, 0.02)
    assert mixer.front_pair_n == pytest.approx(front)
    assert mixer.rear_pair_n == pytest.approx(rear)
    f = mixer.motor_thrust_n
    arm = 0.13
    roll = arm * (-f[0] + f[1] + f[2] - f[3])
    yaw = 0.016 * (f[0] + f[1] - f[2] - f[3])
    assert roll == pytest.approx(0.05, rel=1e-6)
    assert yaw == pytest.approx(0.02, rel=1e-6)


def test_paper_split_of_eq_36():
    f1, f2 = pair_thrusts_for_rolling(0.667, 0.0728, 0.13)
    assert f1 + f2 == pytest.approx(0.667)
    assert (f1 - f2) * 0.13 == pytest.approx(0.0728)


def test_firmware_thrust_curve_matches_the_plant():
    model = PlantModel.load()
    curve = ThrustCurve(_motor_values())
    for thrust in (0.05, 0.5, 1.6, 3.0, 4.4):
        pwm = curve.pwm_for_thrust(thrust)
        assert model.propulsion.thrust_for_pwm(pwm) == pytest.approx(thrust, abs=0.01)


def test_ahrs_tracks_a_pitch_through_ninety_degrees():
    values = dict(ParamTable(AHRS_PARAMS).values)
    ahrs = Ahrs(values)
    field_earth = (0.19, 0.0, 0.52)
    ahrs.initialise((0.0, 0.0, -9.80665), (0.19, 0.0, 0.52), (1.0, 0.0, 0.0))
    dt = 0.01
    rate = -math.radians(20.0)  # nose down at 20 deg/s, to -110 deg and back up to -80
    pitch = 0.0
    worst = 0.0
    for step in range(1000):
        if step == 550:
            rate = -rate
        pitch += rate * dt
        g = 9.80665
        accel = (g * math.sin(pitch), 0.0, -g * math.cos(pitch))
        c, s = math.cos(pitch), math.sin(pitch)
        fx, fy, fz = field_earth
        field = (c * fx - s * fz, fy, s * fx + c * fz)
        ahrs.update((0.0, rate, 0.0), accel, field, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), dt)
        theta_true = -pitch
        err = math.degrees(abs(math.remainder(ahrs.theta_rad - theta_true, 2 * math.pi)))
        worst = max(worst, err)
    assert worst < 1.0
    assert math.degrees(ahrs.theta_rad) == pytest.approx(math.degrees(-pitch), abs=0.5)
    assert abs(math.degrees(ahrs.heading_rad)) < 1.0


def test_param_declarations_follow_ardupilot_types():
    from hytaq_fw.vehicle import all_param_defs
    from sitl.sim_params import SIM_PARAMS

    table = ParamTable(all_param_defs(SIM_PARAMS))
    assert table.definition("SCHED_LOOP_RATE").ptype == ParamType.INT16
    assert table.definition("FLTMODE1").ptype == ParamType.INT8
    for name in ("GRND_PITCH", "GRND_SPD_P", "BATT_LOW_VOLT", "WENC_RADIUS"):
        assert table.definition(name).ptype == ParamType.REAL32
    assert all(len(name) <= 16 for name in table.names)
    assert [table.values[f"FLTMODE{n}"] for n in range(1, 7)] == [0, 2, 9, 40, 40, 17]
