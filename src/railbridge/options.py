"""The numerical options of an analysis, with their defaults defined once.

The bottom layer: it imports nothing from the package, so every module can read it.

:class:`AnalysisOptions` is what a run configuration's ``[analysis]`` (and parts of
``[irregularity]`` and ``[train]``) and a study's options mean for the simulation.
The defaults of :func:`railbridge.simulate.simulate`, of the TOML models in
:mod:`railbridge.config` and of :class:`railbridge.study.StudySpec` are all read from
:data:`DEFAULTS`, so a default is changed in one place.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal, get_args

__all__ = [
    "AnalysisOptions",
    "DEFAULTS",
    "DEFAULT_INTEGRATOR",
    "INTEGRATORS",
    "MIN_BOOTSTRAP_PROFILES",
    "MODELS",
    "SLOPE_LIMITS",
    "Integrator",
    "Model",
]

#: Vehicle models: fully coupled vehicles, or their static axle loads as moving forces.
Model = Literal["interaction", "moving-force"]
MODELS: tuple[Model, ...] = get_args(Model)
#: Bridge-mode integrators: Newmark's average acceleration rule (the paper's), or exact
#: propagation of each mode for a force linear over the step (docs/model.md, eq. M14).
Integrator = Literal["newmark", "exact-modal"]
INTEGRATORS: tuple[Integrator, ...] = get_args(Integrator)
#: The default: as accurate at a third of Newmark's steps (docs/model.md, eq. M18).
DEFAULT_INTEGRATOR: Integrator = "exact-modal"
#: The paper's relative-slope criteria of the bootstrap study (§3.2), as fractions.
SLOPE_LIMITS = (0.005, 0.01, 0.025, 0.05)
#: Fewest profiles N0 for the convergence fit: with fewer, sigma_f = a Nl^b + c is fitted
#: to a handful of resample sizes (2, 4, ... N0) and its exponent b is not determined.
#: (Here and not in :mod:`railbridge.statistics`, which exports both, so that a study's
#: definition and store can be read without importing scipy.)
MIN_BOOTSTRAP_PROFILES = 20


@dataclass(frozen=True)
class AnalysisOptions:
    """Options of one analysis (the paper's case study unless changed).

    Parameters
    ----------
    model : {"interaction", "moving-force"}
        Vehicle model.
    integrator : {"exact-modal", "newmark"}
        Bridge-mode integrator (docs/model.md, eq. M14); vehicles always use Newmark.
    time_step : float or "auto"
        Time step [s]; "auto" applies the step rule (docs/model.md, eq. M18).
    steps_per_period : int, optional
        Steps per period of the fastest resolved vibration for "auto" (None: the
        integrator's default, :data:`railbridge.system.STEPS_PER_PERIOD`).
    approach : float
        Rigid track run by the first axle before the bridge [m].
    free_vibration : float
        Time simulated after the last axle has left the bridge [s].
    points : int
        Equally spaced evaluation points, support to support (at least 3).
    harmonics : int
        Harmonics per random profile (paper §2.5: 1000).
    wavelengths : (float, float)
        Shortest and longest irregularity wavelength [m] (paper §2.5: 2-100 m).
    seed : int
        Root seed of the random profiles.
    """

    model: Model = "interaction"
    integrator: Integrator = DEFAULT_INTEGRATOR
    time_step: float | str = "auto"
    steps_per_period: int | None = None
    approach: float = 10.0
    free_vibration: float = 1.0
    points: int = 61
    harmonics: int = 1000
    wavelengths: tuple[float, float] = (2.0, 100.0)
    seed: int = 2019

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {self.model!r}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {self.integrator!r}")

    def simulate_kwargs(self) -> dict:
        """The keyword arguments of :func:`railbridge.simulate.simulate` these options set."""
        keys = (
            "model",
            "time_step",
            "steps_per_period",
            "approach",
            "free_vibration",
            "points",
            "integrator",
        )
        return {k: v for k, v in asdict(self).items() if k in keys}


#: The defaults, read by every layer that has one of these options.
DEFAULTS = AnalysisOptions()
