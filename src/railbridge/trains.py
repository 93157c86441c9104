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
    The EN 1991-2 §6.4.6.1.1 high-speed load models HSLM-A (moving forces).

Train files
-----------
:func:`load_train` reads a UTF-8 TOML file of at most :data:`MAX_FILE_BYTES`
bytes; anything wrong with it is an :class:`~railbridge.errors.InputError`, one
line naming the file. Every axle must lie on its own vehicle, within
``[0, length]`` behind the vehicle's front (for a ``rail-vehicle`` the axles
follow from ``front_overhang``, ``pivot_distance`` and ``wheelbase``); the axles
of a ``moving-force`` vehicle may be listed in any order and are sorted front to
rear with their loads. A train has at most :data:`MAX_VEHICLES` vehicles,
:data:`MAX_AXLES` axles and :data:`MAX_TRAIN_LENGTH` metres, checked on the counts
before the vehicles are expanded; each vehicle key has a physical range (see
``Mass``, ``Stiffness``, ... below) and no vehicle may have a natural frequency
above :data:`MAX_VEHICLE_FREQUENCY`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic.fields import FieldInfo
from pydantic_core import PydanticCustomError

from .errors import InputError, NumbersOnly, Unit, _suggest, format_validation_error, model_keys
from .tomlfile import MAX_FILE_BYTES, read_toml
from .vehicles import (
    AXLE_TOLERANCE,
    MovingForce,
    RailVehicle,
    SprungMass,
    Vehicle,
    VehicleMatrices,
    natural_frequencies,
)

__all__ = [
    "MAX_AXLES",
    "MAX_FILE_BYTES",
    "MAX_TRAIN_LENGTH",
    "MAX_VEHICLES",
    "MAX_VEHICLE_FREQUENCY",
    "Train",
    "builtin_trains",
    "get_train",
    "load_train",
    "train_from_dict",
    "hslm_a",
]

# Limits of a train file. Each is checked on the file's numbers, before any vehicle
# is expanded, so an absurd input fails at once instead of exhausting memory or
# running for hours in the solver.

#: Most vehicles in one train (the ``count`` of all ``[[vehicles]]`` summed). The
#: longest trains ever run, heavy-haul ore trains, had about 700 vehicles; European
#: freight trains are normally limited to 740 m (about 40 vehicles).
MAX_VEHICLES = 1000
#: Most axles in one train: the longest ore trains had under 3000.
MAX_AXLES = 5000
#: Longest train [m]: the record heavy-haul train was 7.35 km long.
MAX_TRAIN_LENGTH = 10_000.0
#: Highest natural frequency [Hz] of a vehicle standing on a rigid rail. Railway
#: vehicles stay below a few tens of Hz (the built-in Railjet: 11 Hz, bogie pitch); the
#: automatic time step resolves the fastest vehicle mode, so a vehicle at 1 kHz
#: already needs ~1e5 steps for a few seconds of run, and beyond that the run cost
#: grows without bound (a stiffness of 1e300 N/m would never finish).
MAX_VEHICLE_FREQUENCY = 1000.0
#: Smallest non-zero axle position or front overhang [m]: a micrometre, below any
#: survey accuracy; a smaller non-zero value is rounding noise or a denormal.
MIN_POSITION = 1e-6


def _range(lo: float, hi: float) -> FieldInfo:
    """The constraint of a finite float in ``[lo, hi]``."""
    return Field(ge=lo, le=hi, allow_inf_nan=False)


def _zero_or_range(lo: float, hi: float) -> AfterValidator:
    """The constraint of a float that is exactly 0 (a meaningful "none", e.g. no damping)
    or in ``[lo, hi]``."""

    def check(value: float) -> float:
        if value != 0 and not lo <= value <= hi:
            raise _spec_error(f"Input should be 0 or between {lo:g} and {hi:g}")
        return value

    return AfterValidator(check)


_FINITE = Field(allow_inf_nan=False)


# Physical ranges of the vehicle keys (SI). The bounds sit orders of magnitude
# outside every railway vehicle (the Railjet values are quoted for scale) and
# exist to refuse denormals, typos and unit slips (tonnes for kg, kN for N) with
# one line at validation, instead of a singular matrix, an overflow or a time step
# of 1e-150 s in the solver.
#: Vehicle length over buffers: a vehicle is longer than its wheels (0.9 m), and no
#: longer than a whole train.
Length = Annotated[float, _range(0.1, MAX_TRAIN_LENGTH), Unit("m")]
#: Distances between bogie centres (Railjet 9.9 m, 19 m) and axles of a bogie (2.5 m,
#: 3 m); the upper bound is the vehicle length, checked with the geometry.
Distance = Annotated[float, _range(0.1, MAX_TRAIN_LENGTH), Unit("m")]
#: Body, bogie and sprung masses (Railjet 2.6 t .. 67 t; sprung-mass benchmarks 5.75 t).
Mass = Annotated[float, _range(1.0, 1e6), Unit("kg")]
#: Unsprung wheelset or wheel mass (Railjet 1.8 t); 0 = massless wheel.
WheelMass = Annotated[float, _FINITE, _zero_or_range(1.0, 1e5), Unit("kg")]
#: Pitch moments of inertia (Railjet bogie 1476 kg m^2, body 2.1e6 kg m^2).
Inertia = Annotated[float, _range(1.0, 1e9), Unit("kg m^2")]
#: Suspension stiffness (Railjet 0.86e6 .. 4.8e6 N/m; wheel-rail contact ~1e9 N/m).
Stiffness = Annotated[float, _range(1.0, 1e12), Unit("N/m")]
#: Suspension damping (Railjet 8e3 .. 9e4 N s/m); 0 = undamped benchmark.
Damping = Annotated[float, _FINITE, _zero_or_range(1.0, 1e10), Unit("N s/m")]
#: Axle loads of moving forces (170 kN .. 250 kN in practice); 0 = unloaded axle.
Load = Annotated[float, _FINITE, _zero_or_range(1.0, 1e7), Unit("N")]
#: A position along the vehicle [m].
Position = Annotated[float, Field(allow_inf_nan=False), Unit("m from the vehicle front")]


def _spec_error(message: str) -> PydanticCustomError:
    """A validation error whose text is exactly ``message`` (no "Value error," prefix)."""
    # Passed as context, not as the template, so braces in a vehicle name stay literal.
    return PydanticCustomError("vehicle", "{message}", {"message": message})


class _Spec(NumbersOnly):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    name: str = ""
    count: Annotated[int, Field(ge=1), Unit("count")] = 1
    length: Length

    @property
    def label(self) -> str:
        """The vehicle as the file names it: ``rail-vehicle 'coach'``."""
        kind = getattr(self, "kind", "vehicle")
        return f"{kind} {self.name!r}" if self.name else kind

    @property
    def n_axles(self) -> int:
        return len(self.axles_from_front)

    @property
    def axles_from_front(self) -> tuple[float, ...]:
        """Axle positions behind this vehicle's front [m], as the file gives or implies them."""
        raise NotImplementedError

    def _check_position(self, key: str, value: float) -> None:
        """Refuse a position outside ``[0, length]`` naming the vehicle, key, value and range."""
        allowed = f"allowed 0 .. {self.length:g} m (0 .. length)"
        if value < 0:
            raise _spec_error(f"{self.label}: {key} = {value:g} m lies ahead of the vehicle front; {allowed}")
        if value > self.length:
            raise _spec_error(
                f"{self.label}: {key} = {value:g} m lies behind the vehicle's rear end; {allowed}"
            )
        if 0 < value < MIN_POSITION:
            raise _spec_error(
                f"{self.label}: {key} = {value:g} m: a position is 0 or at least {MIN_POSITION:g} m"
            )

    def _check_frequency(self, vehicle: Vehicle) -> None:
        """Refuse a vehicle whose fastest mode no railway vehicle has (see MAX_VEHICLE_FREQUENCY)."""
        modes = natural_frequencies(vehicle)
        if not modes:
            return
        name, f, _ = max(modes, key=lambda m: m[1])
        if not f <= MAX_VEHICLE_FREQUENCY:
            raise _spec_error(
                f"{self.label}: its {name} mode has a natural frequency of {f:.3g} Hz, above the "
                f"{MAX_VEHICLE_FREQUENCY:g} Hz limit (railway vehicles stay below a few tens of Hz): check "
                "the masses, stiffnesses and their units"
            )


class MovingForceSpec(_Spec):
    """``kind = "moving-force"``: lengths [m], loads [N].

    Axles may be listed in any order: they are sorted front to rear together with
    their loads (:class:`railbridge.vehicles.MovingForce`).
    """

    kind: Literal["moving-force"]
    axles: list[Position] = Field(min_length=1, max_length=MAX_AXLES)
    loads: list[Load] = Field(min_length=1, max_length=MAX_AXLES)

    @property
    def axles_from_front(self) -> tuple[float, ...]:
        return tuple(sorted(self.axles))

    @model_validator(mode="after")
    def _same_length(self) -> MovingForceSpec:
        if len(self.axles) != len(self.loads):
            raise _spec_error(
                f"{self.label}: axles and loads must have the same number of "
                f"entries (got {len(self.axles)} axles, {len(self.loads)} loads)"
            )
        for k, a in enumerate(self.axles):
            self._check_position(f"axles[{k}]", a)
        return self

    def build(self) -> MovingForce:
        return MovingForce(self.length, tuple(self.axles), tuple(self.loads))


class SprungMassSpec(_Spec):
    """``kind = "sprung-mass"``: mass [kg], stiffness [N/m], damping [N s/m]."""

    kind: Literal["sprung-mass"]
    axles: list[Position] = Field(min_length=1, max_length=1)
    mass: Mass
    stiffness: Stiffness
    damping: Damping = 0.0
    wheel_mass: WheelMass = 0.0

    @property
    def axles_from_front(self) -> tuple[float, ...]:
        return (self.axles[0],)

    @model_validator(mode="after")
    def _check(self) -> SprungMassSpec:
        self._check_position("axles[0]", self.axles[0])
        self._check_frequency(self.build())
        return self

    def build(self) -> SprungMass:
        return SprungMass(
            self.length, self.axles[0], self.mass, self.stiffness, self.damping, self.wheel_mass
        )


class RailVehicleSpec(_Spec):
    """``kind = "rail-vehicle"``: the 10-DOF vehicle, SI units.

    Its four axles follow from the geometry: ``front_overhang``, ``+ wheelbase``,
    ``+ pivot_distance`` and ``+ pivot_distance + wheelbase`` behind its front.
    """

    kind: Literal["rail-vehicle"]
    front_overhang: Position
    pivot_distance: Distance
    wheelbase: Distance
    body_mass: Mass
    body_pitch_inertia: Inertia
    bogie_mass: Mass
    bogie_pitch_inertia: Inertia
    wheelset_mass: WheelMass
    primary_stiffness: Stiffness
    primary_damping: Damping
    secondary_stiffness: Stiffness
    secondary_damping: Damping

    @property
    def axles_from_front(self) -> tuple[float, ...]:
        f, a2, b2 = self.front_overhang, self.pivot_distance, self.wheelbase
        # The same sums as RailVehicle.axles, so the check sees the positions the solver uses.
        return (f, f + b2, f + a2, f + a2 + b2)

    @model_validator(mode="after")
    def _geometry(self) -> RailVehicleSpec:
        self._check_position("front_overhang (first axle)", self.front_overhang)
        if self.wheelbase >= self.pivot_distance:
            # Otherwise the bogies overlap and the axles are no longer front to rear.
            raise _spec_error(
                f"{self.label}: wheelbase = {self.wheelbase:g} m must be shorter "
                f"than pivot_distance = {self.pivot_distance:g} m"
            )
        rear = self.axles_from_front[-1]
        if rear > self.length + AXLE_TOLERANCE:
            raise _spec_error(
                f"{self.label}: the rear axle at front_overhang + pivot_distance + wheelbase = "
                f"{self.front_overhang:g} + {self.pivot_distance:g} + {self.wheelbase:g} = "
                f"{rear:g} m lies behind the vehicle's rear end; allowed 0 .. {self.length:g} m "
                "(0 .. length)"
            )
        self._check_frequency(self.build())
        return self

    def build(self) -> RailVehicle:
        data = self.model_dump(exclude={"name", "count", "kind"})
        return RailVehicle(**data)


VehicleSpec = Annotated[MovingForceSpec | SprungMassSpec | RailVehicleSpec, Field(discriminator="kind")]


class TrainSpec(NumbersOnly):
    """A train file: ``name`` and ``[[vehicles]]`` tables, front first."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    name: str
    description: str = ""
    vehicles: list[VehicleSpec] = Field(min_length=1, max_length=MAX_VEHICLES)

    @field_validator("vehicles")
    @classmethod
    def _some_load(cls, vehicles: list) -> list:
        # A train of unloaded moving forces moves nothing: every peak is 0 and every
        # amplification 0 / 0, so it is refused here, where ``check`` sees it.
        if all(isinstance(v, MovingForceSpec) and not any(v.loads) for v in vehicles):
            raise _spec_error(
                "every axle load is 0: the train puts no load on the bridge (give at least "
                "one moving-force axle a load > 0)"
            )
        return vehicles


def _how_many(n: int) -> str:
    """An exact count, or its order of magnitude when printing every digit would not help."""
    return str(n) if n < 10**15 else f"about 1e{int(math.log10(n))}"


def _check_size(spec: TrainSpec) -> None:
    """Refuse a train beyond the limits from its counts alone, before expanding it.

    Raises
    ------
    InputError
        ``vehicles: the train has ...``, without the file (the caller adds it).
    """
    # Counts first, in exact integers: a count of 10**400 must never reach a float.
    n_vehicles = sum(v.count for v in spec.vehicles)
    if n_vehicles > MAX_VEHICLES:
        raise InputError(
            f"vehicles: the train has {_how_many(n_vehicles)} vehicles (count summed "
            f"over [[vehicles]]), more than the limit of {MAX_VEHICLES}"
        )
    n_axles = sum(v.count * v.n_axles for v in spec.vehicles)
    if n_axles > MAX_AXLES:
        raise InputError(
            f"vehicles: the train has {_how_many(n_axles)} axles, more than the limit of {MAX_AXLES}"
        )
    length = math.fsum(v.count * v.length for v in spec.vehicles)
    if length > MAX_TRAIN_LENGTH:
        raise InputError(
            f"vehicles: the train is {length:.6g} m long, more than the limit of {MAX_TRAIN_LENGTH:g} m"
        )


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
        return np.concatenate(
            [f + np.asarray(v.axles, float) for f, v in zip(self.vehicle_fronts, self.vehicles, strict=True)]
        )

    def matrices(self) -> list[VehicleMatrices]:
        return [v.matrices() for v in self.vehicles]

    @property
    def axle_loads(self) -> np.ndarray:
        """Static axle loads [N], front to rear."""
        return np.concatenate([m.static_loads for m in self.matrices()])

    def as_moving_forces(self) -> Train:
        """The same train with every vehicle replaced by its static axle loads."""
        vehicles = tuple(
            MovingForce(v.length, tuple(float(a) for a in m.axles), tuple(float(s) for s in m.static_loads))
            for v, m in zip(self.vehicles, self.matrices(), strict=True)
        )
        return Train(self.name, vehicles, self.names, self.description)


def train_from_dict(data: dict, source: str = "train") -> Train:
    """Build a train from a parsed train file (see the README for the format)."""
    try:
        spec = TrainSpec.model_validate(data)
    except ValidationError as exc:
        keys = model_keys(TrainSpec, MovingForceSpec, SprungMassSpec, RailVehicleSpec)
        raise InputError(format_validation_error(exc, keys, TrainSpec), source) from None
    try:
        _check_size(spec)
    except InputError as exc:
        raise exc.located(source) from None
    vehicles: list[Vehicle] = []
    names: list[str] = []
    for v in spec.vehicles:
        built = v.build()
        for _ in range(v.count):
            vehicles.append(built)
            names.append(v.name or v.kind)
    return Train(spec.name, tuple(vehicles), tuple(names), spec.description)


def load_train(path: str | Path) -> Train:
    """Read a train TOML file.

    Parameters
    ----------
    path : str or Path
        A UTF-8 TOML file of at most :data:`MAX_FILE_BYTES` bytes.

    Returns
    -------
    Train

    Raises
    ------
    InputError
        One line naming the file for anything wrong with it: missing, a directory,
        unreadable, binary, not UTF-8, empty, malformed TOML, invalid or too big a train.
    """
    path = Path(path)
    data = read_toml(path, "train file")
    return train_from_dict(data, str(path))


def hslm_a(number: int) -> Train:
    """HSLM-A train ``number`` (1..10) of EN 1991-2 as moving forces.

    EN 1991-2:2003 §6.4.6.1.1 defines the ten trains by Figure 6.12 (the geometry) and
    Table 6.3 (N coaches of length D, bogie axle spacing d, axle force P). Geometry of the
    front half (the rear half mirrors it): power car axles at 0, 3, 14 and 17 m; the end
    coach's bogie (axle spacing d) starts 3.525 m behind the last power-car axle; the
    N + 1 articulated bogies (axle spacing d) are centred at ``18.7625 + D (k + 1)`` m,
    k = 0..N. HSLM-A1 has 50 axles, the last 397.525 m behind the first
    (``37.525 + (N + 2) D`` for every train).

    Figure 6.12 itself was not available to this package; the axle positions are those
    of two independent implementations of it, which agree to the millimetre: R. Karoumi's
    ``HSLMA.m`` (KTH, 2003, from the prEN 1991-2 final draft) and the ``a01.def`` ..
    ``a10.def`` train files of the UPM program CALDINTAV. (A third, 395.525 m long A1,
    leaves out the rear axle of the last articulated bogie.)
    """
    table = tomllib.loads(resources.files("railbridge.data").joinpath("hslm.toml").read_text())
    key = f"hslm-a{number}"
    if key not in table:
        raise InputError(f"train: unknown HSLM-A train '{key}'")
    row = table[key]
    n, big_d, d, p = int(row["N"]), float(row["D"]), float(row["d"]), float(row["P"]) * 1e3
    front = [0.0, 3.0, 14.0, 17.0, 20.525, 20.525 + d]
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
    """Names and descriptions of the built-in trains: the train files of the package data
    (each names its source) and HSLM-A1..A10."""
    out = {}
    for entry in sorted(
        resources.files("railbridge.data").joinpath("trains").iterdir(), key=lambda e: e.name
    ):
        if entry.name.endswith(".toml"):
            data = tomllib.loads(entry.read_text(encoding="utf-8"))
            out[data["name"]] = data.get("description", "")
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
        raise InputError(
            f"unknown train {name!r}{_suggest(key, builtin_trains())}; "
            f"built in: {', '.join(builtin_trains())}",
            key="name",
        )
    return train_from_dict(tomllib.loads(path.read_text()), f"built-in train {key}")
