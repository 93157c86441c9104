"""Run configuration: pydantic models of the TOML file, with one-line errors.

Every key, its unit and its default are listed in the README. The default
configuration is the paper's case study (§3.1) with 150 profiles.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import (
    InputError,
    NotANumber,
    NumbersOnly,
    Unit,
    format_validation_error,
    model_keys,
    warn_caller,
)
from .options import DEFAULTS, AnalysisOptions, Integrator, Model
from .tomlfile import read_toml

__all__ = [
    "RunConfig",
    "load_config",
    "config_from_dict",
    "AssessConfig",
    "load_assessment",
    "assessment_arguments",
]

Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
#: Physical ranges: outside them a run is meaningless or would not finish.
Speed = Annotated[float, Field(ge=0.1, le=250.0, allow_inf_nan=False)]  # m/s
Span = Annotated[float, Field(ge=1.0, le=500.0, allow_inf_nan=False)]  # m
Frequency = Annotated[float, Field(gt=0.0, le=200.0, allow_inf_nan=False)]  # Hz
Wavelength = Annotated[float, Field(ge=0.01, le=10000.0, allow_inf_nan=False)]  # m


class ConfigWarning(UserWarning):
    """A configuration value that was accepted but changed or looks implausible."""


def _speed_list(v: Any) -> Any:
    """A speed list is always those speeds: sorted and without duplicates (with a warning).

    Runs after the speeds themselves are validated, so only an accepted list warns.

    A list of three numbers used to mean ``[start, stop, step]``; a range is now only
    the table ``{start, stop, step}``, so a list can never be misread.
    """
    if isinstance(v, list) and v and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v):
        clean = sorted({float(x) for x in v})
        if clean != [float(x) for x in v]:
            hint = ""
            if len(v) == 3 and v[2] < v[0] < v[1]:
                hint = f"; for a range write speeds = {{start = {v[0]:g}, stop = {v[1]:g}, step = {v[2]:g}}}"
            warn_caller(
                f"analysis.speeds: the list {v} was sorted and duplicates dropped: {clean} [m/s]{hint}",
                ConfigWarning,
            )
        return clean
    return v


#: Most spans a study grid takes (the paper's has 9): each is a set of bridges to simulate.
MAX_SPANS = 1000


class _Strict(NumbersOnly):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class SpeedRange(_Strict):
    """``speeds = {start, stop, step}``: an inclusive range [m/s]."""

    start: Annotated[Speed, Unit("m/s")]
    stop: Annotated[Speed, Unit("m/s")]
    step: Annotated[Pos, Unit("m/s")]

    @model_validator(mode="after")
    def _ordered(self) -> SpeedRange:
        if self.stop < self.start:
            raise ValueError("stop must be >= start [m/s]")
        n = int(round((self.stop - self.start) / self.step)) + 1
        if n > 10000:
            raise ValueError(
                f"{n} speeds from {{start = {self.start:g}, stop = {self.stop:g}, "
                f"step = {self.step:g}}}; at most 10000 [m/s]"
            )
        return self

    def values(self) -> list[float]:
        """The speeds [m/s], ``stop`` included when it is on the grid."""
        n = int(round((self.stop - self.start) / self.step)) + 1
        # 12 significant digits drop the float noise of start + k step (10 + 0.1 k ...).
        return [
            float(f"{self.start + k * self.step:.12g}")
            for k in range(n)
            if self.start + k * self.step <= self.stop + 1e-9 * max(1.0, abs(self.stop))
        ]


class BridgeConfig(_Strict):
    """``[bridge]``: span [m], mass [kg], frequency [Hz], damping [-], modes."""

    span: Annotated[Span, Unit("m")] = 30.0
    mass: Annotated[Pos, Unit("kg")] = 9.47e5
    frequency: Annotated[Frequency, Unit("Hz")] = 3.15
    damping: Annotated[float, Field(ge=0, lt=1), Unit("ratio, 0.01 = 1 %")] = 0.01
    modes: Annotated[int, Field(ge=1, le=50), Unit("count")] = 5


class TrainConfig(_Strict):
    """``[train]``: a built-in ``name`` or a train ``file``; the vehicle ``model``."""

    name: Annotated[str, Field(min_length=1)] | None = "railjet"  # "" used to mean railjet
    file: str | None = None
    model: Model = DEFAULTS.model

    @model_validator(mode="after")
    def _one_source(self) -> TrainConfig:
        if self.file is not None and self.name not in (None, "railjet"):
            raise ValueError("give either name or file, not both")
        return self


class IrregularityConfig(_Strict):
    """``[irregularity]``: spectrum and sampling of the random profiles."""

    psd: Literal["german", "fra", "none"] = "german"
    quality: Annotated[float | None, Unit("a in [0, 1] or FRA class")] = None
    amplitude: Annotated[float | None, Unit("scale factor")] = None
    harmonics: Annotated[int, Field(ge=1, le=100000), Unit("count")] = DEFAULTS.harmonics
    wavelengths: Annotated[tuple[Wavelength, Wavelength] | None, Unit("m")] = None
    profile_file: str | None = None
    interpolation: Literal["linear", "cubic"] = "cubic"

    @field_validator("wavelengths")
    @classmethod
    def _ordered(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not v[0] < v[1]:
            raise ValueError("wavelengths must be [shortest, longest] with shortest < longest")
        return v

    @model_validator(mode="after")
    def _quality(self) -> IrregularityConfig:
        if self.psd == "german" and self.quality is not None and not 0 <= self.quality <= 1:
            raise ValueError("quality: the German rail quality a must be in [0, 1]")
        if self.psd == "fra" and self.quality is not None and self.quality not in range(1, 7):
            raise ValueError("quality: the FRA track class must be 1..6")
        if self.amplitude is not None and self.amplitude < 0:
            raise ValueError("amplitude: the scale factor must be >= 0")
        return self


class AnalysisConfig(_Strict):
    """``[analysis]``: speeds [m/s], profiles, seed, time step [s], approach [m] ..."""

    speeds: Annotated[SpeedRange | Annotated[list[Speed], Field(min_length=1)], Unit("m/s")] = SpeedRange(
        start=10.0, stop=90.0, step=1.0
    )
    profiles: Annotated[Annotated[int, Field(ge=0, le=1_000_000)] | Literal["auto"], Unit("count")] = 150
    max_profiles: Annotated[int, Field(ge=4, le=1_000_000), Unit("count")] = 1000
    batch_profiles: Annotated[int, Field(ge=4, le=100_000), Unit("count")] = 50
    criterion: Annotated[float, Field(gt=0, lt=1), Unit("relative slope, 0.01 = 1 %")] = 0.01
    seed: Annotated[int, Field(ge=0), Unit("integer >= 0")] = DEFAULTS.seed
    time_step: Annotated[Literal["auto"] | Pos, Unit("s or 'auto'")] = "auto"
    steps_per_period: Annotated[Annotated[int, Field(ge=4, le=10000)] | None, Unit("count")] = None
    integrator: Integrator = DEFAULTS.integrator
    approach: Annotated[float, Field(ge=0, le=10000.0, allow_inf_nan=False), Unit("m")] = DEFAULTS.approach
    free_vibration: Annotated[float, Field(ge=0, le=60.0, allow_inf_nan=False), Unit("s")] = (
        DEFAULTS.free_vibration
    )
    points: Annotated[int, Field(ge=3, le=10001), Unit("count")] = DEFAULTS.points

    @field_validator("speeds", mode="after")
    @classmethod
    def _speeds(cls, v: Any) -> Any:
        return _speed_list(v)

    def speed_values(self) -> list[float]:
        """The speeds [m/s]."""
        return self.speeds.values() if isinstance(self.speeds, SpeedRange) else list(self.speeds)


class StatisticsConfig(_Strict):
    """``[statistics]``: exceedance probability, bootstrap resamples, deck limit [m/s^2]."""

    pf: Annotated[float, Field(gt=0, lt=0.5), Unit("probability")] = 1e-3
    resamples: Annotated[int, Field(ge=10, le=100_000), Unit("count")] = 5000
    acceleration_limit: Annotated[Pos, Unit("m/s^2")] = 3.5
    significance: Annotated[float, Field(gt=0, lt=1), Unit("probability")] = 0.05


class RunConfig(_Strict):
    """A whole run configuration (``railbridge run CONFIG.toml``)."""

    bridge: BridgeConfig = BridgeConfig()
    train: TrainConfig = TrainConfig()
    irregularity: IrregularityConfig = IrregularityConfig()
    analysis: AnalysisConfig = AnalysisConfig()
    statistics: StatisticsConfig = StatisticsConfig()

    def resolved(self) -> dict:
        """Plain dict of every key with its value (for ``config.toml`` and attributes)."""
        data = self.model_dump(mode="json")
        irr = data["irregularity"]
        if irr["quality"] is None:
            irr["quality"] = 1.0 if irr["psd"] == "german" else 6
        if irr["amplitude"] is None:
            irr["amplitude"] = 1.0
        if data["analysis"]["steps_per_period"] is None:
            from .system import STEPS_PER_PERIOD

            data["analysis"]["steps_per_period"] = STEPS_PER_PERIOD[data["analysis"]["integrator"]]
        if irr["wavelengths"] is None:
            irr["wavelengths"] = list(DEFAULTS.wavelengths) if irr["psd"] != "fra" else [1.524, 304.8]
        return _drop_none(data)


def _drop_none(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    return d


_KEYS = model_keys(RunConfig, BridgeConfig, TrainConfig, IrregularityConfig, AnalysisConfig, StatisticsConfig)


def config_from_dict(data: dict, source: str = "config") -> RunConfig:
    """Validate a parsed TOML dict."""
    try:
        return RunConfig.model_validate(data)
    except ValidationError as exc:
        raise InputError(format_validation_error(exc, _KEYS, RunConfig), source) from None


def load_config(path: str | Path | None) -> RunConfig:
    """Read and validate a run TOML file (None: the built-in default)."""
    if path is None:
        return RunConfig()
    path = Path(path)
    data = read_toml(path, "config file")
    cfg = config_from_dict(data, str(path))
    base = path.resolve().parent
    # Relative file names are relative to the config file; they are stored absolute, so
    # the config.toml a run writes reproduces it from any working directory.
    updates: dict[str, BaseModel] = {}
    if cfg.train.file is not None and not Path(cfg.train.file).is_absolute():
        updates["train"] = cfg.train.model_copy(update={"file": str(base / cfg.train.file)})
    if cfg.irregularity.profile_file is not None and not Path(cfg.irregularity.profile_file).is_absolute():
        updates["irregularity"] = cfg.irregularity.model_copy(
            update={"profile_file": str(base / cfg.irregularity.profile_file)}
        )
    return cfg.model_copy(update=updates) if updates else cfg


#: Library arguments -> the run configuration's keys, for messages (InputError.keyed).
CONFIG_KEYS = {
    "time_step": "analysis.time_step",
    "wavelengths": "irregularity.wavelengths",
    "track_class": "irregularity.quality",
    "path": "irregularity.profile_file",
    "interpolation": "irregularity.interpolation",
    "name": "train.name",
    "n_profiles": "analysis.profiles",
    "harmonics": "irregularity.harmonics",
}


def build_run(cfg: RunConfig):
    """Objects for :func:`railbridge.simulate.simulate` from a validated config.

    As :func:`_build_run`, with library errors renamed to the configuration's keys.
    """
    try:
        return _build_run(cfg)
    except InputError as exc:
        raise exc.keyed(CONFIG_KEYS) from None


def _build_run(cfg: RunConfig):
    """Objects for :func:`railbridge.simulate.simulate` from a validated config.

    Returns ``(bridge, train, profiles, speeds, kwargs)``; raises InputError
    naming the key for anything the schema alone cannot check. With
    ``profiles = "auto"`` the ``profiles`` item is the :class:`Spectrum` to draw
    from (see :func:`railbridge.adaptive.simulate_adaptive`).
    """
    from .bridge import Bridge
    from .irregularity import fra_spectrum, german_spectrum, harmonic_profiles, read_profile_csv
    from .trains import get_train, load_train

    resolved = cfg.resolved()
    b = cfg.bridge
    bridge = Bridge(b.span, b.mass, b.frequency, b.damping, b.modes)
    train = load_train(cfg.train.file) if cfg.train.file else get_train(cfg.train.name or "railjet")
    irr, an = cfg.irregularity, cfg.analysis
    speeds = an.speed_values()
    run_cost(cfg, bridge, train, speeds)  # refuse what cannot fit before allocating anything
    amp = resolved["irregularity"]["amplitude"]
    if irr.psd != "none" and amp > 10.0:
        warn_caller(
            f"irregularity.amplitude: {amp:g} scales the profiles to {amp:g} times the "
            f"PSD's (a scale factor, 1 = the PSD itself)",
            ConfigWarning,
        )
    if irr.profile_file is not None:
        profiles = read_profile_csv(irr.profile_file, irr.interpolation)
        lo, hi = float(profiles.x[0]), float(profiles.x[-1])
        axles = train.axle_positions
        need_lo = -(an.approach + axles[-1] - axles[0])
        if lo > need_lo + 1e-9 or hi < bridge.span - 1e-9:
            raise InputError(
                f"irregularity.profile_file: {irr.profile_file}: covers x = {lo:g} .. {hi:g} m but "
                f"the train runs over {need_lo:g} .. {bridge.span:g} m (approach + train length)"
            )
        if irr.amplitude is not None:
            from .irregularity import TabulatedProfile

            profiles = TabulatedProfile(profiles.x, profiles.r * irr.amplitude, profiles.interpolation)
    elif irr.psd == "none" or an.profiles == 0:
        profiles = None
    else:
        wl = tuple(resolved["irregularity"]["wavelengths"])
        q = resolved["irregularity"]["quality"]
        spec = german_spectrum(q, wl) if irr.psd == "german" else fra_spectrum(int(q), wl)
        if an.profiles == "auto":
            if resolved["irregularity"]["amplitude"] != 1.0:
                raise InputError("irregularity.amplitude: not supported with profiles = 'auto'")
            return bridge, train, spec, speeds, _kwargs(cfg)
        harmonic = harmonic_profiles(spec, an.profiles, irr.harmonics, an.seed)
        if resolved["irregularity"]["amplitude"] != 1.0:
            harmonic = harmonic.scaled(resolved["irregularity"]["amplitude"])
        return bridge, train, harmonic, speeds, _kwargs(cfg)
    return bridge, train, profiles, speeds, _kwargs(cfg)


#: Above these a run is refused: it cannot fit in memory, or one analysis would take
#: more time steps than any train passage needs (10^9 steps of 0.1 ms is a day of travel).
MEMORY_FRACTION_LIMIT = 0.8
MAX_STEPS_PER_ANALYSIS = 1e9
#: Above these a run warns before it starts.
MEMORY_FRACTION_WARN = 0.25
SECONDS_WARN = 3600.0


def run_cost(cfg: RunConfig, bridge=None, train=None, speeds=None, workers: int | None = None) -> dict:
    """Memory and time the run of ``cfg`` needs (:func:`railbridge.simulate.estimate_cost`).

    Raises InputError, saying how big the run is, when it cannot fit in the memory this
    machine has available or an analysis would exceed ``MAX_STEPS_PER_ANALYSIS``; warns
    (ConfigWarning) above ``MEMORY_FRACTION_WARN`` of that memory or ``SECONDS_WARN``.
    The returned dict adds ``available_bytes``.
    """
    from .simulate import available_memory, estimate_cost

    if bridge is None or train is None or speeds is None:
        from .bridge import Bridge
        from .trains import get_train, load_train

        b = cfg.bridge
        bridge = Bridge(b.span, b.mass, b.frequency, b.damping, b.modes)
        train = load_train(cfg.train.file) if cfg.train.file else get_train(cfg.train.name or "railjet")
        speeds = cfg.analysis.speed_values()
    irr, an = cfg.irregularity, cfg.analysis
    random = irr.psd != "none" and an.profiles != 0 and irr.profile_file is None
    n_prof = (an.max_profiles if an.profiles == "auto" else int(an.profiles)) if random else 0
    wl = cfg.resolved()["irregularity"]["wavelengths"]
    lam = float(wl[0]) if random else (0.02 if irr.profile_file is not None else 0.0)
    cost = estimate_cost(
        bridge,
        train,
        speeds,
        n_prof,
        harmonics=irr.harmonics if random else 0,
        shortest_wavelength=lam,
        time_step=an.time_step,
        steps_per_period=an.steps_per_period,
        integrator=an.integrator,
        model=cfg.train.model,
        approach=an.approach,
        free_vibration=an.free_vibration,
        workers=workers,
    )
    # The bootstrap holds K resample counts over N0 profiles (float64) a few times over.
    cost["memory_bytes"] = max(cost["memory_bytes"], 24.0 * cfg.statistics.resamples * n_prof)
    avail = available_memory()
    cost["available_bytes"] = avail
    gib = cost["memory_bytes"] / 2**30
    size = (
        f"{len(speeds)} speeds x {n_prof} profiles + reference, {cost['time_steps']:.3g} time "
        f"steps, about {gib:.3g} GiB"
    )
    per_analysis = cost["time_steps"] / len(speeds)
    if not per_analysis <= MAX_STEPS_PER_ANALYSIS:
        raise InputError(
            f"analysis.time_step: {per_analysis:.3g} time steps per speed "
            f"(at most {MAX_STEPS_PER_ANALYSIS:.0e}); use time_step = 'auto'"
        )
    if not cost["memory_bytes"] <= MEMORY_FRACTION_LIMIT * avail:
        raise InputError(
            f"analysis.profiles: the run needs {size} of memory but this machine "
            f"has {avail / 2**30:.3g} GiB available; use fewer profiles, "
            f"harmonics or speeds"
        )
    if cost["memory_bytes"] > MEMORY_FRACTION_WARN * avail:
        warn_caller(
            f"the run needs about {gib:.3g} GiB of the {avail / 2**30:.3g} GiB available ({size})",
            ConfigWarning,
        )
    if cost["seconds"] > SECONDS_WARN:
        warn_caller(
            f"the run is estimated at {cost['seconds'] / 3600:.3g} h on this machine ({size})",
            ConfigWarning,
        )
    return cost


def analysis_options(cfg: RunConfig) -> AnalysisOptions:
    """The :class:`railbridge.options.AnalysisOptions` a run configuration sets."""
    an = cfg.analysis
    wl = cfg.resolved()["irregularity"]["wavelengths"]
    return AnalysisOptions(
        model=cfg.train.model,
        integrator=an.integrator,
        time_step=an.time_step,
        steps_per_period=an.steps_per_period,
        approach=an.approach,
        free_vibration=an.free_vibration,
        points=an.points,
        harmonics=cfg.irregularity.harmonics,
        wavelengths=(float(wl[0]), float(wl[1])),
        seed=an.seed,
    )


def _kwargs(cfg: RunConfig) -> dict:
    return analysis_options(cfg).simulate_kwargs()


# --------------------------------------------------------------------------------------
# Study files (railbridge study run STUDY.toml)


class GridConfig(_Strict):
    """``[grid]`` of a study: spans [m], frequencies, masses, damping laws, qualities."""

    spans: Annotated[Annotated[list[Span], Field(min_length=1)] | None, Unit("m")] = None
    frequencies: Annotated[
        Annotated[int, Field(ge=1, le=1000)] | list[Frequency] | None, Unit("Hz or count")
    ] = None
    masses: Annotated[Annotated[int, Field(ge=1, le=1000)] | None, Unit("count")] = None
    mass_per_length_min: Annotated[tuple[float, float] | None, Unit("kg/m: a + b L")] = None
    mass_per_length_max: Annotated[tuple[float, float] | None, Unit("kg/m: a + b L")] = None
    damping: list[Literal["steel", "prestressed", "reinforced"]] | None = Field(None, min_length=1)
    additional_damping: bool | None = None
    qualities: Annotated[list[Annotated[float, Field(ge=0, le=1)]] | None, Unit("a in [0, 1]")] = Field(
        None, min_length=1
    )
    shared_phases: bool | None = None

    @field_validator("spans", mode="before")
    @classmethod
    def _range(cls, v: Any) -> Any:
        if isinstance(v, dict):
            for key in ("start", "stop", "step"):
                if isinstance(v.get(key), bool | str):  # float() would read true as 1 m
                    wrong = NotANumber(v[key])
                    raise ValueError(f"spans.{key} should be {wrong.expected()} (got {wrong!r})")
            try:
                start, stop, step = float(v["start"]), float(v["stop"]), float(v["step"])
            except (KeyError, TypeError, ValueError):
                raise ValueError("spans as a table needs numeric start, stop, step [m]") from None
            if not all(map(math.isfinite, (start, stop, step))) or step <= 0 or stop < start:
                raise ValueError("spans: need finite start, stop, step with step > 0 and stop >= start [m]")
            n = int(round((stop - start) / step)) + 1
            if n > MAX_SPANS:
                # Counted before the list is made: 1e9 spans ran out of memory first.
                raise ValueError(f"{n} spans from this table; at most {MAX_SPANS} [m]")
            # 12 significant digits drop the float noise of start + k step (500.00100000000003).
            return [float(f"{start + k * step:.12g}") for k in range(n)]
        return v


class StudyAnalysisConfig(_Strict):
    """``[analysis]`` of a study."""

    speeds: Annotated[SpeedRange | Annotated[list[Speed], Field(min_length=1)] | None, Unit("m/s")] = None
    profiles: Annotated[Annotated[int, Field(ge=2, le=1_000_000)] | None, Unit("count")] = None
    seed: Annotated[Annotated[int, Field(ge=0)] | None, Unit("integer >= 0")] = None
    modes: Annotated[Annotated[int, Field(ge=1, le=50)] | None, Unit("count")] = None
    steps_per_period: Annotated[Annotated[int, Field(ge=4, le=10000)] | None, Unit("count")] = None
    integrator: Literal["newmark", "exact-modal"] | None = None
    approach: Annotated[NonNeg | None, Unit("m")] = None
    free_vibration: Annotated[NonNeg | None, Unit("s")] = None
    points: Annotated[Annotated[int, Field(ge=3, le=10001)] | None, Unit("count")] = None

    @field_validator("speeds", mode="after")
    @classmethod
    def _speeds(cls, v: Any) -> Any:
        return _speed_list(v)


class ExecutionConfig(_Strict):
    """``[execution]`` of a study: how it is run and stored, not what it computes."""

    #: bridges per Dask task (checked by the study: an integer >= 1)
    task_systems: Annotated[int | None, Unit("count")] = None
    store_peaks: bool | None = None


class StudyConfig(_Strict):
    """A study file. ``preset`` picks a built-in study to start from; every other key overrides."""

    name: str | None = None
    description: str | None = None
    preset: Literal["paper", "convergence", "quick"] | None = None
    grid: GridConfig = GridConfig()
    train: TrainConfig = TrainConfig(name=None)
    irregularity: IrregularityConfig = IrregularityConfig()
    analysis: StudyAnalysisConfig = StudyAnalysisConfig()
    statistics: StatisticsConfig | None = None
    execution: ExecutionConfig = ExecutionConfig()

    def to_spec(self):
        """The :class:`railbridge.study.StudySpec` this file defines."""
        import dataclasses

        from .study import StudySpec, preset

        base = preset(self.preset) if self.preset else StudySpec(name=self.name or "study", spans=(30.0,))
        upd: dict[str, Any] = {}
        if self.name:
            upd["name"] = self.name
        if self.description:
            upd["description"] = self.description
        g = self.grid
        if g.spans is not None:
            upd["spans"] = tuple(float(x) for x in g.spans)
        if isinstance(g.frequencies, int):
            upd["n_frequencies"], upd["frequencies"] = g.frequencies, None
        elif g.frequencies is not None:
            upd["frequencies"] = tuple(float(x) for x in g.frequencies)
        if g.masses is not None:
            upd["n_masses"] = g.masses
        if g.mass_per_length_min is not None:
            upd["mass_min"] = tuple(g.mass_per_length_min)
        if g.mass_per_length_max is not None:
            upd["mass_max"] = tuple(g.mass_per_length_max)
        if g.damping is not None:
            upd["damping"] = tuple(g.damping)
        if g.additional_damping is not None:
            upd["additional_damping"] = g.additional_damping
        if g.qualities is not None:
            upd["qualities"] = tuple(float(q) for q in g.qualities)
        if g.shared_phases is not None:
            upd["shared_phases"] = g.shared_phases
        if self.train.file is not None:
            raise InputError("train.file: studies use built-in trains (train.name)")
        if self.train.name is not None:
            from .trains import get_train

            get_train(self.train.name)  # validates the name
            upd["train"] = self.train.name
        upd["model"] = self.train.model
        irr = self.irregularity
        if irr.psd != "german" or irr.profile_file is not None:
            raise InputError("irregularity: studies use the German PSD with qualities from [grid]")
        if "harmonics" in irr.model_fields_set:
            upd["harmonics"] = irr.harmonics
        if irr.wavelengths is not None:
            upd["wavelengths"] = tuple(irr.wavelengths)
        an = self.analysis
        if an.speeds is not None:
            upd["speeds"] = tuple(AnalysisConfig(speeds=an.speeds).speed_values())
        for key in (
            "profiles",
            "seed",
            "modes",
            "steps_per_period",
            "integrator",
            "approach",
            "free_vibration",
            "points",
        ):
            if getattr(an, key) is not None:
                upd[key] = getattr(an, key)
        if self.statistics is not None:
            upd["resamples"] = self.statistics.resamples
            upd["pf"] = self.statistics.pf
        for key, val in self.execution.model_dump(exclude_none=True).items():
            upd[key] = val
        spec = dataclasses.replace(base, **upd)  # StudySpec refuses a grid with a mass <= 0
        if self.preset and not self.description:
            # The preset's own description counts the preset's grid: say what this file changed.
            changed = [
                f"{f.name} = {getattr(spec, f.name)!r}"
                for f in dataclasses.fields(spec)
                if f.name not in ("name", "description", "task_systems")
                and getattr(spec, f.name) != getattr(base, f.name)
            ]
            if changed:
                text = f"the {self.preset} preset with {', '.join(changed)}; the preset: {base.description}"
                spec = dataclasses.replace(spec, description=text)
        return spec


#: StudySpec's fields -> a study file's keys, for messages (InputError.keyed).
STUDY_KEYS = {"profiles": "analysis.profiles", "task_systems": "execution.task_systems"}

_STUDY_KEYS = model_keys(
    StudyConfig, GridConfig, StudyAnalysisConfig, TrainConfig, IrregularityConfig, StatisticsConfig
)


def load_study(name_or_path: str | Path):
    """A study preset by name, or a study TOML file, as a StudySpec."""
    from .study import PRESETS, preset

    text = str(name_or_path)
    if text in PRESETS:
        return preset(text)
    path = Path(text)
    if not path.is_file():
        raise InputError(f"{text}: neither a study preset ({', '.join(PRESETS)}) nor a file")
    data = read_toml(path, "study file")
    try:
        cfg = StudyConfig.model_validate(data)
    except ValidationError as exc:
        raise InputError(format_validation_error(exc, _STUDY_KEYS, StudyConfig), path) from None
    try:
        return cfg.to_spec()
    except InputError as exc:
        raise exc.keyed({**CONFIG_KEYS, **STUDY_KEYS}).located(path) from None


# --------------------------------------------------------------------------------------
# railbridge assess BRIDGE.toml


class AssessBridgeConfig(_Strict):
    """``[bridge]`` of an assessment: give mass or mass_per_length, frequency or
    bending_stiffness, damping or structure (EN 1991-2 Table 6.6)."""

    span: Annotated[Span, Unit("m")]
    mass: Annotated[Pos | None, Unit("kg")] = None
    mass_per_length: Annotated[Pos | None, Unit("kg/m")] = None
    frequency: Annotated[Frequency | None, Unit("Hz")] = None
    bending_stiffness: Annotated[Pos | None, Unit("N m^2")] = None
    damping: Annotated[float | None, Field(ge=0, lt=1), Unit("ratio, 0.01 = 1 %")] = None
    structure: Literal["steel", "prestressed", "reinforced"] | None = None
    additional_damping: bool = True
    modes: Annotated[Annotated[int, Field(ge=1, le=50)] | Literal["auto"], Unit("count or 'auto'")] = "auto"
    lower_mass: Annotated[Pos | None, Unit("kg")] = None
    upper_mass: Annotated[Pos | None, Unit("kg")] = None

    @model_validator(mode="after")
    def _one_of_each(self) -> AssessBridgeConfig:
        for a, b in (
            ("mass", "mass_per_length"),
            ("frequency", "bending_stiffness"),
            ("damping", "structure"),
        ):
            given = [k for k in (a, b) if getattr(self, k) is not None]
            if len(given) != 1:
                raise ValueError(f"give exactly one of {a} and {b}")
        if self.lower_mass and self.upper_mass and self.lower_mass > self.upper_mass:
            raise ValueError("lower_mass is above upper_mass")
        return self


#: A line speed from 1 m/s (3.6 km/h; below it the speed grid, rounded to 1e-6 m/s, could
#: hold zero) up to 540 km/h (the analysis runs to 1.2 x that, 180 m/s).
LineSpeed = Annotated[float, Field(ge=1.0, le=150.0, allow_inf_nan=False)]
LineSpeedKmh = Annotated[float, Field(ge=3.6, le=540.0, allow_inf_nan=False)]


class LineConfig(_Strict):
    """``[line]``: the maximum line speed (``speed`` [m/s] or ``speed_kmh``) and the track."""

    speed: Annotated[LineSpeed | None, Unit("m/s")] = None
    speed_kmh: Annotated[LineSpeedKmh | None, Unit("km/h")] = None
    track: Literal["ballasted", "direct-fastening"] = "ballasted"

    @model_validator(mode="after")
    def _one_speed(self) -> LineConfig:
        if (self.speed is None) == (self.speed_kmh is None):
            raise ValueError("give the maximum line speed: speed [m/s] or speed_kmh [km/h] (one of them)")
        return self

    @property
    def speed_ms(self) -> float:
        return float(self.speed) if self.speed is not None else float(self.speed_kmh or 0.0) / 3.6


class AssessTrainsConfig(_Strict):
    """``[trains]``: the moving-force trains (default: HSLM-A1..A10 and every real train)
    and the train of the coupled Monte Carlo analysis ("none" to skip it)."""

    names: list[str] | None = None
    interaction: str = "railjet"


class AssessIrregularityConfig(_Strict):
    """``[irregularity]`` of an assessment: the German PSD's quality (paper §2.5), the
    number of random profiles and their seed."""

    quality: Annotated[float, Field(ge=0.0, le=1.0), Unit("a in [0, 1]")] = 1.0
    profiles: Annotated[int, Field(ge=20, le=5000), Unit("count")] = 150
    seed: Annotated[int, Field(ge=0), Unit("integer >= 0")] = 2019
    speed_step: Annotated[float, Field(ge=0.1, le=10.0, allow_inf_nan=False), Unit("m/s")] = 1.0


class AssessConfig(_Strict):
    """A whole assessment (``railbridge assess BRIDGE.toml``)."""

    bridge: AssessBridgeConfig
    line: LineConfig
    trains: AssessTrainsConfig = AssessTrainsConfig()
    irregularity: AssessIrregularityConfig = AssessIrregularityConfig()
    pf: Annotated[float, Field(gt=0, lt=0.5), Unit("probability")] = 1e-3


_ASSESS_KEYS = model_keys(
    AssessConfig, AssessBridgeConfig, LineConfig, AssessTrainsConfig, AssessIrregularityConfig
)


def load_assessment(path: str | Path) -> AssessConfig:
    """Read and validate an assessment TOML file."""
    path = Path(path)
    data = read_toml(path, "bridge file")
    try:
        return AssessConfig.model_validate(data)
    except ValidationError as exc:
        raise InputError(format_validation_error(exc, _ASSESS_KEYS, AssessConfig), path) from None


def assessment_arguments(cfg: AssessConfig) -> dict:
    """The keyword arguments of :func:`railbridge.assess.assess` (with ``bridge``)."""
    from .bridge import Bridge
    from .eurocode import damping_lower_limit, modes_required
    from .trains import get_train

    b = cfg.bridge
    mass = b.mass if b.mass is not None else float(b.mass_per_length or 0.0) * b.span
    damping = b.damping if b.damping is not None else float(damping_lower_limit(b.span, b.structure or ""))
    if b.frequency is not None:
        bridge = Bridge(b.span, mass, b.frequency, damping, 1)
    else:
        bridge = Bridge.from_stiffness(b.span, mass, float(b.bending_stiffness or 0.0), damping, 1)
    modes = modes_required(bridge.frequency) if b.modes == "auto" else int(b.modes)
    bridge = dataclasses.replace(bridge, modes=modes)
    trains = cfg.trains.names
    for k, name in enumerate(trains or []):
        try:
            get_train(name)
        except InputError as exc:
            raise InputError(exc.message, key=f"trains.names[{k}]") from None
    interaction = None if cfg.trains.interaction.lower() == "none" else cfg.trains.interaction
    if interaction is not None:
        try:
            get_train(interaction)
        except InputError as exc:
            raise InputError(exc.message, key="trains.interaction") from None
    return {
        "bridge": bridge,
        "line_speed": cfg.line.speed_ms,
        "track": cfg.line.track,
        "trains": trains,
        "additional_damping": b.additional_damping,
        "lower_mass": b.lower_mass,
        "upper_mass": b.upper_mass,
        "interaction_train": interaction,
        "quality": cfg.irregularity.quality,
        "profiles": cfg.irregularity.profiles,
        "seed": cfg.irregularity.seed,
        "pf": cfg.pf,
        "interaction_step": cfg.irregularity.speed_step,
    }
