"""Parametric studies: the bridge grid, Dask execution and a resumable Zarr store.

A study is a grid of bridge-train systems (span x frequency x mass x damping x
rail quality), each run over the same speeds with the same profiles. One store
holds everything, with dimensions (span, frequency, mass, damping, quality,
speed[, profile]); ``frequency`` and ``mass`` are indices whose values depend
on the span (``frequency_value(span, frequency)`` [Hz], ``mass_value`` [kg]).

Execution is a Dask distributed cluster (a LocalCluster by default). A task is
a fixed group of systems; it computes them and writes its own region of the
store, then sets the systems' ``done`` flags. A region is marked done only
after its data are written, so a killed run leaves at worst regions without a
flag, which a resumed run recomputes. A chunk lost from disk reads back as its
fill value (NaN, or INT_FILL for the integer sample sizes), which ``verify_store``
reports; ``check_store`` refuses, in one line, anything that is not an intact study
store of this format. Each profile's random stream depends on (study seed, quality,
profile index) only: results do not depend on worker count, task order or task size,
and every system sees the same profiles (common random numbers).
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from . import __version__
from .bridge import Bridge
from .errors import InputError
from .eurocode import additional_damping, damping_lower_limit, frequency_lower, frequency_upper
from .irregularity import german_spectrum, harmonic_profiles
from .simulate import simulate
from .statistics import MIN_BOOTSTRAP_PROFILES, SLOPE_LIMITS, analyse
from .system import auto_time_step, build_system
from .trains import get_train

__all__ = [
    "StudySpec",
    "System",
    "PRESETS",
    "preset",
    "systems",
    "create_store",
    "run_system",
    "run_study",
    "study_status",
    "plan",
    "STORE_FORMAT",
    "MIN_PROFILES",
    "INT_FILL",
    "NOT_ESTIMABLE",
    "StoreError",
    "StoreLockedError",
    "check_store",
    "verify_store",
]


class StoreError(ValueError):
    """A path that is not a railbridge study store of this format, or a damaged one.

    The message is one line: the store, then what is wrong with it.
    """


class StoreLockedError(RuntimeError):
    """Another live run is writing the store."""


#: A lock whose heartbeat is older than this is stale even if its host is another machine [s].
STALE_LOCK_SECONDS = 600.0
HEARTBEAT_SECONDS = 30.0


def _lock_path(path: Path) -> Path:
    return path.with_name(path.name + ".lock")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def acquire_lock(path: Path) -> Path:
    """Take the store's lock file, or raise StoreLockedError if a live run holds it.

    Stale-lock rule: a lock is stale if it was written on this host by a process
    that no longer exists, or if its heartbeat is older than STALE_LOCK_SECONDS.
    """
    import socket

    lock = _lock_path(path)
    me = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.time(),
          "heartbeat": time.time()}
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                other = json.loads(lock.read_text() or "{}")
            except (OSError, ValueError):
                other = {}
            same_host = other.get("host") == me["host"]
            dead = same_host and not _pid_alive(int(other.get("pid", -1)))
            old = time.time() - float(other.get("heartbeat", 0)) > STALE_LOCK_SECONDS
            if dead or old:
                lock.unlink(missing_ok=True)
                continue
            raise StoreLockedError(
                f"{path}: another run (pid {other.get('pid')} on {other.get('host')}) is writing "
                f"this store; lock file {lock}") from None
        with os.fdopen(fd, "w") as fh:
            json.dump(me, fh)
        return lock
    raise StoreLockedError(f"{path}: cannot take the lock {lock}")


def _heartbeat(lock: Path, stop) -> None:
    while not stop.wait(HEARTBEAT_SECONDS):
        try:
            data = json.loads(lock.read_text())
            data["heartbeat"] = time.time()
            lock.write_text(json.dumps(data))
        except (OSError, ValueError):
            return


#: Version of the store layout and of the numerical defaults behind it; a store of another
#: format is refused. 2: exact-modal at 16 steps per period (was 25), sub-steps at the
#: support crossings, peaks refined between samples. 3: fill values that tell a missing
#: chunk from data (INT_FILL), NOT_ESTIMABLE sample sizes instead of a default fit
#: exponent, at least MIN_PROFILES profiles; a format-2 store cannot be resumed without
#: mixing the two rules, nor verified for lost integer chunks.
STORE_FORMAT = 3
GRID_DIMS = ("span", "frequency", "mass", "damping", "quality")
#: Room for a system's numerical warnings (JSON list) in the store.
WARNING_CHARS = 1000
#: Fewest profiles per system: every system's bootstrap convergence fit (the store's
#: ``required_profiles_*``) needs :data:`railbridge.statistics.MIN_BOOTSTRAP_PROFILES`;
#: with fewer, :func:`railbridge.statistics.analyse` cannot estimate them at all.
MIN_PROFILES = MIN_BOOTSTRAP_PROFILES
#: Zarr fill value of the integer result variables (``required_profiles_*``): a required
#: sample size is never negative (0 at the least), so -1 cannot be mistaken for data and a
#: chunk that is missing on disk reads back as -1. Float variables read back NaN (their
#: fill value), which no finished region holds either. ``done`` and ``failed`` keep fill
#: value 0 on purpose: a lost flag then reads "not done", so the region is left out of the
#: figures and recomputed by a resumed run, which is the safe reading.
INT_FILL = -1
#: Stored in ``required_profiles_*`` where the statistics give NaN (the convergence fit
#: is not determined, e.g. no spread of the peaks): data, unlike INT_FILL.
NOT_ESTIMABLE = -2


def _count(value: object, name: str, minimum: int, why: str = "") -> int:
    """``value`` as an int >= ``minimum``, or an InputError naming ``name``."""
    ok = isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
    if not ok or value < minimum:  # type: ignore[operator]
        raise InputError(f"{name}: must be an integer >= {minimum}{why} (got {value!r}) [count]")
    return int(value)  # type: ignore[arg-type]


@dataclass(frozen=True)
class StudySpec:
    """A study definition (see the README for the TOML form).

    Masses: the paper's bridge catalogue (Doménech et al. 2014) is not available,
    so the mass per length bounds are *assumptions*, linear in span:
    ``mu_min(L) = a_min + b_min L`` and ``mu_max(L) = a_max + b_max L`` [kg/m],
    by default 10 + 0.4 L and 20 + 0.6 L t/m (the case-study bridge, 31.6 t/m
    at 30 m, lies inside [22, 38] t/m). ``n_masses`` values per span are evenly
    spaced between the bounds; likewise ``n_frequencies`` between the EN 1991-2
    lower and upper frequency limits, unless ``frequencies`` lists them
    explicitly (the same for every span).

    ``profiles`` must be at least :data:`MIN_PROFILES` and ``task_systems`` at least 1
    (an :class:`~railbridge.errors.InputError`, a ValueError, otherwise).
    """

    name: str
    spans: tuple[float, ...]
    n_frequencies: int = 5
    frequencies: tuple[float, ...] | None = None
    n_masses: int = 3
    mass_min: tuple[float, float] = (10e3, 0.4e3)
    mass_max: tuple[float, float] = (20e3, 0.6e3)
    damping: tuple[str, ...] = ("steel", "prestressed", "reinforced")
    additional_damping: bool = False
    qualities: tuple[float, ...] = (0.0, 0.5, 1.0)
    train: str = "railjet"
    model: str = "interaction"
    speeds: tuple[float, ...] = tuple(float(v) for v in range(10, 91))
    profiles: int = 150
    seed: int = 2019
    harmonics: int = 1000
    wavelengths: tuple[float, float] = (2.0, 100.0)
    modes: int = 5
    approach: float = 10.0
    free_vibration: float = 1.0
    points: int = 61
    steps_per_period: int | None = None
    integrator: str = "exact-modal"
    resamples: int = 2000
    pf: float = 1e-3
    task_systems: int = 1
    store_peaks: bool = True
    description: str = ""

    def __post_init__(self) -> None:
        # Refused here, when the study is defined, rather than by a worker hours into a run.
        _count(self.profiles, "profiles", MIN_PROFILES,
               " for the bootstrap convergence fit of the required sample sizes")
        _count(self.task_systems, "task_systems", 1, " (systems per Dask task)")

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
        for key in ("spans", "qualities", "damping", "speeds", "mass_min", "mass_max",
                    "wavelengths"):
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


def mass_values(spec: StudySpec, span: float) -> np.ndarray:
    """Total bridge masses of one span [kg]."""
    lo = (spec.mass_min[0] + spec.mass_min[1] * span) * span
    hi = (spec.mass_max[0] + spec.mass_max[1] * span) * span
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
                        out.append(System((i, j, k, d, q), float(span), float(f), float(m), z,
                                          float(a)))
    return out


# --------------------------------------------------------------------------------------
# Presets

def _paper() -> StudySpec:
    return StudySpec(
        name="paper",
        spans=tuple(10.0 + 2.5 * k for k in range(9)),
        description="Paper §3.3/§4.1 main grid: 9 spans x 5 frequencies x 3 masses x 3 damping "
                    "laws x 3 rail qualities = 1215 systems x 150 profiles x 81 speeds")


def _convergence() -> StudySpec:
    return StudySpec(
        name="convergence", spans=(10.0, 20.0, 30.0), n_frequencies=3, profiles=1000,
        description="Paper §3.3 convergence study: 3 spans x 3 frequencies x 3 masses x 3 damping "
                    "laws x 3 qualities = 243 systems x 1000 profiles x 81 speeds")


def _quick() -> StudySpec:
    return StudySpec(
        name="quick", spans=(10.0, 20.0, 30.0), n_frequencies=2, n_masses=1,
        damping=("prestressed",), qualities=(0.5, 1.0),
        speeds=tuple(float(v) for v in range(20, 91, 5)), profiles=40, harmonics=500,
        resamples=500,
        description="A small grid for a first look and for CI: 3 spans x 2 frequencies x 1 mass "
                    "x 1 damping law x 2 qualities = 12 systems x 40 profiles x 15 speeds")


PRESETS: dict[str, Callable[[], StudySpec]] = {"paper": _paper, "convergence": _convergence,
                                               "quick": _quick}


def preset(name: str) -> StudySpec:
    """A built-in study preset: ``paper``, ``convergence`` or ``quick``."""
    if name not in PRESETS:
        raise KeyError(name)
    return PRESETS[name]()


# --------------------------------------------------------------------------------------
# The store


def _coords(spec: StudySpec) -> dict:
    sy = systems(spec)
    shape = spec.shape
    fv = np.zeros(shape[:2])
    mv = np.zeros((shape[0], shape[2]))
    dv = np.zeros((shape[0], shape[3]))
    for s in sy:
        i, j, k, d, _ = s.index
        fv[i, j], mv[i, k], dv[i, d] = s.frequency, s.mass, s.damping
    return {
        "span": ("span", np.asarray(spec.spans, float), {"units": "m"}),
        "frequency": ("frequency", np.arange(shape[1]), {"long_name": "frequency index"}),
        "mass": ("mass", np.arange(shape[2]), {"long_name": "mass index"}),
        "damping": ("damping", list(spec.damping), {"long_name": "EN 1991-2 Table 6.6 law"}),
        "quality": ("quality", np.asarray(spec.qualities, float),
                    {"long_name": "rail quality a (0 good, 1 poor)"}),
        "speed": ("speed", np.asarray(spec.speeds, float), {"units": "m/s"}),
        "profile": ("profile", np.arange(spec.profiles)),
        "slope_limit": ("slope_limit", np.asarray(SLOPE_LIMITS, float)),
        "frequency_value": (("span", "frequency"), fv, {"units": "Hz"}),
        "mass_value": (("span", "mass"), mv, {"units": "kg"}),
        "damping_value": (("span", "damping"), dv, {"units": "1"}),
    }


_SPEED_VARS = [f"{s}_{q}" for q in ("deflection", "acceleration")
               for s in ("mean", "std", "q95", "reference", "mean_amplification",
                         "std_amplification", "q95_amplification", "chi_sls")] + ["time_step"]
_REQ_VARS = [f"required_profiles_{s}_{q}" for q in ("deflection", "acceleration")
             for s in ("mean", "std")]
_PEAK_VARS = ["peak_deflection", "peak_acceleration"]


def _template(spec: StudySpec) -> xr.Dataset:
    import dask.array as da

    shape = spec.shape
    g = GRID_DIMS
    ns, npf, nl = len(spec.speeds), spec.profiles, len(SLOPE_LIMITS)
    chunks1 = (1,) * 5
    data = {}
    for name in _SPEED_VARS:
        data[name] = ((*g, "speed"), da.full((*shape, ns), np.nan, chunks=(*chunks1, ns)))
    for name in _REQ_VARS:
        data[name] = ((*g, "speed", "slope_limit"),
                      da.full((*shape, ns, nl), -1, dtype=np.int64, chunks=(*chunks1, ns, nl)))
    if spec.store_peaks:
        for name in _PEAK_VARS:
            data[name] = ((*g, "speed", "profile"),
                          da.full((*shape, ns, npf), np.nan, chunks=(*chunks1, ns, npf)))
    data["warnings"] = (g, da.full(shape, "", dtype=f"<U{WARNING_CHARS}", chunks=chunks1))
    data["done"] = (g, da.zeros(shape, dtype=np.int8, chunks=chunks1))
    data["failed"] = (g, da.zeros(shape, dtype=np.int8, chunks=chunks1))
    data["task_seconds"] = (g, da.full(shape, np.nan, chunks=chunks1))
    units = {"deflection": "m", "acceleration": "m/s^2"}
    ds = xr.Dataset(data, coords=_coords(spec))
    for name in ds.data_vars:
        for q, u in units.items():
            if name.endswith(q) and not any(t in name for t in ("amplification", "chi_sls",
                                                                  "required")):
                ds[name].attrs["units"] = u
    # The template's values are never written (create_store uses compute=False): what a
    # region not yet written - or a chunk lost from disk - reads back as is the Zarr fill
    # value, set here explicitly rather than left to xarray's defaults (see INT_FILL).
    for name in ds.data_vars:
        if ds[name].dtype.kind == "f":
            ds[name].encoding["_FillValue"] = np.nan
    for name in _REQ_VARS:
        ds[name].encoding["_FillValue"] = INT_FILL
    ds.attrs.update(study=spec.to_json(), railbridge_version=__version__,
                    store_format=STORE_FORMAT, seed=spec.seed, complete=0,
                    seeds="profile k of quality q: SeedSequence(seed, spawn_key=(q_index, k))")
    return ds


def create_store(spec: StudySpec, path: str | Path) -> None:
    """Create an empty store (all regions not done) for a study."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        _template(spec).to_zarr(path, mode="w-", compute=False, consolidated=False, zarr_format=2)


def open_store(path: str | Path) -> xr.Dataset:
    """The store as a lazy Dataset, without checks (see :func:`check_store`).

    Fill values are not masked, so integer variables keep their dtype and a missing
    chunk of one reads as ``INT_FILL``; floats read NaN either way.
    """
    return xr.open_zarr(path, consolidated=False, mask_and_scale=False)


def _why(exc: BaseException) -> str:
    """An exception as a short single line, for a message about the store."""
    text = " ".join(str(exc).split()) or "no detail"
    return f"{type(exc).__name__}: {text[:200]}"


def _expected_vars(spec: StudySpec) -> dict[str, tuple[tuple[str, ...], str]]:
    """Every data variable a store of ``spec`` holds: its dimensions and dtype kind."""
    g = GRID_DIMS
    out = {n: ((*g, "speed"), "f") for n in _SPEED_VARS}
    out.update({n: ((*g, "speed", "slope_limit"), "i") for n in _REQ_VARS})
    if spec.store_peaks:
        out.update({n: ((*g, "speed", "profile"), "f") for n in _PEAK_VARS})
    out.update(warnings=(g, "U"), done=(g, "i"), failed=(g, "i"), task_seconds=(g, "f"))
    return out


def _read(ds: xr.Dataset, name: str, path: str | Path) -> np.ndarray:
    """All values of one variable, or a StoreError naming it (a damaged chunk).

    The variable is loaded in place, so reading it again costs nothing.
    """
    try:
        return np.asarray(ds.variables[name].load().values)
    except Exception as exc:  # noqa: BLE001 - zarr and its codecs raise many types on bad bytes
        raise StoreError(f"{path}: variable '{name}' cannot be read, a chunk is damaged "
                         f"({_why(exc)})") from None


def _same_values(stored: np.ndarray, expected: np.ndarray) -> bool:
    """Stored coordinate values equal those the study defines (floats to rounding)."""
    if stored.shape != expected.shape:
        return False
    if stored.dtype.kind == "f" and expected.dtype.kind in "fiu":
        # Grid values come from linspace and power laws: another machine's libm may
        # differ in the last bit, which is not damage.
        return bool(np.allclose(stored, expected, rtol=1e-12, atol=0.0))
    return bool(np.array_equal(stored, expected))


def _open_checked(path: str | Path) -> tuple[xr.Dataset, StudySpec]:
    """Open a store and check it against the study it records (see :func:`check_store`)."""
    path = Path(path)
    not_study = f"{path}: not a railbridge study store"
    if not path.exists():
        raise StoreError(f"{path}: no such store")
    if not path.is_dir():
        raise StoreError(f"{not_study}: a file, not a Zarr folder")
    if not any(path.iterdir()):
        raise StoreError(f"{not_study}: an empty folder")
    if not (path / ".zgroup").is_file() and not (path / "zarr.json").is_file():
        raise StoreError(f"{not_study}: a folder without Zarr group metadata (.zgroup)")
    try:
        with warnings.catch_warnings():
            # zarr warns about, then skips, a folder whose array metadata were deleted; the
            # variable is then reported missing below, in one line.
            warnings.simplefilter("ignore")
            ds = open_store(path)
    except Exception as exc:  # noqa: BLE001 - any unreadable metadata is a damaged store
        raise StoreError(f"{not_study}, or a damaged one: cannot open it as Zarr "
                         f"({_why(exc)})") from None
    attrs = ds.attrs
    if "study" not in attrs and "store_format" not in attrs:
        raise StoreError(f"{not_study}: it has no 'study' or 'store_format' attribute (the "
                         "results.zarr of a single `railbridge run` is not a study store)")
    if "store_format" not in attrs:
        raise StoreError(f"{path}: store attribute 'store_format' is missing")
    fmt = attrs["store_format"]
    if not isinstance(fmt, int | np.integer) or isinstance(fmt, bool | np.bool_):
        raise StoreError(f"{path}: store attribute 'store_format' is not an integer "
                         f"(got {fmt!r:.60})")
    if fmt != STORE_FORMAT:
        raise StoreError(f"{path}: store format {fmt} written by railbridge "
                         f"{attrs.get('railbridge_version', '?')}; this version reads format "
                         f"{STORE_FORMAT}: re-run the study into a new store")
    text = attrs.get("study")
    if text is None:
        raise StoreError(f"{path}: store attribute 'study' is missing")
    if not isinstance(text, str):
        raise StoreError(f"{path}: store attribute 'study' is not a string (got "
                         f"{type(text).__name__})")
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise StoreError(f"{path}: store attribute 'study' is not valid JSON ({_why(exc)})"
                         ) from None
    if not isinstance(data, dict):
        raise StoreError(f"{path}: store attribute 'study' is not a JSON object")
    try:
        spec = StudySpec.from_json(text)
        coords = _coords(spec)  # evaluates every grid value: wrong types fail here
    except Exception as exc:  # noqa: BLE001 - arbitrary JSON can fail in many ways
        raise StoreError(f"{path}: store attribute 'study' is not a valid study definition "
                         f"({_why(exc)})") from None
    for name, (dims, values, *_) in coords.items():
        if name not in ds.variables:
            raise StoreError(f"{path}: coordinate '{name}' is missing")
        if ds[name].dims != (dims if isinstance(dims, tuple) else (dims,)):
            raise StoreError(f"{path}: coordinate '{name}' has dimensions {ds[name].dims}")
        if not _same_values(_read(ds, name, path), np.asarray(values)):
            raise StoreError(f"{path}: coordinate '{name}' does not match the study recorded "
                             "in the store")
    for name, (dims, kind) in _expected_vars(spec).items():
        if name not in ds.data_vars:
            raise StoreError(f"{path}: variable '{name}' is missing")
        if ds[name].dims != dims:
            raise StoreError(f"{path}: variable '{name}' has dimensions {ds[name].dims}, "
                             f"expected {dims}")
        if ds[name].dtype.kind != kind:
            raise StoreError(f"{path}: variable '{name}' has dtype {ds[name].dtype}")
    for name in ("done", "failed"):
        if not np.isin(_read(ds, name, path), (0, 1)).all():
            raise StoreError(f"{path}: variable '{name}' holds values other than 0 and 1")
    _read(ds, "task_seconds", path)
    return ds, spec


def check_store(path: str | Path, *, load: bool = False) -> xr.Dataset:
    """Open a study store, checking that it is one of this format and undamaged in structure.

    Checks: a Zarr folder; the ``store_format`` and ``study`` attributes (an integer equal
    to :data:`STORE_FORMAT`, a valid study definition in JSON); every coordinate equal to
    the one the study defines; every variable present with its dimensions and dtype; the
    per-system ``done``, ``failed`` and ``task_seconds`` readable, the flags 0 or 1. The
    results themselves are checked by :func:`verify_store`.

    Parameters
    ----------
    path : str or Path
        The study store.
    load : bool
        Also read every variable into memory (for figures), so a damaged chunk raises a
        StoreError naming its variable rather than a codec error later.

    Returns
    -------
    xarray.Dataset
        The store (lazy unless ``load``), opened like :func:`open_store`.

    Raises
    ------
    StoreError
        A ValueError with a one-line message naming the store and what is wrong.
    """
    ds, _ = _open_checked(path)
    if load:
        for name in ds.variables:
            _read(ds, str(name), path)  # one variable at a time, to name a damaged one
    return ds


def store_spec(path: str | Path) -> StudySpec:
    """The study definition recorded in a store (see :func:`check_store` for the checks).

    Raises
    ------
    StoreError
        Not a study store, another store format, or a damaged one.
    """
    return _open_checked(path)[1]


# --------------------------------------------------------------------------------------
# Running


def run_system(spec: StudySpec, system: System, workers: int = 1) -> xr.Dataset:
    """Simulate one system and reduce it to the store's variables (one region)."""
    bridge = system.bridge(spec.modes)
    train = get_train(spec.train)
    q_index = system.index[4]
    spectrum = german_spectrum(system.quality, spec.wavelengths)
    seed = np.random.SeedSequence(spec.seed, spawn_key=(q_index,))
    profiles = harmonic_profiles(spectrum, spec.profiles, spec.harmonics, seed)
    ds = simulate(bridge, train, list(spec.speeds), profiles, model=spec.model,
                  steps_per_period=spec.steps_per_period, approach=spec.approach,
                  free_vibration=spec.free_vibration, points=spec.points, workers=workers,
                  integrator=spec.integrator)
    stats = analyse(ds, pf=spec.pf, resamples=spec.resamples, seed=spec.seed)
    out = {}
    for name in _SPEED_VARS:
        out[name] = ds[name] if name == "time_step" else stats[name]
    for name in _REQ_VARS:
        # NaN (not estimable) cast to int64 would be an arbitrary negative number.
        req = stats[name]
        out[name] = req.fillna(NOT_ESTIMABLE).astype(np.int64)
    if spec.store_peaks:
        for name in _PEAK_VARS:
            out[name] = ds[name]
    note = ds.attrs.get("warnings", "[]")
    note = note if len(note) <= WARNING_CHARS else note[:WARNING_CHARS - 5] + '..."]'
    out["warnings"] = xr.DataArray(np.array(note, dtype=f"<U{WARNING_CHARS}"))
    res = xr.Dataset(out).drop_vars([c for c in ("profile", "speed", "slope_limit")
                                     if c in xr.Dataset(out).coords])
    return res.expand_dims({d: 1 for d in GRID_DIMS})


def _write_task(path: str, spec_json: str, indices: list[tuple[int, ...]],
                threads: int = 1) -> list[tuple]:
    """Dask task: compute some systems, write each region, then flag it done.

    ``threads`` runs a system's speeds in that many threads (the last tasks use every
    core, so a lone final task does not leave the other cores idle); results do not
    depend on it.
    """
    spec = StudySpec.from_json(spec_json)
    table = {s.index: s for s in systems(spec)}
    written = []
    for idx in indices:
        t0 = time.perf_counter()
        _inject_fault(tuple(idx))
        res = run_system(spec, table[tuple(idx)], workers=threads)
        region = {d: slice(i, i + 1) for d, i in zip(GRID_DIMS, idx, strict=True)}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            res.to_zarr(path, region={**region, "speed": slice(None), "profile": slice(None),
                                      "slope_limit": slice(None)} if spec.store_peaks else
                        {**region, "speed": slice(None), "slope_limit": slice(None)},
                        consolidated=False)
            _fsync_tree(Path(path))
            flags = xr.Dataset({"done": (GRID_DIMS, np.ones((1,) * 5, np.int8)),
                                "task_seconds": (GRID_DIMS, np.full((1,) * 5,
                                                                    time.perf_counter() - t0))})
            flags.to_zarr(path, region=region, consolidated=False)
        written.append(tuple(idx))
    return written


def _inject_fault(idx: tuple[int, ...]) -> None:
    """Fault injection for the fault tests, driven by ``RAILBRIDGE_FAULT_INJECT``.

    ``kill-once:MARKER``: the worker process kills itself (SIGKILL) the first time
    (when MARKER does not exist yet). ``oserror:i,j,k,d,q``: writing that system
    fails with ENOSPC ("No space left on device"). Unset in normal use.
    """
    spec = os.environ.get("RAILBRIDGE_FAULT_INJECT", "")
    if not spec:
        return
    kind, _, arg = spec.partition(":")
    if kind == "kill-once":
        marker = Path(arg)
        if not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), 9)
    elif kind == "oserror" and tuple(int(x) for x in arg.split(",")) == tuple(idx):
        import errno

        raise OSError(errno.ENOSPC, "No space left on device (injected)")


def _fsync_tree(path: Path) -> None:
    """Flush the store's files to disk so a done flag never precedes its data."""
    if os.name != "posix":
        return
    try:
        fd = os.open(path, os.O_RDONLY)
        os.fsync(fd)
        os.close(fd)
    except OSError:
        pass
    os.sync()


def pending(path: str | Path) -> list[tuple[int, ...]]:
    """Grid indices of the systems not yet done."""
    done = open_store(path)["done"].values
    return [tuple(int(i) for i in idx) for idx in np.argwhere(done == 0)]


def run_study(spec: StudySpec, path: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, task_systems: int | None = None,
              progress: Callable[[int, int], None] | None = None) -> dict:
    """Create or resume a study store and run every system not yet done.

    Parameters
    ----------
    spec : StudySpec
    path : str or Path
        The Zarr store. An existing store must hold the same study definition.
    workers : int, optional
        LocalCluster worker processes (default: all cores), one thread each.
    scheduler : str, optional
        Address of an existing Dask scheduler instead of a LocalCluster.
    task_systems : int, optional
        Systems per task, an integer >= 1 (default ``spec.task_systems``).
    progress : callable, optional
        ``progress(done, total)`` after every finished task.

    Raises
    ------
    ValueError
        Before any work: ``task_systems`` or ``workers`` not an integer >= 1, fewer than
        :data:`MIN_PROFILES` profiles (an InputError); an existing ``path`` that is not a
        study store of this format or is damaged (a :class:`StoreError`), or that holds
        a different study.
    StoreLockedError
        Another live run holds the store's lock.
    """
    import threading

    # Bad arguments are refused before the lock, the store or a cluster is touched.
    if not isinstance(spec, StudySpec):
        raise TypeError(f"run_study needs a StudySpec, got {type(spec).__name__}")
    spec.__post_init__()  # again: cheap, and a frozen dataclass can still be bypassed
    if task_systems is not None:
        task_systems = _count(task_systems, "task_systems", 1, " (systems per Dask task)")
    if workers is not None:
        workers = _count(workers, "workers", 1)
    path = Path(path)
    lock = acquire_lock(path)
    stop = threading.Event()
    beat = threading.Thread(target=_heartbeat, args=(lock, stop), daemon=True)
    beat.start()
    try:
        return _run_locked(spec, path, workers, scheduler, task_systems, progress)
    finally:
        stop.set()
        lock.unlink(missing_ok=True)


def _run_locked(spec, path, workers, scheduler, task_systems, progress) -> dict:
    from dask.distributed import Client, LocalCluster, as_completed

    if not path.exists():
        create_store(spec, path)
    else:
        stored = store_spec(path)  # a StoreError if it is not a study store or is damaged
        if stored.to_json() != spec.to_json():
            raise ValueError(f"{path}: the store holds a different study ('{stored.name}'); "
                             "use another --store or the same study definition")
    todo = pending(path)
    # Longest first (cost ~ steps ~ first frequency x mode count^2): keeps the workers
    # evenly loaded to the end. Results do not depend on the order.
    table = {s.index: s for s in systems(spec)}
    todo.sort(key=lambda i: -table[i].frequency)
    total = spec.n_systems
    per = spec.task_systems if task_systems is None else task_systems
    groups = [todo[k:k + per] for k in range(0, len(todo), per)]
    stats = {"systems": total, "already_done": total - len(todo), "tasks": len(groups)}
    t0 = time.perf_counter()
    if groups:
        cluster = None
        if scheduler:
            client = Client(scheduler)
        else:
            n = workers or os.cpu_count() or 1
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        stats["cluster_seconds"] = time.perf_counter() - t0
        try:
            spec_json = spec.to_json()
            n_run = len(client.scheduler_info().get("workers", {})) or 1
            # The last n_run tasks run last and alone at the end: let each use n_run threads.
            futures = {client.submit(_write_task, str(path), spec_json, [list(i) for i in g],
                                     n_run if k >= len(groups) - n_run else 1,
                                     pure=False, retries=2): g for k, g in enumerate(groups)}
            done = total - len(todo)
            failed: list[tuple[int, ...]] = []
            for fut in as_completed(list(futures)):
                try:
                    done += len(fut.result())
                except Exception as exc:  # noqa: BLE001 - record and go on with the others
                    failed += [tuple(i) for i in futures[fut]]
                    _mark_failed(path, futures[fut])
                    stats.setdefault("errors", []).append(f"{type(exc).__name__}: {exc}")
                if progress is not None:
                    progress(done, total)
            stats["failed"] = len(failed)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    stats["seconds"] = time.perf_counter() - t0
    stats["workers"] = (workers or os.cpu_count() or 1) if not scheduler else None
    _mark_complete(path)
    return stats


def _mark_failed(path: Path, indices) -> None:
    for idx in indices:
        region = {d: slice(i, i + 1) for d, i in zip(GRID_DIMS, idx, strict=True)}
        flags = xr.Dataset({"failed": (GRID_DIMS, np.ones((1,) * 5, np.int8))})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            flags.to_zarr(path, region=region, consolidated=False)


def _mark_complete(path: Path) -> None:
    import zarr

    ds = open_store(path)
    complete = int(ds["done"].values.all())
    root = zarr.open_group(str(path), mode="r+")
    root.attrs["complete"] = complete
    if complete:
        # A finished store is not written again: consolidated metadata let a plain
        # ``xr.open_zarr(store)`` open it in one read and without a warning.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # zarr v3's note on the v2 format
            zarr.consolidate_metadata(str(path))


def _label(ds: xr.Dataset, idx: tuple[int, ...]) -> str:
    """A system for a message: its grid index and coordinates."""
    i, j, k, d, q = idx
    return (f"system {tuple(idx)} (span {float(ds.span[i]):g} m, frequency {j}, mass {k}, "
            f"damping {ds.damping.values[d]}, quality {float(ds.quality[q]):g})")


def _bad_values(name: str, vals: np.ndarray) -> list[str]:
    """What is wrong with one variable of one done region (empty if nothing)."""
    if name == "warnings":
        # A written region always holds a JSON list, "[]" at the least.
        return [] if str(vals.item()) else ["missing (empty, never written or chunk lost)"]
    if name == "failed":
        return []  # 0 or 1 (checked by check_store); 1 on a done region = failed, then redone
    if vals.dtype.kind in "iu":
        out = []
        n_fill = int((vals == INT_FILL).sum())
        if n_fill:
            out.append(f"{n_fill} missing values (fill value {INT_FILL}: never written or chunk "
                       "lost)")
        n_neg = int(((vals < 0) & (vals != INT_FILL) & (vals != NOT_ESTIMABLE)).sum())
        if n_neg:
            out.append(f"{n_neg} negative values")
        return out
    bad = int((~np.isfinite(vals)).sum())
    if bad:
        if name == "task_seconds":
            return ["missing (done without a recorded task time)"]
        return [f"{bad} non-finite values (NaN: never written or chunk lost)"]
    if name.startswith("peak_") and np.any(vals <= 0):
        return ["non-positive peaks"]
    return []


def verify_store(path: str | Path) -> dict:
    """Check that every variable of every region marked done is complete and finite.

    Structural damage (not a study store, another format, an attribute, coordinate or
    variable missing or garbled, unreadable flags) raises a :class:`StoreError`. Within the
    done regions, each variable is checked: floats finite (a lost chunk reads NaN), peaks
    positive, the integer sample sizes not the fill value ``INT_FILL`` (a lost chunk) nor
    negative, the warnings written; a chunk that cannot be decoded is a problem too.

    Returns
    -------
    dict
        ``{"checked": n, "total": n_systems, "problems": [...]}``; each problem names the
        system (grid index and coordinates) and the variable.
    """
    path = Path(path)
    ds, spec = _open_checked(path)
    done = _read(ds, "done", path).astype(bool)
    indices = [tuple(int(i) for i in idx) for idx in np.argwhere(done)]
    problems: list[str] = []
    for name in _expected_vars(spec):
        if name == "done":
            continue
        try:
            whole = np.asarray(ds[name].values)  # one read when nothing is damaged
        except Exception:  # noqa: BLE001 - a damaged chunk: find which, region by region
            whole = None
        for idx in indices:
            if whole is not None:
                vals = whole[idx]
            else:
                try:
                    vals = np.asarray(ds[name].isel(dict(zip(GRID_DIMS, idx, strict=True)))
                                      .values)
                except Exception as exc:  # noqa: BLE001 - zarr and codecs raise many types
                    problems.append(f"{_label(ds, idx)}: {name} cannot be read, its chunk is "
                                    f"damaged ({_why(exc)})")
                    continue
            problems += [f"{_label(ds, idx)}: {name} {p}" for p in _bad_values(name, vals)]
    return {"checked": len(indices), "total": int(done.size), "problems": problems}


def study_status(path: str | Path) -> dict:
    """Done / remaining counts, measured seconds per system and an ETA [s].

    Raises a :class:`StoreError` if the path is not a study store of this format or is
    damaged (see :func:`check_store`).
    """
    path = Path(path)
    ds, _ = _open_checked(path)
    done = _read(ds, "done", path)
    secs = _read(ds, "task_seconds", path)
    failed = int(((_read(ds, "failed", path) == 1) & (done == 0)).sum())
    notes = _read(ds, "warnings", path)
    n_done, total = int(done.sum()), int(done.size)
    timed = secs[(done == 1) & np.isfinite(secs)]
    mean = float(timed.mean()) if timed.size else float("nan")
    return {"done": n_done, "remaining": total - n_done, "total": total, "failed": failed,
            "complete": bool(done.all()),
            "mean_seconds_per_system": mean,
            "eta_seconds_one_worker": mean * (total - n_done) if n_done else float("nan"),
            "with_warnings": int(sum(1 for w in np.ravel(notes) if w not in ("", "[]")))}


# --------------------------------------------------------------------------------------
# Plan


def system_steps(spec: StudySpec, system: System) -> int:
    """Total time steps of one system over all speeds (known without running it)."""
    bridge = system.bridge(spec.modes)
    train = get_train(spec.train)
    lam = spec.wavelengths[0]
    steps = 0
    for v in spec.speeds:
        dt = auto_time_step(bridge, train, v, lam, spec.steps_per_period, spec.integrator)
        steps += build_system(bridge, train, v, dt, spec.approach, spec.free_vibration).n_steps
    return steps


def plan(spec: StudySpec, calibration_speeds: Sequence[float] = (20.0, 50.0, 80.0),
         workers: int | None = None) -> dict:
    """Number of analyses and projected wall time from a short measured calibration.

    Every system's step count follows from the time-step rule (the nominal count: the
    early end of the free vibration only makes runs shorter). The rate in steps per second
    is measured on the costliest system (shortest span, highest frequency) and the
    cheapest (longest span, lowest frequency) at three speeds with the study's profile
    count, with every worker busy at once as in the study: on a machine whose cores share
    memory bandwidth a kernel runs slower when its neighbours run too.
    """
    from concurrent.futures import ThreadPoolExecutor

    sy = systems(spec)
    by_span: dict[float, int] = {}
    step_cache: dict[tuple, int] = {}
    for s in sy:
        key = (s.span, s.frequency)
        if key not in step_cache:
            step_cache[key] = system_steps(spec, s)
        by_span[s.span] = by_span.get(s.span, 0) + step_cache[key]
    from . import kernel
    from .simulate import _grid_step, track_range
    from .system import initial_state, wheel_input

    train = get_train(spec.train)
    n_workers = workers or os.cpu_count() or 1
    costliest = max(sy, key=lambda x: (-x.span, x.frequency))
    cheapest = min(sy, key=lambda x: (-x.span, x.frequency))
    rates, setups, inits = [], [], []
    for s in dict.fromkeys([costliest, cheapest]):
        bridge = s.bridge(spec.modes)
        prof = harmonic_profiles(german_spectrum(s.quality, spec.wavelengths), spec.profiles,
                                 spec.harmonics, spec.seed)
        t0 = time.perf_counter()
        ex = wheel_input(prof, *track_range(bridge, train, spec.approach, 1.0), _grid_step(prof))
        setups.append(time.perf_counter() - t0)
        pts = np.linspace(0.0, s.span, spec.points)
        cases = []
        for v in calibration_speeds:
            dt = auto_time_step(bridge, train, v, spec.wavelengths[0], spec.steps_per_period,
                                spec.integrator)
            sys_ = build_system(bridge, train, v, dt, spec.approach, spec.free_vibration,
                                spec.integrator)
            t0 = time.perf_counter()
            cases.append((sys_, initial_state(sys_, prof, ex)))
            inits.append(time.perf_counter() - t0)
        kernel.integrate(cases[0][0], ex, cases[0][1], pts)  # compile / load the cache

        def calibrate(_: int, cases=cases, ex=ex, pts=pts) -> float:
            t0 = time.perf_counter()
            for sys_, state in cases:
                kernel.integrate(sys_, ex, state, pts)
            return sum(c[0].n_steps for c in cases) / (time.perf_counter() - t0)

        with ThreadPoolExecutor(n_workers) as pool:
            rates.append(float(np.mean(list(pool.map(calibrate, range(n_workers))))))
    # Steps per second (all profiles of one system, per core) depend on the span: more
    # vehicles act on a longer bridge at once. Interpolated linearly between the two spans.
    lo, hi = costliest.span, cheapest.span

    def rate_at(span: float) -> float:
        if len(rates) == 1 or hi == lo:
            return float(np.mean(rates))
        return float(rates[0] + (rates[-1] - rates[0]) * (span - lo) / (hi - lo))

    rate = float(np.mean(rates))
    setup = float(np.mean(setups)) + len(spec.speeds) * float(np.mean(inits))
    total_steps = sum(by_span.values())
    # A small allowance for statistics, store writes and scheduling per system.
    overhead = 0.02
    per_span = {L: v / rate_at(L) + setup * sum(1 for x in sy if x.span == L)
                for L, v in by_span.items()}
    core_seconds = sum(per_span.values())
    return {
        "name": spec.name, "systems": spec.n_systems, "profiles": spec.profiles,
        "speeds": len(spec.speeds), "analyses": spec.n_analyses,
        "time_steps": total_steps, "steps_per_second_one_core": rate,
        "steps_per_second_by_span": {f"{k:g}": rate_at(k) for k in sorted(by_span)},
        "calibration": [f"L = {c.span:g} m, f1 = {c.frequency:.2f} Hz" for c in
                        dict.fromkeys([costliest, cheapest])],
        "workers": n_workers,
        "projected_seconds": core_seconds * (1 + overhead) / n_workers,
        "seconds_by_span": {f"{k:g}": v * (1 + overhead) / n_workers
                            for k, v in sorted(per_span.items())},
        "seconds_per_system": {f"{k:g}": v * (1 + overhead) / sum(1 for x in sy if x.span == k)
                               for k, v in sorted(per_span.items())},
        "setup_seconds_per_system": setup,
    }


def format_seconds(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    h, rem = divmod(int(round(s)), 3600)
    m, sec = divmod(rem, 60)
    return f"{h} h {m:02d} min" if h else f"{m} min {sec:02d} s"
