"""Trains: ordered vehicles with axle positions, built-in trains and TOML train files.

A train is a tuple of vehicles placed back to back, front first. Axle
positions are measured backward from the front of the train [m]; each
vehicle's own axle positions are measured from that vehicle's front.

Built-in trains
---------------
``railjet``
    A *Railjet-like* train of eight 10-DOF vehicles: the paper's
    Railjet parameters are not public, so geometry and masses are public Railjet
    data and the suspension is taken from published 2-D models (Iwnicki 1998;
    Zhai et al. 2009).
``hslm-a1`` ... ``hslm-a10``
    The EN 1991-2 Annex E high-speed load models (moving forces).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .errors import InputError, _suggest, format_validation_error, model_keys
from .vehicles import MovingForce, RailVehicle, SprungMass, Vehicle, VehicleMatrices

__all__ = ["Train", "builtin_trains", "get_train", "load_train", "train_from_dict", "hslm_a"]

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    name: str = ""
    count: Annotated[int, Field(ge=1)] = 1
    length: PositiveFloat


class MovingForceSpec(_Spec):
    """``kind = "moving-force"``: lengths [m], loads [N]."""

    kind: Literal["moving-force"]
    axles: list[NonNegFloat] = Field(min_length=1)
    loads: list[NonNegFloat] = Field(min_length=1)

    @model_validator(mode="after")
    def _same_length(self) -> MovingForceSpec:
        if len(self.axles) != len(self.loads):
            raise ValueError("axles and loads must have the same number of entries")
        if max(self.axles) > self.length:
            raise ValueError("an axle lies behind the vehicle's rear end")
        return self

    def build(self) -> MovingForce:
        return MovingForce(self.length, tuple(self.axles), tuple(self.loads))


class SprungMassSpec(_Spec):
    """``kind = "sprung-mass"``: mass [kg], stiffness [N/m], damping [N s/m]."""

    kind: Literal["sprung-mass"]
    axles: list[NonNegFloat] = Field(min_length=1, max_length=1)
    mass: PositiveFloat
    stiffness: PositiveFloat
    damping: NonNegFloat = 0.0
    wheel_mass: NonNegFloat = 0.0

    def build(self) -> SprungMass:
        return SprungMass(self.length, self.axles[0], self.mass, self.stiffness, self.damping,
                          self.wheel_mass)


class RailVehicleSpec(_Spec):
    """``kind = "rail-vehicle"``: the 10-DOF vehicle, SI units."""

    kind: Literal["rail-vehicle"]
    front_overhang: NonNegFloat
    pivot_distance: PositiveFloat
    wheelbase: PositiveFloat
    body_mass: PositiveFloat
    body_pitch_inertia: PositiveFloat
    bogie_mass: PositiveFloat
    bogie_pitch_inertia: PositiveFloat
    wheelset_mass: NonNegFloat
    primary_stiffness: PositiveFloat
    primary_damping: NonNegFloat
    secondary_stiffness: PositiveFloat
    secondary_damping: NonNegFloat

    @model_validator(mode="after")
    def _geometry(self) -> RailVehicleSpec:
        if self.front_overhang + self.pivot_distance + self.wheelbase > self.length + 1e-9:
            raise ValueError("front_overhang + pivot_distance + wheelbase exceeds length")
        if self.wheelbase >= self.pivot_distance:
            raise ValueError("wheelbase must be shorter than pivot_distance")
        return self

    def build(self) -> RailVehicle:
        data = self.model_dump(exclude={"name", "count", "kind"})
        return RailVehicle(**data)


VehicleSpec = Annotated[MovingForceSpec | SprungMassSpec | RailVehicleSpec,
                        Field(discriminator="kind")]


class TrainSpec(BaseModel):
    """A train file: ``name`` and ``[[vehicles]]`` tables, front first."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    name: str
    description: str = ""
    vehicles: list[VehicleSpec] = Field(min_length=1)


@dataclass(frozen=True)
class Train:
    """An ordered list of vehicles, front first, placed back to back.

    Parameters
    ----------
    name : str
    vehicles : tuple of vehicles
    names : tuple of str
        A label per vehicle (e.g. "power car").
    description : str
    """

    name: str
    vehicles: tuple[Vehicle, ...]
    names: tuple[str, ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        if not self.vehicles:
            raise ValueError("a train needs at least one vehicle")

    @property
    def vehicle_fronts(self) -> np.ndarray:
        """Distance of each vehicle's front behind the train front [m]."""
        lengths = np.array([v.length for v in self.vehicles])
        return np.concatenate([[0.0], np.cumsum(lengths)[:-1]])

    @property
    def length(self) -> float:
        """Length over buffers [m]."""
        return float(sum(v.length for v in self.vehicles))

    @property
    def axle_positions(self) -> np.ndarray:
        """All axle positions behind the train front [m], front to rear."""
        return np.concatenate([f + np.asarray(v.axles, float)
                               for f, v in zip(self.vehicle_fronts, self.vehicles, strict=True)])

    def matrices(self) -> list[VehicleMatrices]:
        return [v.matrices() for v in self.vehicles]

    @property
    def axle_loads(self) -> np.ndarray:
        """Static axle loads [N], front to rear."""
        return np.concatenate([m.static_loads for m in self.matrices()])

    def as_moving_forces(self) -> Train:
        """The same train with every vehicle replaced by its static axle loads."""
        vehicles = tuple(
            MovingForce(v.length, tuple(float(a) for a in m.axles),
                        tuple(float(s) for s in m.static_loads))
            for v, m in zip(self.vehicles, self.matrices(), strict=True))
        return Train(self.name, vehicles, self.names, self.description)


def train_from_dict(data: dict, source: str = "train") -> Train:
    """Build a train from a parsed train file (see the README for the format)."""
    try:
        spec = TrainSpec.model_validate(data)
    except ValidationError as exc:
        keys = model_keys(TrainSpec, MovingForceSpec, SprungMassSpec, RailVehicleSpec)
        raise InputError(format_validation_error(exc, keys), source) from None
    vehicles: list[Vehicle] = []
    names: list[str] = []
    for v in spec.vehicles:
        built = v.build()
        for _ in range(v.count):
            vehicles.append(built)
            names.append(v.name or v.kind)
    return Train(spec.name, tuple(vehicles), tuple(names), spec.description)


def load_train(path: str | Path) -> Train:
    """Read a train TOML file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError("train file not found", path) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"malformed TOML: {exc}", path) from None
    return train_from_dict(data, str(path))


def hslm_a(number: int) -> Train:
    """HSLM-A train ``number`` (1..10) of EN 1991-2 Annex E as moving forces.

    Geometry of the front half (the rear half mirrors it): power car axles at
    0, 3, 14 and 17 m; the end coach's conventional bogie (axle spacing 3 m)
    starts 3.525 m behind the last power-car axle; the N + 1 articulated bogies
    (axle spacing d) are centred at ``18.7625 + D (k + 1)`` m, k = 0..N. This
    reproduces EN 1991-2 Annex E (Figure E.2): HSLM-A1 has 50 axles, the last 397.525 m behind
    the first.
    """
    table = tomllib.loads(resources.files("railbridge.data").joinpath("hslm.toml").read_text())
    key = f"hslm-a{number}"
    if key not in table:
        raise InputError(f"train: unknown HSLM-A train '{key}'")
    row = table[key]
    n, big_d, d, p = int(row["N"]), float(row["D"]), float(row["d"]), float(row["P"]) * 1e3
    front = [0.0, 3.0, 14.0, 17.0, 20.525, 23.525]
    centres = 18.7625 + big_d * (np.arange(n + 1) + 1)
    half_len = centres[0] + n * big_d / 2
    artic = np.sort(np.concatenate([centres - d / 2, centres + d / 2]))
    first_half = np.array(front)
    rear = 2 * half_len - first_half[::-1]
    axles = np.concatenate([first_half, artic, rear])
    # Give the single moving-force "vehicle" 3 m of overhang at each end.
    axles = axles + 3.0
    vehicle = MovingForce(float(axles[-1] + 3.0), tuple(axles.tolist()), (p,) * len(axles))
    return Train(key, (vehicle,), (key,), f"EN 1991-2 {key.upper()} (moving forces)")


def builtin_trains() -> dict[str, str]:
    """Names and descriptions of the built-in trains."""
    out = {"railjet": "Railjet-like high-speed train (power car, 6 coaches, driving trailer)"}
    for i in range(1, 11):
        out[f"hslm-a{i}"] = f"EN 1991-2 HSLM-A{i} (moving forces)"
    return out


def get_train(name: str) -> Train:
    """A built-in train by name (case-insensitive)."""
    key = name.strip().lower()
    if key.startswith("hslm-a") and key[6:].isdigit():
        return hslm_a(int(key[6:]))
    files = resources.files("railbridge.data").joinpath("trains")
    path = files.joinpath(f"{key}.toml")
    if not path.is_file():
        raise InputError(f"train.name: unknown train '{name}'{_suggest(key, builtin_trains())}; "
                         f"built in: {', '.join(builtin_trains())}")
    return train_from_dict(tomllib.loads(path.read_text()), f"built-in train {key}")
