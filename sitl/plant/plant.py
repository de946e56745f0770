"""The HyTAQ plant: propulsion -> mode dynamics -> switching -> battery -> state.

One call of :meth:`Plant.step` per physics step (``SIM_RATE_HZ``). Each mode
integrates in its own convention (:mod:`.aerial`, :mod:`.terrestrial`);
:meth:`Plant._publish_air` / :meth:`Plant._publish_ground` are the one place
that converts to :class:`PlantState` (NED from home, body FRD).

The ideal accelerometer sits at the body's centre of mass B; its specific
force is the change of B's velocity over the step minus gravity, so impacts
show as the spikes a real IMU sees.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .aerial import AerialDynamics
from .battery import Battery
from .model import PlantModel
from .state import PlantState
from .switching import liftoff, touchdown
from .terrestrial import TerrestrialDynamics

_MOTORS = (0, 1, 2, 3)  # motor indices, 1..4 on the airframe


class Plant:
    """The simulated vehicle and its world (surface and wind).

    Parameters
    ----------
    model : the plant model (:meth:`PlantModel.load`).
    crr : rolling-resistance coefficient of the ground.
    wind_speed_mps, wind_from_deg : steady wind, ``SIM_WIND_SPD`` /
        ``SIM_WIND_DIR`` semantics (the direction it blows from, degrees
        clockwise from north).

    ``state.thrust_n`` is the motors' lagged thrust itself (the lag's state),
    so a test may set it to start from given thrusts. The resets also
    refill the battery and zero the clock.
    """

    def __init__(self, model: PlantModel, crr: float = 0.015, wind_speed_mps: float = 0.0,
                 wind_from_deg: float = 0.0):
        self.model = model
        self.state = PlantState()
        self.air = AerialDynamics(model)
        self.ground = TerrestrialDynamics(model)
        self.battery = Battery(model.battery)
        prop = model.propulsion
        self._prop = prop
        self._pwm_min = float(prop.pwm_min_us)
        self._inv_pwm_range = 1.0 / (prop.pwm_max_us - prop.pwm_min_us)
        self._c_lin = (1.0 - prop.expo) * prop.max_thrust_n
        self._c_sq = prop.expo * prop.max_thrust_n
        self._arm = model.body.arm_length_m
        self._kq = prop.yaw_torque_coeff_m
        self._pa1, self._pa2, self._pa3 = prop.power_a1_w_per_n2, prop.power_a2_w_per_n, prop.power_a3_w
        self._dt = -1.0
        self._lag = 0.0
        self._g = model.gravity_mps2
        self._weight = model.total_mass_kg * model.gravity_mps2
        self._radius = model.cage.radius_m
        d = model.body.com_offset_m
        mass = model.total_mass_kg
        self._k_go = model.body.mass_kg * d / mass  # |O - G|
        self._k_gb = model.cage.mass_kg * d / mass  # |B - G|
        self._d = d
        self._vb_n = self._vb_e = self._vb_d = 0.0
        self.crr = crr
        self.wind_n = self.wind_e = 0.0
        self.set_wind(wind_speed_mps, wind_from_deg)
        self.on_ground = True
        self.reset_on_ground()

    # ----------------------------------------------------------------- world
    def set_surface(self, crr: float) -> None:
        """Set the ground's rolling-resistance coefficient C_rr."""
        self.crr = float(crr)

    def set_wind(self, speed_mps: float, from_deg: float) -> None:
        """Steady wind of ``speed_mps`` blowing from ``from_deg`` (clockwise from north)."""
        a = math.radians(from_deg)
        self.wind_n = -speed_mps * math.cos(a)
        self.wind_e = -speed_mps * math.sin(a)

    # ---------------------------------------------------------------- resets
    def _reset_common(self, thrust_n: tuple[float, float, float, float]) -> None:
        self.battery.reset()
        st = self.state
        st.time_s = 0.0
        st.thrust_n[:] = thrust_n
        st.consumed_mah = 0.0
        st.consumed_energy_j = 0.0
        self._unpublished_s = 0.0
        self._unpublished_j = 0.0

    def reset_on_ground(self, yaw_rad: float = 0.0) -> None:
        """At rest, level, on the ground at home, motors stopped, battery full (the boot state)."""
        self._set_ground(0.0, 0.0, yaw_rad)
        self._reset_common((0.0, 0.0, 0.0, 0.0))
        self._publish_ground(0.0)

    def reset_rolling(self, speed_mps: float, theta_rad: float, yaw_rad: float = 0.0) -> None:
        """Rolling steadily at ``speed_mps`` and pitch ``theta_rad`` on the current
        surface, with the motors already at the steady thrusts of eqs. 34-37
        (front pair f2, rear pair f1; in zero wind). Below the minimum speed
        of the pitch (f2 < 0) the front pair starts at zero thrust."""
        self._set_ground(speed_mps, theta_rad, yaw_rad)
        m = self.model
        rho, g = m.air_density_kgpm3, m.gravity_mps2
        u_d = 0.5 * rho * m.body.drag_coefficient * m.cage.frontal_area_m2 * speed_mps * abs(speed_mps)
        u_f = (u_d + self._weight * self.crr) / (math.sin(theta_rad) + self.crr * math.cos(theta_rad))
        u_th = m.body.mass_kg * g * m.body.com_offset_m * math.sin(theta_rad)
        rear = 0.5 * (u_f + u_th / self._arm)
        front = max(0.0, 0.5 * (u_f - u_th / self._arm))
        self._reset_common((0.5 * front, 0.5 * rear, 0.5 * front, 0.5 * rear))
        self._publish_ground(0.0)

    def reset_airborne(self, height_m: float, yaw_rad: float = 0.0) -> None:
        """Hovering still with the cage centre ``height_m`` above its resting
        height, motors at the hover thrust M g / 4 each."""
        self.on_ground = False
        air = self.air
        half = 0.5 * yaw_rad
        air.qw, air.qx, air.qy, air.qz = math.cos(half), 0.0, 0.0, math.sin(half)
        air.pn = air.pe = 0.0
        air.pd = -height_m + self._k_go
        air.vn = air.ve = air.vd = 0.0
        air.p = air.q = air.r = 0.0
        air.cage_spin_radps = 0.0
        air.cage_rel_rad = 0.0
        self._vb_n = self._vb_e = self._vb_d = 0.0
        hover = 0.25 * self._weight
        self._reset_common((hover, hover, hover, hover))
        self._publish_air(0.0)

    def _set_ground(self, speed_mps: float, theta_rad: float, yaw_rad: float) -> None:
        self.on_ground = True
        gr = self.ground
        gr.pn = gr.pe = 0.0
        gr.phi = theta_rad
        gr.phid = speed_mps / self._radius
        gr.th = theta_rad
        gr.thd = 0.0
        gr.psi = math.atan2(math.sin(yaw_rad), math.cos(yaw_rad))
        gr.psid = 0.0
        self._vb_n = speed_mps * math.cos(yaw_rad)
        self._vb_e = speed_mps * math.sin(yaw_rad)
        self._vb_d = 0.0

    # ------------------------------------------------------------------ step
    def step(self, pwm_us: Sequence[float], dt_s: float, publish: bool = True) -> PlantState:
        """Advance ``dt_s`` seconds with motor PWM commands (us, motors 1..4).

        Returns :attr:`state`, updated in place. With ``publish`` False only
        time and thrust are refreshed (for the sub-steps between two sensor
        readings); the next published step reports the specific force
        averaged since the last one, as an IMU's delta-velocity does, and
        draws the energy of all those steps from the battery.
        """
        st = self.state
        if dt_s != self._dt:
            self._dt = dt_s
            self._lag = self._prop.lag_factor(dt_s)
        lag = self._lag
        pmin, inv_range, c_lin, c_sq = self._pwm_min, self._inv_pwm_range, self._c_lin, self._c_sq
        thrust = st.thrust_n
        a1, a2, a3 = self._pa1, self._pa2, self._pa3
        # Per motor: commanded thrust, exact first-order lag, and eq. 26 power
        # while the ESC drives the motor (a stopped motor draws nothing).
        power = 0.0
        for i in _MOTORS:
            f = thrust[i]
            a = (pwm_us[i] - pmin) * inv_range
            if a > 0.0:
                cmd = c_lin + c_sq if a >= 1.0 else (c_lin + c_sq * a) * a
                f += (cmd - f) * lag
                power += (a1 * f + a2) * f + a3
            else:
                f -= f * lag  # towards 0 N
            thrust[i] = f
        f1, f2, f3, f4 = thrust
        total = f1 + f2 + f3 + f4
        arm = self._arm
        mx = arm * (f2 + f3 - f1 - f4)
        my = arm * (f1 + f3 - f2 - f4)
        mz = self._kq * (f1 + f2 - f3 - f4)

        if self.on_ground and self._weight - total * math.cos(self.ground.th) < 0.0:
            liftoff(self.ground, self.air, self.model)
            self.on_ground = False
        if self.on_ground:
            self.ground.step(dt_s, total, mx, my, mz, self.wind_n, self.wind_e, self.crr)
        else:
            air = self.air
            air.step(dt_s, total, mx, my, mz, self.wind_n, self.wind_e)
            # Cage centre at or below its resting height (pd of O >= 0).
            qw, qx, qy, qz = air.qw, air.qx, air.qy, air.qz
            k = self._k_go
            pd_o = air.pd - k * (1.0 - 2.0 * (qx * qx + qy * qy))
            if pd_o >= 0.0:
                vd_o = air.vd + 2.0 * k * (air.p * (qy * qz + qw * qx) - air.q * (qx * qz - qw * qy))
                if vd_o > 0.0:
                    touchdown(air, self.ground, self.model)
                    self.on_ground = True
                else:
                    # Rising or level but below the floor (e.g. just after a
                    # lift-off while the body swings): the floor holds it.
                    air.pd -= pd_o

        st.time_s += dt_s
        self._unpublished_s += dt_s
        self._unpublished_j += power * dt_s
        if publish:
            # The battery delivers the energy of the steps since the last publish.
            bat = self.battery
            bat.draw(self._unpublished_j / self._unpublished_s, self._unpublished_s)
            self._unpublished_j = 0.0
            st.battery_voltage_v = bat.voltage_v
            st.battery_current_a = bat.current_a
            st.electrical_power_w = bat.power_w
            st.consumed_mah = bat.consumed_mah
            st.consumed_energy_j = bat.consumed_energy_j
            if self.on_ground:
                self._publish_ground(self._unpublished_s)
            else:
                self._publish_air(self._unpublished_s)
            self._unpublished_s = 0.0
        return st

    # ------------------------------------------------------- state publishing
    def _specific_force(self, vbn: float, vbe: float, vbd: float, dt_s: float) -> tuple[float, float, float]:
        """NED specific force at B over the last step: dv_B/dt - g."""
        if dt_s > 0.0:
            inv = 1.0 / dt_s
            fn = (vbn - self._vb_n) * inv
            fe = (vbe - self._vb_e) * inv
            fd = (vbd - self._vb_d) * inv - self._g
        else:
            fn, fe, fd = 0.0, 0.0, -self._g
        self._vb_n, self._vb_e, self._vb_d = vbn, vbe, vbd
        return fn, fe, fd

    def _publish_air(self, dt_s: float) -> None:
        st = self.state
        air = self.air
        qw, qx, qy, qz = air.qw, air.qx, air.qy, air.qz
        p, q, r = air.p, air.q, air.r
        r11 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r12 = 2.0 * (qx * qy - qw * qz)
        r13 = 2.0 * (qx * qz + qw * qy)
        r21 = 2.0 * (qx * qy + qw * qz)
        r22 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r23 = 2.0 * (qy * qz - qw * qx)
        r31 = 2.0 * (qx * qz - qw * qy)
        r32 = 2.0 * (qy * qz + qw * qx)
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        k = self._k_go
        st.pn_m = air.pn - k * r13
        st.pe_m = air.pe - k * r23
        st.pd_m = air.pd - k * r33
        # v_O = v_G + R (omega x (0, 0, -k)),  v_B = v_G + R (omega x (0, 0, kb)).
        ox, oy = -k * q, k * p
        st.vn_mps = air.vn + r11 * ox + r12 * oy
        st.ve_mps = air.ve + r21 * ox + r22 * oy
        st.vd_mps = air.vd + r31 * ox + r32 * oy
        kb = self._k_gb
        bx, by = kb * q, -kb * p
        fn, fe, fd = self._specific_force(air.vn + r11 * bx + r12 * by, air.ve + r21 * bx + r22 * by,
                                          air.vd + r31 * bx + r32 * by, dt_s)
        st.ax_mps2 = r11 * fn + r21 * fe + r31 * fd
        st.ay_mps2 = r12 * fn + r22 * fe + r32 * fd
        st.az_mps2 = r13 * fn + r23 * fe + r33 * fd
        st.qw, st.qx, st.qy, st.qz = qw, qx, qy, qz
        st.roll_rad = math.atan2(2.0 * (qw * qx + qy * qz), r33)
        sp = -r31
        st.pitch_rad = math.asin(1.0 if sp > 1.0 else (-1.0 if sp < -1.0 else sp))
        st.yaw_rad = math.atan2(r21, r11)
        st.p_radps, st.q_radps, st.r_radps = p, q, r
        st.cage_rel_angle_rad = air.cage_rel_rad
        st.ground_speed_mps = 0.0
        st.on_ground = False
        st.normal_force_n = 0.0

    def _publish_ground(self, dt_s: float) -> None:
        st = self.state
        gr = self.ground
        th, psi, thd, psid = gr.th, gr.psi, gr.thd, gr.psid
        sth, cth = math.sin(th), math.cos(th)
        spsi, cpsi = math.sin(psi), math.cos(psi)
        v = self._radius * gr.phid
        st.pn_m, st.pe_m, st.pd_m = gr.pn, gr.pe, 0.0
        vn, ve = v * cpsi, v * spsi
        st.vn_mps, st.ve_mps, st.vd_mps = vn, ve, 0.0
        # B = O + d z_body, z_body = (-cos psi sin th, -sin psi sin th, cos th).
        d = self._d
        fn, fe, fd = self._specific_force(vn + d * (spsi * sth * psid - cpsi * cth * thd),
                                          ve + d * (-cpsi * sth * psid - spsi * cth * thd),
                                          -d * sth * thd, dt_s)
        # Body axes in NED: x = (cpsi cth, spsi cth, sth), y = (-spsi, cpsi, 0), z as above.
        st.ax_mps2 = cth * (cpsi * fn + spsi * fe) + sth * fd
        st.ay_mps2 = -spsi * fn + cpsi * fe
        st.az_mps2 = -sth * (cpsi * fn + spsi * fe) + cth * fd
        ch, sh = math.cos(0.5 * psi), math.sin(0.5 * psi)
        cp, sp = math.cos(0.5 * th), -math.sin(0.5 * th)
        st.qw, st.qx, st.qy, st.qz = ch * cp, -sh * sp, ch * sp, sh * cp
        st.roll_rad = 0.0
        st.pitch_rad = -th
        st.yaw_rad = psi
        st.p_radps = psid * sth
        st.q_radps = -thd
        st.r_radps = psid * cth
        st.cage_rel_angle_rad = gr.phi - th
        st.ground_speed_mps = v
        st.on_ground = True
        normal = self._weight - (st.thrust_n[0] + st.thrust_n[1] + st.thrust_n[2] + st.thrust_n[3]) * cth
        st.normal_force_n = normal if normal > 0.0 else 0.0
