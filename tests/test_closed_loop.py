"""The firmware flies and rolls the plant: physical outcomes, in simulated time."""

from __future__ import annotations

import math

import pytest
from closed_loop import ARM, fly, mean
from pymavlink.DFReader import DFReader_binary

from sitl.plant import PlantModel

MODEL = PlantModel.load()
G = MODEL.gravity_mps2


def steady_rolling(speed_mps: float, theta_rad: float, crr: float) -> tuple[float, float]:
    """Eqs. 34 and 35 on the plant model file: (u_f, u_theta)."""
    m_total = MODEL.body.mass_kg + MODEL.cage.mass_kg
    area = 2.0 * MODEL.cage.radius_m * MODEL.cage.width_m
    drag = 0.5 * MODEL.air_density_kgpm3 * area * speed_mps ** 2
    u_f = (drag + m_total * G * crr) / (math.sin(theta_rad) + crr * math.cos(theta_rad))
    u_theta = MODEL.body.mass_kg * MODEL.body.com_offset_m * G * math.sin(theta_rad)
    return u_f, u_theta


def test_alt_hold_holds_two_metres_for_thirty_seconds(tmp_path):
    run = fly(tmp_path, "0,1500,1500,1000,1500,1300\n" + ARM + "7.0,,,1700,1500,\n")
    run.advance(30.0, stop=lambda s: s.height_m >= 1.95)
    assert run.history[-1].height_m >= 1.95, "never climbed to 2 m"
    run.sticks = {3: 1500}
    settle = run.sim.time_s + 5.0
    run.advance(settle + 30.0)
    held = run.between(settle, settle + 30.0)
    assert all(s.mode == "ALT_HOLD" and s.armed for s in held)
    heights = [s.height_m for s in held]
    assert max(abs(h - 2.0) for h in heights) <= 0.2, (min(heights), max(heights))


def test_stabilize_at_hover_throttle_stays_upright(tmp_path):
    # Mid-stick is the hover thrust in STABILIZE: take off and stay level.
    run = fly(tmp_path, "0,1500,1500,1000,1500,1000\n" + ARM + "7.0,,,1560,1500,\n9.0,,,1510,1500,\n")
    run.advance(25.0)
    flying = run.between(10.0, 25.0)
    assert all(s.mode == "STABILIZE" and s.armed for s in flying)
    assert max(s.height_m for s in flying) > 0.3, "never left the ground"
    tilts = [math.degrees(abs(run.fw.ahrs.roll_rad)), max(abs(s.att_pitch_deg) for s in flying)]
    assert max(tilts) < 5.0


@pytest.mark.parametrize("surface,crr", [("linoleum", 0.015), ("carpet", 0.030), ("turf", 0.090)])
def test_rolling_holds_three_metres_per_second_at_ninety_degrees(tmp_path, surface, crr):
    # ROLLING at mid throttle: 3 m/s with GRND_SPD_MAX 6.
    run = fly(tmp_path, "0,1500,1500,1000,1500,1550\n" + ARM + "8.0,,,1500,1500,\n", surface_crr=crr)
    run.advance(45.0)
    rolling = run.between(10.0, 45.0)
    assert all(s.mode == "ROLLING" and s.armed and s.on_ground for s in rolling)
    last = run.between(35.0, 45.0)
    assert mean(s.speed_mps for s in last) == pytest.approx(3.0, abs=0.10)
    assert mean(s.theta_deg for s in last) == pytest.approx(90.0, abs=2.0)
    assert mean(s.att_pitch_deg for s in last) == pytest.approx(-90.0, abs=2.0)
    assert min(s.f2_n for s in rolling) >= 0.0
    if surface == "linoleum":
        u_f, u_theta = steady_rolling(3.0, math.radians(90.0), crr)
        assert mean(s.uf_n for s in last) == pytest.approx(u_f, rel=0.05)
        assert mean(s.ut_nm for s in last) == pytest.approx(u_theta, rel=0.05)


def test_yaw_stick_turns_at_the_commanded_rate(tmp_path):
    run = fly(tmp_path, "0,1500,1500,1000,1500,1550\n" + ARM + "8.0,,,1500,1500,\n25.0,,,,1700,\n")
    run.advance(40.0)
    turning = run.between(30.0, 40.0)
    commanded = mean(s.target_turn_dps for s in turning)
    assert commanded > 20.0
    # The plant's own heading change, not the estimator's rate.
    yaw_change = math.degrees(math.remainder(math.radians(turning[-1].yaw_deg - turning[0].yaw_deg), 2 * math.pi))
    elapsed = turning[-1].t - turning[0].t
    unwrapped = sum(
        math.degrees(math.remainder(math.radians(b.yaw_deg - a.yaw_deg), 2 * math.pi))
        for a, b in zip(turning, turning[1:])
    )
    assert unwrapped / elapsed == pytest.approx(commanded, rel=0.20)
    assert yaw_change is not None


@pytest.mark.slow
def test_mission_flies_rolls_and_lands(tmp_path):
    rows = (
        "0,1500,1500,1000,1500,1000\n" + ARM +
        "7.0,,,1000,1500,1300\n"      # ALT_HOLD
        "8.0,,,1750,1500,\n"          # climb
        "11.0,,,1500,1500,\n"         # hold
        "15.0,,,1500,1500,1550\n"     # ROLLING while airborne: lands, pitches up, rolls
        "45.0,,,1500,1500,1300\n"     # ALT_HOLD on the ground: stops, levels
        "75.0,,,1750,1500,\n"         # can take off again
        "79.0,,,1500,1500,\n"
        "82.0,,,1500,1500,1400\n"     # LAND: disarms on touchdown
    )
    run = fly(tmp_path, rows)
    run.advance(100.0)
    h = run.history
    modes = [s.mode for s in h]
    assert "ROLLING" in modes and modes[-1] == "LAND"
    assert max(s.height_m for s in run.between(11.0, 15.0)) > 1.5
    rolled = run.between(30.0, 45.0)
    assert all(s.on_ground for s in rolled)
    assert mean(s.speed_mps for s in rolled[-50:]) == pytest.approx(3.0, abs=0.3)
    assert max(s.theta_deg for s in rolled) > 85.0
    stopped = run.between(70.0, 75.0)
    assert all(abs(s.speed_mps) < 0.2 and abs(s.theta_deg) < 5.0 for s in stopped)
    assert max(s.height_m for s in run.between(75.0, 82.0)) > 1.0, "no take-off after rolling"
    assert not h[-1].armed and h[-1].on_ground
    # The log tells the same story: modes with their reasons, arming, rolling.
    run.sim.close()
    log = DFReader_binary(str(tmp_path / "logs" / "00000001.BIN"))
    modes, arms, grnd = [], [], 0
    while (m := log.recv_match(type=["MODE", "ARM", "GRND"])) is not None:
        if m.get_type() == "MODE":
            modes.append((m.ModeNum, m.Rsn))
        elif m.get_type() == "ARM":
            arms.append((m.ArmState, m.Method))
        else:
            grnd += 1
    assert modes == [(0, 26), (2, 1), (40, 1), (2, 1), (9, 1)]
    assert arms == [(1, 0), (0, 2)]  # rudder arm; disarmed by the firmware on touchdown
    assert grnd > 100 * 15
    texts = run.texts()
    for expected in ("Arming motors", "Mode ALT_HOLD", "Mode ROLLING", "ROLLING: airborne, landing first",
                     "ROLLING: on the ground, rolling", "ALT_HOLD: stopped and level, flight control active",
                     "Mode LAND", "Disarming motors (landed)"):
        assert any(t.startswith(expected) for t in texts), (expected, texts)


def test_rc_loss_in_flight_lands_and_disarms(tmp_path):
    run = fly(tmp_path, "0,1500,1500,1000,1500,1300\n" + ARM + "7.0,,,1750,1500,\n10.0,,,1500,1500,\n")
    run.advance(14.0)
    assert run.history[-1].height_m > 1.5
    run.fw.params.set("SIM_RC_FAIL", 1)
    run.advance(40.0)
    assert "Radio failsafe" in run.texts()
    assert any(s.mode == "LAND" for s in run.history)
    assert not run.history[-1].armed and run.history[-1].height_m < 0.05


def test_rc_loss_while_rolling_stops(tmp_path):
    run = fly(tmp_path, "0,1500,1500,1000,1500,1550\n" + ARM + "8.0,,,1500,1500,\n")
    run.advance(25.0)
    assert run.history[-1].speed_mps > 2.5
    run.fw.params.set("SIM_RC_FAIL", 1)
    run.advance(60.0)
    assert run.history[-1].mode == "BRAKE"
    assert all(abs(s.speed_mps) < 0.05 for s in run.between(55.0, 60.0))
    assert run.history[-1].on_ground


@pytest.mark.parametrize("action,mode", [(1, "LAND"), (2, "BRAKE")])
def test_low_battery_takes_its_action(tmp_path, action, mode):
    params = {"BATT_LOW_VOLT": 12.3, "BATT_LOW_TIMER": 2, "BATT_FS_LOW_ACT": action}
    run = fly(tmp_path, "0,1500,1500,1000,1500,1300\n" + ARM + "7.0,,,1750,1500,\n10.0,,,1500,1500,\n",
              params=params)
    run.advance(40.0)
    assert any(t.startswith("Battery failsafe: low") for t in run.texts())
    assert any(s.mode == mode for s in run.history)
    assert run.fw.system_status == 5  # MAV_STATE_CRITICAL


def test_seed_changes_the_trajectory_and_only_the_seed(tmp_path):
    rows = "0,1500,1500,1000,1500,1550\n" + ARM + "8.0,,,1500,1500,\n"
    runs = []
    for i, seed in enumerate((1, 1, 2)):
        d = tmp_path / str(i)
        d.mkdir()
        run = fly(d, rows, seed=seed)
        run.advance(15.0)
        runs.append([(s.speed_mps, s.theta_deg, s.height_m) for s in run.history])
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


def test_prearm_checks_pass_within_three_seconds_and_refuse_before(tmp_path):
    run = fly(tmp_path, "0,1500,1500,1000,1500,1000\n")
    run.advance(0.5)
    ok, text = run.fw.arm()
    assert not ok and text.startswith("PreArm: ")
    assert text in run.texts()
    run.advance(3.0)
    assert run.fw.arming.prearm_failures() == []
    assert run.fw.arm() == (True, "Arming motors")


def test_land_is_not_armable_and_rolling_is(tmp_path):
    run = fly(tmp_path, "0,1500,1500,1000,1500,1400\n")
    run.advance(3.0)
    assert run.fw.mode.name == "LAND"
    assert run.fw.arm() == (False, "PreArm: Mode LAND not armable")
    run.fw.set_mode(40)
    assert run.fw.arm()[0]


def test_throttle_below_fs_thr_value_in_flight_lands(tmp_path):
    rows = "0,1500,1500,1000,1500,1300\n" + ARM + "7.0,,,1750,1500,\n10.0,,,1500,1500,\n14.0,,,950,1500,\n"
    run = fly(tmp_path, rows)
    run.advance(40.0)
    texts = run.texts()
    assert "Radio failsafe" in texts
    assert [s.mode for s in run.between(14.5, 40.0)][0] == "LAND"
    assert not run.history[-1].armed and run.history[-1].height_m < 0.05


def test_critical_battery_while_rolling_stops_then_disarms(tmp_path):
    params = {"BATT_CRT_MAH": 1343, "BATT_FS_CRT_ACT": 1}
    run = fly(tmp_path, "0,1500,1500,1000,1500,1550\n" + ARM + "8.0,,,1500,1500,\n", params=params)
    run.advance(60.0)
    texts = run.texts()
    assert any(t.startswith("Battery failsafe: critical") for t in texts)
    assert "Mode BRAKE" in texts
    assert "Disarming motors (battery failsafe, stopped)" in texts
    assert max(s.speed_mps for s in run.history) > 1.5, "stopped before it rolled"
    assert not run.history[-1].armed and abs(run.history[-1].speed_mps) < 0.05


def test_a_full_disk_stops_the_log_not_the_vehicle(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "LASTLOG.TXT").write_text("0\r\n")
    (logs / "00000001.BIN").symlink_to("/dev/full")  # every write: ENOSPC
    run = fly(tmp_path, "0,1500,1500,1000,1500,1550\n" + ARM + "8.0,,,1500,1500,\n")
    run.advance(25.0)
    stopped = [t for t in run.texts() if t.startswith("Logging stopped")]
    assert len(stopped) == 1 and "No space left" in stopped[0]
    assert run.history[-1].armed and run.history[-1].speed_mps > 2.5


def test_a_corrupt_parameter_store_is_kept_aside_and_defaults_used(tmp_path):
    store = tmp_path / "eeprom.parm"
    store.write_bytes(b"GRND_SPD_MAX 4\n\xff\xfe garbage \x00\n")
    run = fly(tmp_path, "0,1500,1500,1000,1500,1000\n")
    run.advance(1.0)
    assert run.fw.params.values["GRND_SPD_MAX"] == 6.0
    assert any("corrupt" in t for t in run.texts()), run.texts()
    kept = list(tmp_path.glob("eeprom.parm.corrupt-*"))
    assert len(kept) == 1 and kept[0].read_bytes().startswith(b"GRND_SPD_MAX 4")


def test_sched_debug_reports_load_and_the_log_has_pm(tmp_path):
    run = fly(tmp_path, "0,1500,1500,1000,1500,1000\n", params={"SCHED_DEBUG": 2})
    run.advance(12.0)
    assert any(t.startswith("Sched: load ") for t in run.texts())
    run.sim.close()
    log = DFReader_binary(str(tmp_path / "logs" / "00000001.BIN"))
    pms = []
    while (m := log.recv_match(type="PM")) is not None:
        pms.append(m)
    # Once a second: the loop rate and 100 loops (99 in the first second, which starts at 10 ms).
    assert len(pms) == 12 and pms[0].NL == 99 and all(m.LR == 100 and m.NL == 100 for m in pms[1:])
    assert all(m.Slip == 0 for m in pms)


def test_land_selected_while_rolling_stops_levels_and_disarms(tmp_path):
    rows = "0,1500,1500,1000,1500,1550\n" + ARM + "8.0,,,1500,1500,\n25.0,,,1500,1500,1400\n"
    run = fly(tmp_path, rows)
    run.advance(50.0)
    texts = run.texts()
    assert "Mode LAND: stopping and levelling first" in texts
    assert "LAND: stopped and level, flight control active" in texts
    assert "Disarming motors (landed)" in texts
    last = run.history[-1]
    assert not last.armed and last.on_ground and abs(last.theta_deg) < 3.0
    assert max(s.height_m for s in run.history) < 0.05, "LAND from the ground must not take off"


def test_brake_in_flight_levels_and_holds_altitude(tmp_path):
    rows = ("0,1500,1500,1000,1500,1300\n" + ARM + "7.0,,,1750,1500,\n10.0,,,1500,1500,\n"
            "12.0,1700,1300,1500,1500,1800\n")  # BRAKE with the sticks still pushed
    run = fly(tmp_path, rows)
    run.advance(30.0)
    braking = run.between(15.0, 30.0)
    assert all(s.mode == "BRAKE" and s.armed and not s.on_ground for s in braking)
    heights = [s.height_m for s in braking]
    assert max(heights) - min(heights) < 0.3
    assert max(abs(s.att_pitch_deg) for s in braking) < 3.0


def test_physics_rate_is_rounded_to_a_multiple_of_the_loop_rate_with_a_warning(tmp_path):
    run = fly(tmp_path, "0,1500,1500,1000,1500,1000\n", params={"SIM_RATE_HZ": 250})
    assert run.sim.substeps == 2 and run.sim.physics_dt_s == pytest.approx(1 / 200)
    assert "SIM_RATE_HZ 250 is not a multiple of SCHED_LOOP_RATE 100: physics at 200 Hz" in run.texts()
