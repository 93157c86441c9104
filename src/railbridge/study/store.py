"""The study store: its Zarr schema, creating and opening it, and its structural checks.

One store holds a whole study, with dimensions (span, frequency, mass, damping, quality,
speed[, profile]) and per-system ``done``/``failed`` flags. :func:`create_store` writes
an empty one (fill values NaN, or :data:`INT_FILL` for the integer sample sizes);
:func:`check_store` and :func:`store_spec` refuse, with a one-line :class:`StoreError`,
anything that is not an intact study store of format :data:`STORE_FORMAT`.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from .. import __version__
from ..errors import require
from ..options import SLOPE_LIMITS
from .spec import StudySpec, systems

__all__ = [
    "StoreError",
    "STORE_FORMAT",
    "GRID_DIMS",
    "WARNING_CHARS",
    "INT_FILL",
    "NOT_ESTIMABLE",
    "create_store",
    "open_store",
    "check_store",
    "store_spec",
]


class StoreError(ValueError):
    """A path that is not a railbridge study store of this format, or a damaged one.

    The message is one line: the store, then what is wrong with it.
    """


#: Version of the store layout and of the numerical defaults behind it; a store of another
#: format is refused. 2: exact-modal at 16 steps per period (was 25), sub-steps at the
#: support crossings, peaks refined between samples. 3: fill values that tell a missing
#: chunk from data (INT_FILL), NOT_ESTIMABLE sample sizes instead of a default fit
#: exponent, at least MIN_PROFILES profiles; a format-2 store cannot be resumed without
#: mixing the two rules, nor verified for lost integer chunks. 4: the exact-modal step of a
#: stiff bridge no longer resolves f_N in full (eq. M18, ``EXACT_MODAL_CAP``), so its peaks
#: differ from a format-3 store's within the rule's accuracy. 5: exact-modal at 13 steps
#: per period of f_N (was 16) up to EXACT_MODAL_CAP, so a soft bridge's peaks differ from
#: a format-4 store's within the rule's accuracy.
STORE_FORMAT = 5
GRID_DIMS: tuple[str, ...] = ("span", "frequency", "mass", "damping", "quality")
#: Room for a system's numerical warnings (JSON list) in the store.
WARNING_CHARS = 1000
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
        "quality": (
            "quality",
            np.asarray(spec.qualities, float),
            {"long_name": "rail quality a (0 good, 1 poor)"},
        ),
        "speed": ("speed", np.asarray(spec.speeds, float), {"units": "m/s"}),
        "profile": ("profile", np.arange(spec.profiles)),
        "slope_limit": ("slope_limit", np.asarray(SLOPE_LIMITS, float)),
        "frequency_value": (("span", "frequency"), fv, {"units": "Hz"}),
        "mass_value": (("span", "mass"), mv, {"units": "kg"}),
        "damping_value": (("span", "damping"), dv, {"units": "1"}),
    }


_SPEED_VARS = [
    f"{s}_{q}"
    for q in ("deflection", "acceleration")
    for s in (
        "mean",
        "std",
        "q95",
        "reference",
        "mean_amplification",
        "std_amplification",
        "q95_amplification",
        "chi_sls",
    )
] + ["time_step"]
_REQ_VARS = [f"required_profiles_{s}_{q}" for q in ("deflection", "acceleration") for s in ("mean", "std")]
_PEAK_VARS = ["peak_deflection", "peak_acceleration"]


def _template(spec: StudySpec) -> xr.Dataset:
    require("dask.array", "study", "creating a study store")
    import dask.array as da

    shape = spec.shape
    g = GRID_DIMS
    ns, npf, nl = len(spec.speeds), spec.profiles, len(SLOPE_LIMITS)
    chunks1 = (1,) * 5
    data: dict[str, Any] = {}
    for name in _SPEED_VARS:
        data[name] = ((*g, "speed"), da.full((*shape, ns), np.nan, chunks=(*chunks1, ns)))
    for name in _REQ_VARS:
        data[name] = (
            (*g, "speed", "slope_limit"),
            da.full((*shape, ns, nl), -1, dtype=np.int64, chunks=(*chunks1, ns, nl)),
        )
    if spec.store_peaks:
        for name in _PEAK_VARS:
            data[name] = (
                (*g, "speed", "profile"),
                da.full((*shape, ns, npf), np.nan, chunks=(*chunks1, ns, npf)),
            )
    data["warnings"] = (g, da.full(shape, "", dtype=f"<U{WARNING_CHARS}", chunks=chunks1))
    data["done"] = (g, da.zeros(shape, dtype=np.int8, chunks=chunks1))
    data["failed"] = (g, da.zeros(shape, dtype=np.int8, chunks=chunks1))
    data["task_seconds"] = (g, da.full(shape, np.nan, chunks=chunks1))
    units = {"deflection": "m", "acceleration": "m/s^2"}
    ds = xr.Dataset(data, coords=_coords(spec))
    for name in map(str, ds.data_vars):
        var = ds[name]
        # One Zarr chunk per system's region (what a task writes), from a template of one
        # Dask chunk per variable: creating the paper's store built a graph of a task per
        # region and variable (42 000) that was never computed, 7.9 s of its 8 s.
        assert var.chunks is not None  # built from Dask arrays above
        var.encoding["chunks"] = tuple(c[0] for c in var.chunks)
        ds[name] = var.chunk(-1)
        var = ds[name]  # the stored variable (the assignment may copy), whose attrs are set
        for q, u in units.items():
            if name.endswith(q) and not any(t in name for t in ("amplification", "chi_sls", "required")):
                var.attrs["units"] = u
        # The template's values are never written (create_store uses compute=False): what a
        # region not yet written - or a chunk lost from disk - reads back as is the Zarr
        # fill value, set here explicitly rather than left to xarray's defaults (INT_FILL).
        if name in _REQ_VARS:
            var.encoding["_FillValue"] = INT_FILL
        elif var.dtype.kind == "f":
            var.encoding["_FillValue"] = np.nan
    ds.attrs.update(
        study=spec.to_json(),
        railbridge_version=__version__,
        store_format=STORE_FORMAT,
        seed=spec.seed,
        complete=0,
        seeds=(
            "profile k of every quality: SeedSequence(seed, spawn_key=(0, k)), the qualities' "
            "profiles scaled copies (shared_phases)"
            if spec.shared_phases
            else "profile k of quality q: SeedSequence(seed, spawn_key=(q_index, k))"
        ),
    )
    return ds


def create_store(spec: StudySpec, path: str | Path) -> None:
    """Create an empty store (all regions not done) for a study.

    The store appears whole: it is written beside ``path`` (:func:`creating_path`) and
    renamed into place, so a store that exists is complete. A run's first tasks start
    while it is being created and wait for it before they write.
    """
    path = Path(path)
    tmp = creating_path(path)
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            _template(spec).to_zarr(tmp, mode="w-", compute=False, consolidated=False, zarr_format=2)
        # On disk before it appears: a crash of the node cannot leave a store whose
        # metadata were lost (its flushed regions would be unreadable).
        _fsync_tree(tmp)
        tmp.rename(path)
        if os.name == "posix":
            _fsync(path.parent, directory=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def creating_path(path: Path, pid: int | str | None = None) -> Path:
    """Where :func:`create_store` writes a store before moving it to ``path``: a hidden
    sibling named for the creating process (``pid="*"``: the pattern of every such name)."""
    return path.with_name(f".{path.name}.creating-{os.getpid() if pid is None else pid}")


def _fsync(path: Path, directory: bool = False) -> None:
    """Flush a file or a directory to disk.

    Some systems cannot open a directory (EACCES) or flush one (EINVAL, EBADF): a
    directory is then skipped, as PostgreSQL's ``fsync_fname`` does; a file's failed
    flush is an error.
    """
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as exc:
        if directory and exc.errno == errno.EACCES:
            return
        raise
    try:
        os.fsync(fd)
    except OSError as exc:
        if not (directory and exc.errno in (errno.EINVAL, errno.EBADF)):
            raise
    finally:
        os.close(fd)


def _fsync_entry(path: Path) -> None:
    """Flush a file, then the directory that names it (zarr writes a chunk to a temporary
    file and renames it into place: the rename is durable once the directory is)."""
    _fsync(path)
    _fsync(path.parent, directory=True)


def _fsync_tree(root: Path) -> None:
    """Flush every file and directory under ``root`` (a new store, before it is renamed
    into place)."""
    if os.name != "posix":
        return
    for folder, _, files in os.walk(root, topdown=False):
        for name in files:
            _fsync(Path(folder) / name)
        _fsync(Path(folder), directory=True)


def open_store(path: str | Path) -> xr.Dataset:
    """The store as a lazy Dataset, without checks (see :func:`check_store`).

    Fill values are not masked, so integer variables keep their dtype and a missing
    chunk of one reads as ``INT_FILL``; floats read NaN either way. The variables are
    read from disk when used, not as Dask arrays: the package reads them whole or one
    region at a time, and opening a store with Dask cost ``study status`` 1.1 s of
    importing Dask (measured). For Dask arrays, ``xr.open_zarr(path)``.
    """
    return xr.open_zarr(path, consolidated=False, mask_and_scale=False, chunks=None)


def _why(exc: BaseException) -> str:
    """An exception as a short single line, for a message about the store."""
    text = " ".join(str(exc).split()) or "no detail"
    return f"{type(exc).__name__}: {text[:200]}"


def _expected_vars(spec: StudySpec) -> dict[str, tuple[tuple[str, ...], str]]:
    """Every data variable a store of ``spec`` holds: its dimensions and dtype kind."""
    g = GRID_DIMS
    out: dict[str, tuple[tuple[str, ...], str]] = {n: ((*g, "speed"), "f") for n in _SPEED_VARS}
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
        raise StoreError(
            f"{path}: variable '{name}' cannot be read, a chunk is damaged ({_why(exc)})"
        ) from None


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
        raise StoreError(f"{not_study}, or a damaged one: cannot open it as Zarr ({_why(exc)})") from None
    attrs = ds.attrs
    if "study" not in attrs and "store_format" not in attrs:
        raise StoreError(
            f"{not_study}: it has no 'study' or 'store_format' attribute (the "
            "results.zarr of a single `railbridge run` is not a study store)"
        )
    if "store_format" not in attrs:
        raise StoreError(f"{path}: store attribute 'store_format' is missing")
    fmt = attrs["store_format"]
    if not isinstance(fmt, int | np.integer) or isinstance(fmt, bool | np.bool_):
        raise StoreError(f"{path}: store attribute 'store_format' is not an integer (got {fmt!r:.60})")
    if fmt != STORE_FORMAT:
        raise StoreError(
            f"{path}: store format {fmt} written by railbridge "
            f"{attrs.get('railbridge_version', '?')}; this version reads format "
            f"{STORE_FORMAT}: re-run the study into a new store"
        )
    text = attrs.get("study")
    if text is None:
        raise StoreError(f"{path}: store attribute 'study' is missing")
    if not isinstance(text, str):
        raise StoreError(f"{path}: store attribute 'study' is not a string (got {type(text).__name__})")
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise StoreError(f"{path}: store attribute 'study' is not valid JSON ({_why(exc)})") from None
    if not isinstance(data, dict):
        raise StoreError(f"{path}: store attribute 'study' is not a JSON object")
    try:
        spec = StudySpec.from_json(text)
        coords = _coords(spec)  # evaluates every grid value: wrong types fail here
    except Exception as exc:  # noqa: BLE001 - arbitrary JSON can fail in many ways
        raise StoreError(
            f"{path}: store attribute 'study' is not a valid study definition ({_why(exc)})"
        ) from None
    for name, (dims, values, *_) in coords.items():
        if name not in ds.variables:
            raise StoreError(f"{path}: coordinate '{name}' is missing")
        if ds[name].dims != (dims if isinstance(dims, tuple) else (dims,)):
            raise StoreError(f"{path}: coordinate '{name}' has dimensions {ds[name].dims}")
        if not _same_values(_read(ds, name, path), np.asarray(values)):
            raise StoreError(f"{path}: coordinate '{name}' does not match the study recorded in the store")
    for name, (dims, kind) in _expected_vars(spec).items():
        if name not in ds.data_vars:
            raise StoreError(f"{path}: variable '{name}' is missing")
        if ds[name].dims != dims:
            raise StoreError(f"{path}: variable '{name}' has dimensions {ds[name].dims}, expected {dims}")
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
