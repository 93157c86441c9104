"""The study definition and its grid of bridge-train systems.

:class:`StudySpec` (validated when it is defined: at least :data:`MIN_PROFILES`
profiles, ``task_systems`` >= 1), the per-span grid values (:func:`frequency_values`,
:func:`mass_values`, :func:`damping_value`) and the systems of the grid
(:class:`System`, :func:`systems`, in C order of span, frequency, mass, damping, quality).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np

from ..bridge import Bridge
from ..errors import InputError
from ..eurocode import additional_damping, damping_lower_limit, frequency_lower, frequency_upper
from ..irregularity import HarmonicProfiles, german_spectrum, harmonic_profiles, stack_profiles
from ..options import DEFAULTS, MIN_BOOTSTRAP_PROFILES

__all__ = [
    "CASE_STUDY_MASS",
    "CASE_STUDY_SPAN",
    "MASS_MAX",
    "MASS_MIN",
    "MIN_PROFILES",
    "StudySpec",
    "System",
    "frequency_values",
    "paper_frequency_line",
    "frequency_line_name",
    "mass_bounds",
    "mass_values",
    "damping_value",
    "systems",
    "bridge_profiles",
]

#: Fewest profiles per system: every system's bootstrap convergence fit (the store's
#: ``required_profiles_*``) needs :data:`railbridge.statistics.MIN_BOOTSTRAP_PROFILES`;
#: with fewer, :func:`railbridge.statistics.analyse` cannot estimate them at all.
MIN_PROFILES = MIN_BOOTSTRAP_PROFILES

#: The case-study bridge of the paper's §3.1: span [m] and total mass [kg]. The paper's
#: §3.3 counts it among the convergence-study grid points (mean mass at L = 30 m).
CASE_STUDY_SPAN = 30.0
CASE_STUDY_MASS = 9.47e5

#: Default lower mass law ``(a, b)``: mass per length a + b L [kg/m], 14 t/m at 10 m and
#: 22 t/m at 30 m (an assumption: the paper's catalogue is not published).
MASS_MIN: tuple[float, float] = (10e3, 0.4e3)
_MASS_MAX_A = 20e3
#: Default upper mass law ``(a, b)`` [kg/m]: a = 20 t/m, and b such that the mean of the two
#: laws at :data:`CASE_STUDY_SPAN` is the case-study bridge (b = 704.4 kg/m², 41.1 t/m at 30 m).
MASS_MAX: tuple[float, float] = (
    _MASS_MAX_A,
    (2 * CASE_STUDY_MASS / CASE_STUDY_SPAN - MASS_MIN[0] - MASS_MIN[1] * CASE_STUDY_SPAN - _MASS_MAX_A)
    / CASE_STUDY_SPAN,
)


def _count(value: object, name: str, minimum: int, why: str = "") -> int:
    """``value`` as an int >= ``minimum``, or an InputError naming ``name``."""
    if not isinstance(value, int | np.integer) or isinstance(value, bool | np.bool_) or value < minimum:
        raise InputError(f"must be an integer >= {minimum}{why} (got {value!r}) [count]", key=name)
    return int(value)


@dataclass(frozen=True)
class StudySpec:
    """A study definition (see the README for the TOML form).

    Masses: the paper's bridge catalogue (Doménech et al. 2014) is not available,
    so the mass per length bounds are *assumptions*, linear in span:
    ``mu_min(L) = a_min + b_min L`` and ``mu_max(L) = a_max + b_max L`` [kg/m],
    by default :data:`MASS_MIN` = 10 + 0.4 L and :data:`MASS_MAX` = 20 + 0.704 L t/m.
    The upper slope is chosen so that the mean mass at 30 m is the case-study
    bridge's 9.47e5 kg, which the paper (§3.1, §3.3) says is a convergence-study grid
    point (the mean mass at L = 30 m). ``n_masses`` values per span are evenly
    spaced between the bounds; likewise ``n_frequencies`` between the EN 1991-2
    lower and upper frequency limits, unless ``frequencies`` lists them
    explicitly (the same for every span).

    ``shared_phases``: the rail qualities share their random phases, so that the profile
    of quality a is the same realisation scaled by ``sqrt(Qr(a) / Qr(a'))`` (common random
    numbers across the qualities; each quality's profiles are still a sample of its own
    PSD). The model is linear in the rail, so a bridge is then integrated once for all
    its qualities (:func:`bridge_profiles`). False draws independent phases per quality
    (stores written before this option, which lack it, read as False).

    ``profiles`` must be at least :data:`MIN_PROFILES` and ``task_systems`` at least 1
    (an :class:`~railbridge.errors.InputError`, a ValueError, otherwise).
    """

    name: str
    spans: tuple[float, ...]
    n_frequencies: int = 5
    frequencies: tuple[float, ...] | None = None
    n_masses: int = 3
    mass_min: tuple[float, float] = MASS_MIN
    mass_max: tuple[float, float] = MASS_MAX
    damping: tuple[str, ...] = ("steel", "prestressed", "reinforced")
    additional_damping: bool = False
    qualities: tuple[float, ...] = (0.0, 0.5, 1.0)
    shared_phases: bool = True
    train: str = "railjet"
    model: str = DEFAULTS.model
    speeds: tuple[float, ...] = tuple(float(v) for v in range(10, 91))
    profiles: int = 150
    seed: int = DEFAULTS.seed
    harmonics: int = DEFAULTS.harmonics
    wavelengths: tuple[float, float] = DEFAULTS.wavelengths
    modes: int = 5
    approach: float = DEFAULTS.approach
    free_vibration: float = DEFAULTS.free_vibration
    points: int = DEFAULTS.points
    steps_per_period: int | None = DEFAULTS.steps_per_period
    integrator: str = DEFAULTS.integrator
    resamples: int = 2000
    pf: float = 1e-3
    task_systems: int = 1
    store_peaks: bool = True
    description: str = ""

    def __post_init__(self) -> None:
        # Refused here, when the study is defined, rather than by a worker hours into a run.
        _count(
            self.profiles,
            "profiles",
            MIN_PROFILES,
            " for the bootstrap convergence fit of the required sample sizes",
        )
        _count(self.task_systems, "task_systems", 1, " (systems per Dask task)")
        for span in self.spans:
            masses = mass_values(self, span)
            if not (np.isfinite(masses).all() and (masses > 0).all()):
                raise InputError(
                    f"grid.mass_per_length_min / _max (mass_min, mass_max): give a bridge mass of "
                    f"{masses.min():.4g} kg at L = {span:g} m; every mass of the grid must be positive"
                )

    @property
    def shape(self) -> tuple[int, ...]:
        nf = len(self.frequencies) if self.frequencies else self.n_frequencies
        return (len(self.spans), nf, self.n_masses, len(self.damping), len(self.qualities))

    @property
    def n_systems(self) -> int:
        return int(np.prod(self.shape))

    @property
    def n_analyses(self) -> int:
        return self.n_systems * self.profiles * len(self.speeds)

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> StudySpec:
        data = json.loads(text)
        # Stores written before the option drew independent phases per quality.
        data.setdefault("shared_phases", False)
        for key in ("spans", "qualities", "damping", "speeds", "mass_min", "mass_max", "wavelengths"):
            data[key] = tuple(data[key])
        if data.get("frequencies") is not None:
            data["frequencies"] = tuple(data["frequencies"])
        return cls(**data)


def frequency_values(spec: StudySpec, span: float) -> np.ndarray:
    """First bending frequencies of one span [Hz]."""
    if spec.frequencies:
        return np.asarray(spec.frequencies, float)
    lo, hi = float(frequency_lower(span)), float(frequency_upper(span))
    return np.linspace(lo, hi, spec.n_frequencies) if spec.n_frequencies > 1 else np.array([lo])


#: The paper's grid has five frequency lines fg(1) .. fg(5) between the EN 1991-2 bounds.
PAPER_FREQUENCY_LINES = 5


def paper_frequency_line(spec: StudySpec | None, line: int, lines: int) -> int | None:
    """Which of the paper's frequency lines fg(1) .. fg(5) line ``line`` (0-based) of a
    grid of ``lines`` equally spaced lines is (1-based), or None if it is none of them.

    The convergence grid's three lines are fg(1), fg(3) and fg(5), the quick grid's two
    fg(1) and fg(5). Explicit ``frequencies`` are no frequency line at all.
    """
    if spec is not None and spec.frequencies:
        return None
    if lines == 1:
        return 1
    pos = line * (PAPER_FREQUENCY_LINES - 1) / (lines - 1)
    return int(round(pos)) + 1 if abs(pos - round(pos)) < 1e-9 else None


def frequency_line_name(spec: StudySpec | None, line: int, lines: int) -> str:
    """``fg(k)`` for a line of the paper's grid, else ``frequency k of n`` (see
    :func:`paper_frequency_line`)."""
    k = paper_frequency_line(spec, line, lines)
    return f"fg({k})" if k is not None else f"frequency {line + 1} of {lines}"


def mass_bounds(spec: StudySpec, span: float | np.ndarray) -> tuple:
    """Lowest and highest total bridge mass of a span [kg], from the two mass laws."""
    lo = (spec.mass_min[0] + spec.mass_min[1] * span) * span
    hi = (spec.mass_max[0] + spec.mass_max[1] * span) * span
    return lo, hi


def mass_values(spec: StudySpec, span: float) -> np.ndarray:
    """Total bridge masses of one span [kg]."""
    lo, hi = mass_bounds(spec, span)
    return np.linspace(lo, hi, spec.n_masses) if spec.n_masses > 1 else np.array([0.5 * (lo + hi)])


def damping_value(spec: StudySpec, span: float, law: str) -> float:
    """Damping ratio of one law (Table 6.6, plus the L < 30 m allowance if enabled)."""
    z = float(damping_lower_limit(span, law))
    return z + (float(additional_damping(span)) if spec.additional_damping else 0.0)


@dataclass(frozen=True)
class System:
    """One bridge-train system of the grid."""

    index: tuple[int, int, int, int, int]
    span: float
    frequency: float
    mass: float
    damping: float
    quality: float

    def bridge(self, modes: int) -> Bridge:
        return Bridge(self.span, self.mass, self.frequency, self.damping, modes)


def systems(spec: StudySpec) -> list[System]:
    """All systems in C order of (span, frequency, mass, damping, quality)."""
    out = []
    for i, span in enumerate(spec.spans):
        fr, ms = frequency_values(spec, span), mass_values(spec, span)
        for j, f in enumerate(fr):
            for k, m in enumerate(ms):
                for d, law in enumerate(spec.damping):
                    z = damping_value(spec, span, law)
                    for q, a in enumerate(spec.qualities):
                        out.append(System((i, j, k, d, q), float(span), float(f), float(m), z, float(a)))
    return out


def bridge_profiles(spec: StudySpec) -> HarmonicProfiles:
    """The profiles of every rail quality, stacked in quality order (``spec.profiles`` each).

    Every span, frequency, mass and damping law sees the same profiles at one quality
    (common random numbers). With ``spec.shared_phases`` every quality draws its phases
    from ``SeedSequence(spec.seed, spawn_key=(0,))``, so the qualities' profiles are
    multiples of each other and :func:`railbridge.simulate.simulate` integrates them once
    (eq. M24); otherwise quality ``q`` draws from ``spawn_key=(q,)``, independently. A study
    simulates one bridge (span, frequency, mass, damping) over all of them in one run.
    """
    return stack_profiles(
        [
            harmonic_profiles(
                german_spectrum(a, spec.wavelengths),
                spec.profiles,
                spec.harmonics,
                np.random.SeedSequence(spec.seed, spawn_key=(0 if spec.shared_phases else q,)),
            )
            for q, a in enumerate(spec.qualities)
        ]
    )
