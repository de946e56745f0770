"""A test written the way a project using the emulator in CI writes one."""

import pytest

from sitl.vehicle_handle import CommandFailed


def test_take_off_hold_then_roll(hytaq_vehicle):
    v = hytaq_vehicle                      # hytaq-sitl at --speedup 10 on a free port
    v.wait_ready_to_arm()
    v.change_mode("ALT_HOLD")
    v.arm()
    v.set_rc(3, 1800)                      # throttle above mid-stick: climb
    v.wait_altitude(2.0, 20.0, timeout_s=15)
    v.set_rc(3, 1500)                      # mid-stick: hold the altitude
    v.wait_altitude(1.5, 20.0, timeout_s=5, hold_s=3)
    v.change_mode("ROLLING")               # lands first, then rolls
    v.wait_statustext("on the ground, rolling", timeout_s=20)
    v.wait_groundspeed(2.7, 3.3, timeout_s=30, hold_s=2)   # ch3 1500 = 3 m/s
    v.wait_pitch(-95, -80, timeout_s=10)   # rotor plane vertical (GRND_PITCH 90)
    with pytest.raises(CommandFailed):
        v.change_mode("AUTO")              # not a mode of this vehicle
