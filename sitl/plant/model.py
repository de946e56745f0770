"""The plant model file (``params/hytaq_model.json``) as frozen dataclasses.

Every physical value of the plant comes from this file (MODEL.md section 7
defaults); the code holds none. Units are in the key names.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from sitl.resources import PARAMS, data_path

from .battery import BatteryModel
from .propulsion import Propulsion

DEFAULT_MODEL_PATH = data_path(PARAMS, "hytaq_model.json")


@dataclass(frozen=True, slots=True)
class BodyModel:
    """The quadrotor body B.

    ``inertia_kgm2`` is (I1B, I2B, I3B) about B on body x, y, z;
    ``arm_length_m`` is L, the distance of each motor from both body axes;
    ``com_offset_m`` is d, B's distance from the cage centre O along body z.
    ``frontal_area_m2`` / ``top_area_m2`` are a_f / a_t of eq. 4.
    """

    mass_kg: float
    inertia_kgm2: tuple[float, float, float]
    arm_length_m: float
    com_offset_m: float
    frontal_area_m2: float
    top_area_m2: float
    drag_coefficient: float


@dataclass(frozen=True, slots=True)
class CageModel:
    """The cage C: a cylinder of radius R and width w on body y.

    ``inertia_kgm2`` is (I1C, I2C, I3C) about O, I2C on the cage axis;
    ``turn_friction_coeff`` is mu of eq. 12.
    """

    mass_kg: float
    radius_m: float
    width_m: float
    inertia_kgm2: tuple[float, float, float]
    turn_friction_coeff: float

    @property
    def frontal_area_m2(self) -> float:
        """A_T = 2 R w, the cage taken as a solid cylinder (paper, after eq. 21)."""
        return 2.0 * self.radius_m * self.width_m


@dataclass(frozen=True, slots=True)
class BladeFlapping:
    """Eqs. 5-6: flapping angle beta = gain * in-plane airspeed (rad)."""

    enabled: bool
    flap_gain_rad_per_mps: float
    blade_stiffness_nm_per_rad: float
    rotor_height_m: float


@dataclass(frozen=True, slots=True)
class ThrustRatio:
    """Eqs. 7-9: momentum-theory thrust change in translational flight."""

    enabled: bool
    rotor_radius_m: float


@dataclass(frozen=True, slots=True)
class PlantModel:
    """Every physical value of the plant (see ``params/hytaq_model.json``).

    ``max_body_rate_dps`` is not physics: like ArduPilot's SITL the plant
    limits the body rates to the gyro range (2000 deg/s), far beyond any
    controlled motion, so that arbitrary commands stay resolvable.
    """

    gravity_mps2: float
    air_density_kgpm3: float
    max_body_rate_dps: float
    body: BodyModel
    cage: CageModel
    propulsion: Propulsion
    battery: BatteryModel
    blade_flapping: BladeFlapping
    thrust_ratio: ThrustRatio
    surfaces_crr: Mapping[str, float]
    source: str = ""

    @property
    def total_mass_kg(self) -> float:
        """M = m_B + m_C (eq. 11): what flies and what rolls."""
        return self.body.mass_kg + self.cage.mass_kg

    def crr_for(self, surface: str | float) -> float:
        """C_rr of a surface given by name (``linoleum``, ``carpet``, ``turf``)
        or as a number; ``ValueError`` otherwise."""
        if isinstance(surface, str) and surface in self.surfaces_crr:
            return self.surfaces_crr[surface]
        try:
            crr = float(surface)
        except ValueError:
            names = ", ".join(self.surfaces_crr)
            raise ValueError(f"unknown surface {surface!r} (one of {names} or a number)") from None
        if not 0.0 <= crr < 1.0:
            raise ValueError(f"rolling-resistance coefficient {crr} outside 0..1")
        return crr

    @classmethod
    def load(cls, path: str | Path | None = None) -> PlantModel:
        """Read a model file (default ``params/hytaq_model.json``).

        Raises ``ValueError`` naming the file for a missing or unknown key.
        """
        path = Path(path) if path is not None else DEFAULT_MODEL_PATH
        data = json.loads(path.read_text(encoding="utf-8"))
        try:
            return cls._from_dict(data, str(path))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{path}: bad plant model file: {exc!r}") from exc

    @classmethod
    def _from_dict(cls, d: dict, source: str) -> PlantModel:
        def section(name: str) -> dict:
            return {k: v for k, v in d[name].items() if k != "comment"}

        def inertia(values: dict) -> tuple[float, float, float]:
            return (float(values["I1"]), float(values["I2"]), float(values["I3"]))

        body = section("body")
        body["inertia_kgm2"] = inertia(body["inertia_kgm2"])
        cage = section("cage")
        cage["inertia_kgm2"] = inertia(cage["inertia_kgm2"])
        prop = section("propulsion")
        batt = section("battery")
        batt["soc"] = tuple(float(x) for x in batt["soc"])
        batt["cell_ocv_v"] = tuple(float(x) for x in batt.pop("cell_ocv_v"))
        if len(batt["soc"]) != len(batt["cell_ocv_v"]) or list(batt["soc"]) != sorted(batt["soc"]):
            raise ValueError(f"{source}: battery soc must increase and match cell_ocv_v")
        prop["expo"] = prop.pop("thrust_expo")
        surfaces = {k: float(v) for k, v in section("surfaces_crr").items()}
        return cls(
            gravity_mps2=float(d["gravity_mps2"]),
            air_density_kgpm3=float(d["air_density_kgpm3"]),
            max_body_rate_dps=float(d["max_body_rate_dps"]),
            body=BodyModel(**body),
            cage=CageModel(**cage),
            propulsion=Propulsion(**prop),
            battery=BatteryModel(**batt),
            blade_flapping=BladeFlapping(**section("blade_flapping")),
            thrust_ratio=ThrustRatio(**section("thrust_ratio")),
            surfaces_crr=MappingProxyType(surfaces),
            source=source,
        )
