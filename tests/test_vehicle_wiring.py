"""The vehicle's wiring: one motor-output step, modes' capabilities, reboot-only parameters, ERR and EV."""

from __future__ import annotations

from closed_loop import ARM, fly
from pymavlink.DFReader import DFReader_binary

from hytaq_fw.arming import ArmingMethod
from hytaq_fw.log_structures import ErrorCode, ErrorSubsystem, LogEvent
from hytaq_fw.modes import ALL_MODES, MODE_NAMES, ModeNumber
from hytaq_fw.motors import OutputKind
from hytaq_fw.transition import Domain


def test_the_mode_writes_a_command_and_only_motors_output_writes_the_hal(tmp_path):
    run = fly(tmp_path, "0,1500,1500,1000,1500,1300\n" + ARM + "7.0,,,1750,1500,\n")
    run.advance(9.0)
    fw = run.fw
    assert fw.motor_cmd.kind is OutputKind.BODY and fw.motor_cmd.thrust_n > 0.0
    before = list(fw.hal.motors.pwm_us)
    fw.mode.run(fw.dt_s)  # a mode step alone sets the command ...
    fw.motor_cmd.thrust_n = 0.0
    assert fw.hal.motors.pwm_us == before  # ... and leaves the outputs alone
    fw._motors_output()
    assert fw.hal.motors.pwm_us != before


def test_disarming_stops_the_motors_at_once(tmp_path):
    run = fly(tmp_path, "0,1500,1500,1000,1500,1550\n" + ARM + "8.0,,,1500,1500,\n")
    run.advance(12.0)
    fw = run.fw
    assert fw.motor_cmd.kind is OutputKind.PAIRS and max(fw.hal.motors.pwm_us) > 1000
    assert fw.disarm(force=True)[0]
    assert fw.hal.motors.pwm_us == [1000] * 4 and fw.motor_cmd.kind is OutputKind.OFF


def test_modes_say_what_they_can_do():
    by_number = {cls.number: cls for cls in ALL_MODES}
    assert MODE_NAMES == {0: "STABILIZE", 2: "ALT_HOLD", 9: "LAND", 17: "BRAKE", 40: "ROLLING"}
    assert by_number[ModeNumber.ROLLING].domain is Domain.GROUND
    assert by_number[ModeNumber.BRAKE].domain is Domain.BOTH
    assert by_number[ModeNumber.STABILIZE].domain is Domain.FLIGHT

    class Host:  # what the capability queries need: nothing
        pass

    modes = {n: cls(Host()) for n, cls in by_number.items()}  # type: ignore[arg-type]
    assert [n for n, m in modes.items() if m.has_manual_throttle()] == [ModeNumber.STABILIZE]
    assert [n for n, m in modes.items() if not m.allows_arming(ArmingMethod.RUDDER)] == [ModeNumber.LAND]
    assert sorted(n for n, m in modes.items() if m.is_landing()) == [ModeNumber.LAND, ModeNumber.ROLLING]
    assert not any(m.requires_position() for m in modes.values())


def test_reboot_only_parameters_say_so(tmp_path):
    run = fly(tmp_path, "0,1500,1500,1000,1500,1000\n")
    run.advance(1.0)
    fw = run.fw
    fw.params.set("SCHED_LOOP_RATE", 200)
    fw.params.set("SIM_RATE_HZ", 800)
    fw.params.set("ANGLE_MAX", 2500)
    texts = run.texts()
    assert "SCHED_LOOP_RATE takes effect after a reboot" in texts
    assert "SIM_RATE_HZ takes effect after a reboot" in texts
    assert not any(t.startswith("ANGLE_MAX") for t in texts)
    assert [d.name for d in map(fw.params.definition, fw.params.names) if d.reboot_required] == \
        ["SCHED_LOOP_RATE", "SIM_RATE_HZ"]


def test_failsafes_log_err_and_arming_logs_ev(tmp_path):
    rows = ("0,1500,1500,1000,1500,1300\n" + ARM + "7.0,,,1750,1500,\n10.0,,,1500,1500,\n14.0,,,950,1500,\n"
            "35.0,,,1000,,\n")  # the receiver's throttle below FS_THR_VALUE, then back
    run = fly(tmp_path, rows)
    run.advance(40.0)
    assert "Radio failsafe cleared" in run.texts()
    run.sim.close()
    log = DFReader_binary(str(tmp_path / "logs" / "00000001.BIN"))
    errs, events = [], []
    while (m := log.recv_match(type=["ERR", "EV"])) is not None:
        if m.get_type() == "ERR":
            errs.append((m.Subsys, m.ECode))
        else:
            events.append(m.Id)
    assert errs == [(ErrorSubsystem.FAILSAFE_RADIO, ErrorCode.FAILSAFE_OCCURRED),
                    (ErrorSubsystem.FAILSAFE_RADIO, ErrorCode.FAILSAFE_RESOLVED)]
    assert events == [LogEvent.ARMED, LogEvent.NOT_LANDED, LogEvent.LAND_COMPLETE, LogEvent.DISARMED]


def test_a_mode_that_needs_a_position_is_refused_without_a_fix(tmp_path, monkeypatch):
    run = fly(tmp_path, "0,1500,1500,1000,1500,1000\n")
    run.advance(1.0)
    fw = run.fw
    brake = fw._modes[ModeNumber.BRAKE]
    monkeypatch.setattr(brake, "requires_position", lambda: True)
    fw.hal.gps.fix_type = 0
    assert fw.set_mode(ModeNumber.BRAKE) == (False, "Mode BRAKE requires position")
    assert fw.mode.name == "STABILIZE"
    fw.hal.gps.fix_type = 3
    assert fw.set_mode(ModeNumber.BRAKE)[0] and fw.mode is brake
