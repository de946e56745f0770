"""Property tests: arbitrary motor command sequences keep the plant finite,
above the floor, and its state consistent."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sitl.plant import Plant, PlantModel, PlantState

MODEL = PlantModel.load()
FLOAT_FIELDS = [name for name in PlantState.__slots__ if name not in ("on_ground", "thrust_n")]

pwm = st.floats(min_value=900.0, max_value=2100.0, allow_nan=False)
segment = st.tuples(st.tuples(pwm, pwm, pwm, pwm), st.integers(min_value=1, max_value=60))
start = st.sampled_from(["rest", "rolling", "airborne"])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(start=start, segments=st.lists(segment, min_size=1, max_size=10),
       crr=st.sampled_from([0.0, 0.015, 0.09, 0.3]),
       wind=st.tuples(st.floats(0.0, 12.0), st.floats(0.0, 360.0)),
       dt=st.sampled_from([1.0 / 400.0, 1.0 / 100.0]))
def test_arbitrary_commands_keep_the_state_finite_and_above_the_floor(start, segments, crr, wind, dt):
    plant = Plant(MODEL, crr=crr, wind_speed_mps=wind[0], wind_from_deg=wind[1])
    if start == "rolling":
        plant.reset_rolling(3.0, math.radians(80.0), yaw_rad=1.0)
    elif start == "airborne":
        plant.reset_airborne(1.0)
    for cmd, n in segments:
        for _ in range(n):
            s = plant.step(cmd, dt)
            for name in FLOAT_FIELDS:
                assert math.isfinite(getattr(s, name)), name
            assert all(0.0 <= f <= MODEL.propulsion.max_thrust_n + 1e-9 for f in s.thrust_n)
            assert s.pd_m <= 1e-9
            assert abs(s.qw ** 2 + s.qx ** 2 + s.qy ** 2 + s.qz ** 2 - 1.0) < 1e-9
            if s.on_ground:
                assert s.roll_rad == 0.0 and s.vd_mps == 0.0 and s.normal_force_n >= 0.0
            assert s.battery_voltage_v > 0.0 and s.consumed_mah >= 0.0
