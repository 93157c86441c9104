"""Planar vehicle models: moving forces, a sprung mass and the 10-DOF rail vehicle.

Every vehicle is reduced to the same linear form so the coupled solver treats
them alike. Its degrees of freedom split into ``n`` *internal* ones (car body,
bogies, a sprung mass) and one *wheel* displacement per axle. Displacements are
measured from the vehicle's static equilibrium on a perfect rigid rail, with the
signs of ``docs/model.md`` ("Sign conventions", the one place they are defined:
vertical positive downward, pitch positive nose down).

With that choice gravity drops out of the equations of motion and reappears
only as the static axle loads ``S``::

    M00 y0'' + C00 y0' + K00 y0 + C0w yw' + K0w yw = 0
    R = S - mw yw'' - (Kw0 y0 + Kww yw + Cw0 y0' + Cww yw')

where ``R`` is the downward force each wheel exerts on the rail. Each wheel is
connected only to internal DOFs, so ``Mww``, ``Kww`` and ``Cww`` are diagonal.

References
----------
.. [1] Salcher, P., Adam, C. (2015). Modeling of dynamic train-bridge
   interaction in high-speed railways. Acta Mechanica 226, 2473-2495.
.. [2] Paper text, §2.3 (vehicle model); vehicle data and their sources in
   ``data/trains/railjet.toml``.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "AXLE_TOLERANCE",
    "GRAVITY",
    "MovingForce",
    "SprungMass",
    "RailVehicle",
    "Vehicle",
    "VehicleMatrices",
    "natural_frequencies",
]

#: Standard gravity [m/s^2] used for the static axle loads.
GRAVITY = 9.81

#: How far [m] an axle may lie outside ``[0, length]`` of its vehicle: only the
#: rounding of a derived position (e.g. ``front_overhang + pivot_distance +
#: wheelbase``) for a vehicle whose rear axle sits exactly at its rear end. A
#: nanometre is physically nothing, yet far above the rounding of any sum of lengths.
AXLE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class VehicleMatrices:
    """The linear form of one vehicle (see the module docstring).

    Attributes
    ----------
    m00, c00, k00 : ndarray, shape (n, n)
        Internal mass [kg, kg m^2], damping [N s/m] and stiffness [N/m].
    k0w, c0w : ndarray, shape (n, n_axles)
        Coupling of the internal DOFs to the wheel displacements.
    mww, cww, kww : ndarray, shape (n_axles,)
        Diagonal wheel mass [kg], damping and stiffness.
    static_loads : ndarray, shape (n_axles,)
        Static axle loads S [N], downward.
    axles : ndarray, shape (n_axles,)
        Axle positions measured backward from the vehicle front [m].
    dof_names : tuple of str
        Names of the internal DOFs.
    """

    m00: np.ndarray
    c00: np.ndarray
    k00: np.ndarray
    k0w: np.ndarray
    c0w: np.ndarray
    mww: np.ndarray
    cww: np.ndarray
    kww: np.ndarray
    static_loads: np.ndarray
    axles: np.ndarray
    dof_names: tuple[str, ...] = ()

    @property
    def n_internal(self) -> int:
        return self.m00.shape[0]

    @property
    def n_axles(self) -> int:
        return self.axles.shape[0]


def _assemble(
    n_int: int,
    n_axles: int,
    masses: list[float],
    wheel_masses: list[float],
    springs: list[tuple[dict[int, float], dict[int, float], float, float]],
    gravity_loads: np.ndarray,
    axles: np.ndarray,
    names: tuple[str, ...],
) -> VehicleMatrices:
    """Assemble K and C from two-point spring-dashpots and condense out gravity.

    Each spring is ``(point_a, point_b, k, c)`` where a point is a linear
    combination ``{dof: weight}`` over the ``n_int + n_axles`` DOFs (wheels
    last); its elongation is ``point_b - point_a``.
    """
    n = n_int + n_axles
    k_full = np.zeros((n, n))
    c_full = np.zeros((n, n))
    for a, b, k, c in springs:
        row = np.zeros(n)
        for dof, w in b.items():
            row[dof] += w
        for dof, w in a.items():
            row[dof] -= w
        k_full += k * np.outer(row, row)
        c_full += c * np.outer(row, row)
    inner, wheels = slice(0, n_int), slice(n_int, n)
    k00, k0w, kww = k_full[inner, inner], k_full[inner, wheels], k_full[wheels, wheels]
    c00, c0w, cww = c_full[inner, inner], c_full[inner, wheels], c_full[wheels, wheels]
    if np.count_nonzero(kww - np.diag(np.diag(kww))) or np.count_nonzero(cww - np.diag(np.diag(cww))):
        raise ValueError("wheels may only be connected to internal DOFs")
    # Static equilibrium on a rigid rail: internal DOFs carry their own weight,
    # each wheel passes on its share plus its own weight.
    if n_int:
        y_static = np.linalg.solve(k00, gravity_loads[:n_int])
        loads = gravity_loads[n_int:] - k0w.T @ y_static
    else:
        loads = gravity_loads[n_int:].copy()
    return VehicleMatrices(
        m00=np.diag(np.asarray(masses, float)).reshape(n_int, n_int),
        c00=c00,
        k00=k00,
        k0w=k0w,
        c0w=c0w,
        mww=np.asarray(wheel_masses, float),
        cww=np.diag(cww).copy(),
        kww=np.diag(kww).copy(),
        static_loads=loads,
        axles=np.asarray(axles, float),
        dof_names=names,
    )


def _check_positive(obj: object, names: tuple[str, ...], allow_zero: tuple[str, ...] = ()) -> None:
    for name in names:
        value = getattr(obj, name)
        ok = math.isfinite(value) and (value >= 0 if name in allow_zero else value > 0)
        # A denormal (subnormal) value is positive but makes no physical sense and
        # slows every floating-point operation it enters; treat it as invalid.
        ok = ok and (value == 0 or abs(value) >= sys.float_info.min)
        if not ok:
            need = "non-negative" if name in allow_zero else "positive"
            raise ValueError(f"{type(obj).__name__} {name} must be {need} and not denormal, got {value!r}")


def _check_axles(obj: object, axles: tuple[float, ...], length: float) -> None:
    """Refuse an axle ahead of the vehicle front or behind its rear end.

    Vehicles are placed back to back, so an axle outside ``[0, length]`` would
    land on a neighbouring vehicle and break the front-to-rear order of the
    train's axles that the solver relies on.
    """
    for k, a in enumerate(axles):
        if not (math.isfinite(a) and 0.0 <= a <= length + AXLE_TOLERANCE):
            raise ValueError(
                f"{type(obj).__name__} axle {k} at {a!r} m lies outside the vehicle: "
                f"allowed 0 .. {length:g} m (0 .. length)"
            )


@dataclass(frozen=True)
class MovingForce:
    """Axle loads only: no interaction, no response to irregularities.

    Parameters
    ----------
    length : float
        Length over buffers [m].
    axles : tuple of float
        Axle positions from the vehicle front [m].
    loads : tuple of float
        Axle loads [N], downward.
    """

    length: float
    axles: tuple[float, ...]
    loads: tuple[float, ...]
    kind: str = field(default="moving-force", init=False)

    def __post_init__(self) -> None:
        _check_positive(self, ("length",))
        if len(self.axles) != len(self.loads) or not self.axles:
            raise ValueError("moving-force: axles and loads need the same, non-zero length")
        _check_axles(self, tuple(float(a) for a in self.axles), self.length)
        if not all(math.isfinite(p) and p >= 0 for p in self.loads):
            raise ValueError(f"moving-force: loads must be finite and non-negative, got {self.loads}")
        # The solver relies on axles listed front to rear; sort loads along with them.
        order = sorted(range(len(self.axles)), key=lambda k: self.axles[k])
        object.__setattr__(self, "axles", tuple(float(self.axles[k]) for k in order))
        object.__setattr__(self, "loads", tuple(float(self.loads[k]) for k in order))

    def matrices(self) -> VehicleMatrices:
        n = len(self.axles)
        z = np.zeros((0, n))
        return VehicleMatrices(
            m00=np.zeros((0, 0)),
            c00=np.zeros((0, 0)),
            k00=np.zeros((0, 0)),
            k0w=z,
            c0w=z,
            mww=np.zeros(n),
            cww=np.zeros(n),
            kww=np.zeros(n),
            static_loads=np.asarray(self.loads, float),
            axles=np.asarray(self.axles, float),
        )


@dataclass(frozen=True)
class SprungMass:
    """One body on a spring and dashpot over one wheel (massless by default).

    Parameters
    ----------
    length : float
        Length over buffers [m].
    axle : float
        Position of the wheel from the vehicle front [m].
    mass : float
        Sprung mass [kg].
    stiffness : float
        Suspension stiffness [N/m].
    damping : float
        Suspension damping [N s/m].
    wheel_mass : float
        Unsprung (wheel) mass [kg], 0 for the classical benchmark.
    """

    length: float
    axle: float
    mass: float
    stiffness: float
    damping: float = 0.0
    wheel_mass: float = 0.0
    kind: str = field(default="sprung-mass", init=False)

    def __post_init__(self) -> None:
        _check_positive(
            self,
            ("length", "mass", "stiffness", "damping", "wheel_mass"),
            allow_zero=("damping", "wheel_mass"),
        )
        _check_axles(self, (float(self.axle),), self.length)

    @property
    def axles(self) -> tuple[float, ...]:
        return (self.axle,)

    def matrices(self) -> VehicleMatrices:
        springs = [({0: 1.0}, {1: 1.0}, self.stiffness, self.damping)]
        gravity = GRAVITY * np.array([self.mass, self.wheel_mass])
        return _assemble(
            1, 1, [self.mass], [self.wheel_mass], springs, gravity, np.array([self.axle]), ("body bounce",)
        )


@dataclass(frozen=True)
class RailVehicle:
    """The planar 10-DOF rail vehicle of the paper (Fig. 3).

    Car body (bounce, pitch), two bogies (bounce, pitch) and four wheelsets that
    follow the rail. Secondary suspension between the body and each bogie pivot,
    primary suspension between each bogie and each of its wheelsets. Stiffness
    and damping are the totals over both rails: per bogie (secondary) and per
    axle (primary).

    Parameters
    ----------
    length : float
        Length over buffers [m].
    front_overhang : float
        Vehicle front to first axle [m].
    pivot_distance : float
        Distance between bogie centres 2a [m].
    wheelbase : float
        Axle distance within a bogie 2b [m].
    body_mass, bogie_mass, wheelset_mass : float
        Masses [kg].
    body_pitch_inertia, bogie_pitch_inertia : float
        Pitch moments of inertia [kg m^2].
    primary_stiffness, primary_damping : float
        Per axle [N/m], [N s/m].
    secondary_stiffness, secondary_damping : float
        Per bogie [N/m], [N s/m].
    """

    length: float
    front_overhang: float
    pivot_distance: float
    wheelbase: float
    body_mass: float
    body_pitch_inertia: float
    bogie_mass: float
    bogie_pitch_inertia: float
    wheelset_mass: float
    primary_stiffness: float
    primary_damping: float
    secondary_stiffness: float
    secondary_damping: float
    kind: str = field(default="rail-vehicle", init=False)

    def __post_init__(self) -> None:
        _check_positive(
            self,
            (
                "length",
                "front_overhang",
                "pivot_distance",
                "wheelbase",
                "body_mass",
                "body_pitch_inertia",
                "bogie_mass",
                "bogie_pitch_inertia",
                "wheelset_mass",
                "primary_stiffness",
                "primary_damping",
                "secondary_stiffness",
                "secondary_damping",
            ),
            allow_zero=("front_overhang", "wheelset_mass", "primary_damping", "secondary_damping"),
        )
        # The axles follow from the geometry (see ``axles``): the first at front_overhang,
        # the last at front_overhang + pivot_distance + wheelbase.
        _check_axles(self, self.axles, self.length)
        if self.wheelbase >= self.pivot_distance:
            raise ValueError("rail-vehicle: wheelbase must be shorter than the pivot distance")

    @property
    def axles(self) -> tuple[float, ...]:
        f, a2, b2 = self.front_overhang, self.pivot_distance, self.wheelbase
        return (f, f + b2, f + a2, f + a2 + b2)

    def matrices(self) -> VehicleMatrices:
        a, b = 0.5 * self.pivot_distance, 0.5 * self.wheelbase
        # DOFs: 0 body z, 1 body pitch, 2/3 front bogie z/pitch, 4/5 rear bogie z/pitch,
        # 6..9 wheelsets front to rear. Offsets are positive toward the front.
        springs = []
        for zb, e in ((2, a), (4, -a)):
            springs.append(({0: 1.0, 1: e}, {zb: 1.0}, self.secondary_stiffness, self.secondary_damping))
        wheel = 6
        for zb, tb in ((2, 3), (4, 5)):
            for e in (b, -b):
                springs.append(({zb: 1.0, tb: e}, {wheel: 1.0}, self.primary_stiffness, self.primary_damping))
                wheel += 1
        masses = [
            self.body_mass,
            self.body_pitch_inertia,
            self.bogie_mass,
            self.bogie_pitch_inertia,
            self.bogie_mass,
            self.bogie_pitch_inertia,
        ]
        gravity = GRAVITY * np.array(
            [self.body_mass, 0.0, self.bogie_mass, 0.0, self.bogie_mass, 0.0] + [self.wheelset_mass] * 4
        )
        names = (
            "body bounce",
            "body pitch",
            "front bogie bounce",
            "front bogie pitch",
            "rear bogie bounce",
            "rear bogie pitch",
        )
        return _assemble(
            6, 4, masses, [self.wheelset_mass] * 4, springs, gravity, np.array(self.axles), names
        )

    @property
    def mass(self) -> float:
        """Total vehicle mass [kg]."""
        return self.body_mass + 2 * self.bogie_mass + 4 * self.wheelset_mass


Vehicle = MovingForce | SprungMass | RailVehicle


def natural_frequencies(vehicle: Vehicle) -> list[tuple[str, float, float]]:
    """Natural frequencies of a vehicle standing on a rigid rail (wheels fixed).

    Parameters
    ----------
    vehicle : MovingForce, SprungMass or RailVehicle

    Returns
    -------
    list of (name, frequency [Hz], damping ratio [-])
        One entry per internal DOF, sorted by frequency. The name is the DOF that
        dominates the mode's kinetic energy (for the nearly identical front and
        rear bogie modes the split is about even, so the label is arbitrary). The
        frequency is the undamped one; the damping ratio is the modal one,
        ``phi^T C00 phi / (2 omega)`` with mass-normalised mode shapes.
    """
    mats = vehicle.matrices()
    n = mats.n_internal
    if n == 0:
        return []
    import scipy.linalg  # here, not with the package: most commands never need it

    w2, modes = scipy.linalg.eigh(mats.k00, mats.m00)  # mass-normalised modes
    out = []
    for j in range(n):
        energy = modes[:, j] ** 2 * np.diag(mats.m00)
        name = mats.dof_names[int(np.argmax(energy))] if mats.dof_names else f"mode {j + 1}"
        omega = float(np.sqrt(w2[j]))
        # Modal damping ratio: the diagonal of the modal damping matrix.
        zeta = float(modes[:, j] @ mats.c00 @ modes[:, j] / (2.0 * omega))
        out.append((name, omega / (2 * math.pi), zeta))
    return out
