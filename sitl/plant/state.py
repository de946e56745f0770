"""The plant's state as the rest of the simulator sees it.

Frames (converted once, here at the plant boundary): world NED relative to
the home point, body FRD of the quadrotor (the cage is hinged on body y).
Position is that of the cage centre O; PD is 0 when the cage rests on the
ground at home, so the cage centre's height above the ground is R - PD.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(slots=True)
class PlantState:
    """Everything the sensors, the logger and the tests read from the plant.

    The plant updates one instance in place every step (no per-step
    allocation); copy it with :meth:`snapshot` to keep a sample.
    """

    time_s: float = 0.0
    # Cage centre, NED from home (m) and its velocity (m/s).
    pn_m: float = 0.0
    pe_m: float = 0.0
    pd_m: float = 0.0
    vn_mps: float = 0.0
    ve_mps: float = 0.0
    vd_mps: float = 0.0
    # Body attitude, quaternion body FRD -> NED (w, x, y, z).
    qw: float = 1.0
    qx: float = 0.0
    qy: float = 0.0
    qz: float = 0.0
    # Aviation Euler angles of the body (rad): pitch = -theta of the paper.
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    # Body angular rate, FRD (rad/s): what an ideal gyro reads.
    p_radps: float = 0.0
    q_radps: float = 0.0
    r_radps: float = 0.0
    # Specific force, FRD (m/s^2): what an ideal accelerometer reads.
    ax_mps2: float = 0.0
    ay_mps2: float = 0.0
    az_mps2: float = -9.81
    # Cage rotation relative to the body about body y, in the paper's
    # rolling sense (positive rolls the vehicle forward) (rad).
    cage_rel_angle_rad: float = 0.0
    # Forward rolling speed R*phi_dot on the ground, 0 in the air (m/s).
    ground_speed_mps: float = 0.0
    on_ground: bool = True
    normal_force_n: float = 0.0
    # Propulsion: actual thrust of motors 1..4 (N), ArduCopter order.
    thrust_n: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    # Battery and power.
    battery_voltage_v: float = 12.6
    battery_current_a: float = 0.0
    electrical_power_w: float = 0.0
    consumed_mah: float = 0.0
    consumed_energy_j: float = 0.0

    def snapshot(self) -> PlantState:
        """An independent copy (the thrust list included)."""
        copy = PlantState(**{name: getattr(self, name) for name in self.__slots__})
        copy.thrust_n = list(self.thrust_n)
        return copy

    @property
    def theta_rad(self) -> float:
        """The paper's pitch theta: 0 level, +pi/2 rotor plane vertical."""
        return -self.pitch_rad
