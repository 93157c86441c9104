"""The output folder of ``railbridge run``: written as one unit, locked, tied to its results.

A run's folder (``results.zarr``, ``summary.json``, ``statistics.csv``, ``config.toml``,
figures, optional ``histories.zarr``) is written into a hidden scratch folder beside it
and then swapped in whole, so a failure or a signal part-way leaves either the old
folder or the new one, never a mix. A lock file (``OUTDIR.lock``) keeps a second run
from writing the same folder at the same time. Every run gets a ``run_id`` (stored in
the results' attributes, ``summary.json`` and the marker file ``.railbridge-run.json``);
files that ``railbridge bootstrap`` and ``railbridge fit`` derive from the results name
the ``run_id`` they came from.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import shutil
import tempfile
import uuid
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import tomli_w
import xarray as xr

from . import __version__
from .errors import InputError

__all__ = [
    "MARKER",
    "check_outdir",
    "output_lock",
    "write_run",
    "run_id_of",
    "bootstrap_report",
    "fit_report",
]

#: Marks a folder written by ``railbridge run`` (only such a folder is ever replaced).
MARKER = ".railbridge-run.json"
_SCRATCH_PREFIX = ".railbridge-"


def followed(outdir: Path) -> Path:
    """The folder a symbolic link ``-o`` names (else ``outdir``): that folder is written.

    Swapping out the link itself left the old results where it pointed, a link to them
    beside the new folder, and the link replaced by a plain folder.
    """
    return outdir.resolve() if outdir.is_symlink() else outdir


def check_not_working_folder(outdir: Path) -> None:
    """Refuse ``-o .`` and any folder that holds the working folder (InputError).

    An output folder is written beside it and swapped in whole (and ``--overwrite`` moves the
    old one away): the working folder itself cannot be swapped out from under the shell.
    """
    here = Path.cwd().resolve()
    there = outdir.resolve()
    if there == here or there in here.parents:
        raise InputError(
            "is the working folder or holds it; an output folder is written as a whole, so name "
            "a folder of its own (e.g. -o out)",
            f"-o {outdir}",
        )


def check_outdir(outdir: Path, overwrite: bool) -> None:
    """Refuse an output folder that cannot be written, before any computing.

    Raises InputError if ``outdir`` is a file, if no folder on its path can be
    created or written, or if it exists and is not empty without ``overwrite``; with
    ``overwrite`` a non-empty folder must be an earlier run's (it holds :data:`MARKER`),
    so that ``-o .`` can never delete a working directory.
    """
    if outdir.exists() and not outdir.is_dir():
        raise InputError("is a file, not a folder", f"-o {outdir}")
    check_not_working_folder(outdir)
    parent = outdir.resolve().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"cannot write in {parent}", f"-o {outdir}")
    if outdir.is_dir() and any(outdir.iterdir()):
        if not overwrite:
            raise InputError(
                "exists and is not empty; use --overwrite to replace it as a whole, or choose another folder",
                f"-o {outdir}",
            )
        if not (outdir / MARKER).is_file():
            raise InputError(
                f"is not the output folder of a railbridge run (no {MARKER}); it will not be replaced",
                f"-o {outdir}",
            )
        if not os.access(outdir.resolve().parent, os.W_OK | os.X_OK):
            raise InputError("cannot replace it (its parent is not writable)", f"-o {outdir}")


@contextlib.contextmanager
def output_lock(outdir: Path) -> Iterator[Path]:
    """Hold ``OUTDIR.lock`` while a run computes and writes (StoreLockedError if taken)."""
    from .study import held_lock

    outdir.resolve().parent.mkdir(parents=True, exist_ok=True)
    with held_lock(outdir) as lock:  # the heartbeat keeps a long run alive to other hosts
        yield lock


def run_id_of(ds: xr.Dataset) -> str | None:
    """The ``run_id`` of stored results (None for results written before run ids)."""
    value = ds.attrs.get("run_id")
    return str(value) if value is not None else None


def _folder_mode(outdir: Path, scratch: Path) -> int:
    """The permissions ``outdir`` has, or that a folder made there now would get (the umask).

    A scratch folder from ``mkdtemp`` is private (0700); the output folder swapped in for it
    should be readable as any folder the user makes (colleagues on a shared machine).
    """
    if outdir.is_dir():
        return outdir.stat().st_mode & 0o7777
    probe = scratch / ".mode-probe"
    probe.mkdir()  # mode 0777 less the umask, read without changing the process's umask
    try:
        return probe.stat().st_mode & 0o7777
    finally:
        probe.rmdir()


def _replace(tmp: Path, outdir: Path) -> None:
    """Swap the finished scratch folder in for ``outdir`` (two renames, old one last out)."""
    tmp.chmod(_folder_mode(outdir, tmp))
    old = None
    if outdir.exists():
        old = Path(tempfile.mkdtemp(prefix=_SCRATCH_PREFIX + "old-", dir=outdir.parent))
        old.rmdir()
        outdir.rename(old)
    try:
        tmp.rename(outdir)
    except OSError:
        if old is not None:
            old.rename(outdir)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _run_summary(
    ds: xr.Dataset, run_id: str, notes: list[str], pf: float, acceleration_limit: float, significance: float
) -> dict:
    """The ``summary.json`` document of an analysed run: headline numbers, fit acceptance,
    the adaptive run's outcome, and the reason for every number that is not estimable."""
    from .statistics import fit_distributions, json_ready
    from .statistics import summary as run_summary

    info = run_summary(ds, pf=pf, acceleration_limit=acceleration_limit)
    info = {"run_id": run_id, **info, "warnings": notes}
    if "required_profiles" in ds.attrs:
        required = int(ds.attrs["required_profiles"])
        info["adaptive"] = {
            "profiles_run": int(ds.sizes["profile"]),
            "required": required if required >= 0 else None,
            "converged": bool(ds.attrs["adaptive_converged"]),
            "criterion": float(ds.attrs["adaptive_criterion"]),
        }
    if ds.sizes["profile"] >= 8:
        fits = {q: fit_distributions(ds[f"peak_{q}"], significance) for q in ("deflection", "acceleration")}
        info["fits"] = {
            q: {
                str(d): {
                    "acceptance_rate": float(f.acceptance_rate.sel(distribution=d)),
                    "mean_p_value": float(f.mean_p_value.sel(distribution=d)),
                    # the rate is over the speeds fitted: say how many failed numerically
                    **(
                        {"failed_speeds": int(f.failed.sel(distribution=d).sum())}
                        if f.failed.sel(distribution=d).any()
                        else {}
                    ),
                }
                for d in f.distribution.values
            }
            for q, f in fits.items()
        }
    reasons = info.pop("not_estimable")
    info = json_ready(info, reasons)
    for key in list(reasons):
        if key.startswith("fits.") and reasons[key] == "not estimable":
            reasons[key] = "no spread of the peaks at any speed: nothing to fit"
    info["not_estimable"] = reasons
    return info


def _write_files(
    ds: xr.Dataset, resolved: dict, info: dict, histories: dict[float, xr.Dataset] | None, folder: Path
) -> None:
    """Every file of a run's output folder but its marker, into ``folder``."""
    from .plots import plot_amplification, plot_profiles, plot_spectra
    from .statistics import json_ready, statistics_table

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # zarr v3 consolidated-metadata note
        ds.to_zarr(folder / "results.zarr", mode="w")
        for v, th in (histories or {}).items():
            th.to_zarr(
                folder / "histories.zarr",
                group=f"v{float(v):g}",
                mode="a" if (folder / "histories.zarr").exists() else "w",
            )
    (folder / "config.toml").write_text(tomli_w.dumps(resolved))
    (folder / "summary.json").write_text(json.dumps(info, indent=2, allow_nan=False))
    rows = json_ready(statistics_table(ds))
    with open(folder / "statistics.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    train = resolved.get("train", {})
    plot_spectra(ds, folder / "spectra", train=train.get("name") or train.get("file"))
    if ds.sizes["profile"]:
        plot_amplification(ds, folder / "amplification")
    _example_profiles(resolved, folder / "profiles", plot_profiles)


def write_run(
    ds: xr.Dataset,
    resolved: dict,
    outdir: Path,
    *,
    pf: float,
    resamples: int,
    acceleration_limit: float,
    significance: float,
    seed: int,
    histories: dict[float, xr.Dataset] | None = None,
    notes: list[str] | None = None,
) -> tuple[xr.Dataset, dict]:
    """Analyse a run's peaks and write its whole output folder as one unit.

    Parameters
    ----------
    ds : xarray.Dataset
        Output of :func:`railbridge.simulate.simulate`.
    resolved : dict
        The run's configuration with every default filled in (``config.toml``).
    outdir : Path
        The output folder (replaced as a whole if it exists; see :func:`check_outdir`).
    pf, resamples, acceleration_limit, significance, seed
        ``[statistics]`` and ``analysis.seed`` of the configuration.
    histories : dict, optional
        Time histories by speed [m/s] (``histories.zarr``, one group per speed).
    notes : list of str, optional
        Warnings raised while configuring and simulating, stored with the results.

    Returns
    -------
    (xarray.Dataset, dict)
        The results with their statistics, and the summary written to ``summary.json``.
    """
    from .statistics import analyse, range_notes

    run_id = uuid.uuid4().hex
    ds = ds.merge(analyse(ds, pf=pf, resamples=resamples, seed=seed))
    notes = list(
        dict.fromkeys([*(notes or []), *json.loads(ds.attrs.get("warnings", "[]")), *range_notes(ds)])
    )
    ds.attrs.update(
        config=json.dumps(resolved),
        railbridge_version=__version__,
        seed=seed,
        resamples=resamples,
        run_id=run_id,
        warnings=json.dumps(notes),
    )
    info = _run_summary(ds, run_id, notes, pf, acceleration_limit, significance)
    outdir.resolve().parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=_SCRATCH_PREFIX, dir=outdir.resolve().parent))
    try:
        _write_files(ds, resolved, info, histories, tmp)
        (tmp / MARKER).write_text(json.dumps({"run_id": run_id, "railbridge": __version__}))
        _replace(tmp, outdir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return ds, info


def _example_profiles(resolved: dict, path: Path, plot) -> None:
    from .irregularity import german_spectrum, harmonic_profiles

    x = np.arange(0.0, 50.0, 0.05)
    seed = int(resolved["analysis"]["seed"])
    curves = {
        f"a = {a:g}": harmonic_profiles(german_spectrum(a), 1, seed=seed).evaluate(x)[:, 0]
        for a in (0.0, 0.5, 1.0)
    }
    plot(x, curves, path)


def _cell(x, kind: str = "g") -> str:
    """A CSV cell: empty for a value that is not estimable (NaN)."""
    x = float(x)
    if not math.isfinite(x):
        return ""
    return str(int(x)) if kind == "d" else repr(x)


def _required_by_limit(cv: xr.Dataset) -> tuple[dict, dict]:
    """Per criterion: the one required size (None if not estimable) and, as
    ``[mean, std]``, the largest required size over speeds of each statistic."""
    from .statistics import SLOPE_LIMITS

    required, by_limit = {}, {}
    for lim in SLOPE_LIMITS:
        label = f"{100 * lim:g}%"
        m, sd = (cv[name].sel(slope_limit=lim).values for name in ("required_means", "required_stds"))
        worst = [float(np.nanmax(x)) if np.isfinite(x).any() else None for x in (m, sd)]
        by_limit[label] = worst
        required[label] = None if None in worst else max(w for w in worst if w is not None)
    return required, by_limit


def _write_bootstrap_csv(cv: xr.Dataset, path: Path) -> None:
    """Per speed: the fit a, b, c of sigma_Nl and the required sizes (empty: not estimable)."""
    from .statistics import SLOPE_LIMITS

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            ["speed", "a", "b", "c"]
            + [f"required_mean_{100 * x:g}%" for x in SLOPE_LIMITS]
            + [f"required_std_{100 * x:g}%" for x in SLOPE_LIMITS]
        )
        for k, v in enumerate(cv.speed.values):
            w.writerow(
                [float(v)]
                + [_cell(cv[f"{c}_means"][k]) for c in "abc"]
                + [_cell(x, "d") for x in cv.required_means[k].values]
                + [_cell(x, "d") for x in cv.required_stds[k].values]
            )


def _bootstrap_figures(
    peaks: xr.DataArray, bs: xr.Dataset, out: Path, quantity: str, resamples: int, seed: int
) -> None:
    """Paper Figs. 6-7 at one speed: histograms of the resampled statistics, and sigma_Nl
    with its fit; ``peaks`` and ``bs`` (one speed) are in SI units."""
    from .plots import plot_bootstrap_histograms, plot_convergence
    from .statistics import convergence

    vv = float(peaks.speed)
    unit = "mm" if quantity == "deflection" else "m/s²"
    scale = 1e3 if quantity == "deflection" else 1.0
    x = peaks.values * scale
    sizes = sorted({s for s in (20, 100, x.size) if s <= x.size})
    title = f"peak {quantity} at v = {vv:g} m/s"
    plot_bootstrap_histograms(
        x, sizes, out / f"bootstrap_histograms_{quantity}", resamples, seed, unit, title
    )
    plot_convergence(
        bs.isel(speed=0) * scale,
        convergence(bs * scale).isel(speed=0),
        out / f"bootstrap_convergence_{quantity}",
        unit,
        title,
    )


def bootstrap_report(
    ds: xr.Dataset,
    out: Path,
    quantity: str = "acceleration",
    resamples: int | None = None,
    seed: int | None = None,
    speed: float | None = None,
) -> dict:
    """The modified bootstrap study (paper §3.2) of a run's peaks, written to ``out``.

    Writes ``bootstrap_{quantity}.json`` (the required profiles per criterion, tied to
    the run by its ``run_id``), and unless they are not estimable
    ``bootstrap_{quantity}.csv`` (per speed: the fit a, b, c and the required sizes) and
    the histogram and convergence figures at ``speed`` (default: where the mean peak is
    largest). ``resamples`` and ``seed`` default to the run's, so the required profiles
    are the numbers of its ``summary.json``.

    Returns
    -------
    dict
        The JSON document, plus ``by_limit`` (per criterion: the largest required size
        over speeds for the mean and for the std; None if not estimable) and, at the
        figure speed, ``speed``, ``fit`` (a, b, c) ``required_1pct`` and ``confidence_1pct``.
    """
    from .statistics import (
        MIN_BOOTSTRAP_PROFILES,
        REQUIRED_PROFILES_DEFINITION,
        convergence,
        json_ready,
        not_estimable_reason,
    )
    from .statistics import bootstrap as run_bootstrap

    resamples = resamples or int(ds.attrs.get("resamples", 5000))
    seed = int(ds.attrs.get("seed", 0)) if seed is None else seed
    peaks = ds[f"peak_{quantity}"]
    meta: dict = {
        "run_id": run_id_of(ds),
        "quantity": quantity,
        "resamples": resamples,
        "seed": seed,
        "definition": REQUIRED_PROFILES_DEFINITION.replace(
            "over peak deflection and peak acceleration", f"for peak {quantity}"
        ),
    }
    reason = not_estimable_reason(peaks, MIN_BOOTSTRAP_PROFILES)
    if reason is not None:
        meta.update(required_profiles=None, not_estimable=reason)
        (out / f"bootstrap_{quantity}.json").write_text(json.dumps(meta, indent=2))
        return meta
    bs = run_bootstrap(peaks, resamples=resamples, seed=seed)
    cv = convergence(bs)
    required, by_limit = _required_by_limit(cv)
    meta["required_profiles"] = required
    (out / f"bootstrap_{quantity}.json").write_text(json.dumps(json_ready(meta), indent=2, allow_nan=False))
    _write_bootstrap_csv(cv, out / f"bootstrap_{quantity}.csv")
    v = float(speed) if speed is not None else float(ds.speed[int(np.argmax(peaks.mean("profile").values))])
    vv = float(ds.speed.sel(speed=v, method="nearest"))
    _bootstrap_figures(peaks.sel(speed=vv), bs.sel(speed=[vv]), out, quantity, resamples, seed)
    req1 = float(cv.required_means.sel(speed=vv, slope_limit=0.01))
    ci = (
        float(cv.confidence_means.sel(speed=vv).sel(size=int(req1), method="nearest"))
        if math.isfinite(req1)
        else None
    )
    return {
        **meta,
        "by_limit": by_limit,
        "speed": vv,
        "fit": tuple(float(cv[f"{k}_means"].sel(speed=vv)) for k in "abc"),
        "required_1pct": int(req1) if math.isfinite(req1) else None,
        "confidence_1pct": ci,
    }


def fit_report(
    ds: xr.Dataset, out: Path, significance: float = 0.05, speeds: list[float] | None = None
) -> dict:
    """Normal, log-normal and GEV fits of a run's peaks per speed (paper §3.4), to ``out``.

    Writes ``fits.json`` (acceptance rate and mean p-value per peak and distribution,
    tied to the run by its ``run_id``; a fit that is not estimable is null with the
    reason) and the histograms with the fitted densities at ``speeds`` (default: a third
    and two thirds into the speed range). Returns the JSON document plus ``bins``.
    """
    from .plots import plot_fit_histograms
    from .statistics import fit_distributions, json_ready, not_estimable_reason

    fits = {q: fit_distributions(ds[f"peak_{q}"], significance) for q in ("deflection", "acceleration")}
    rows = []
    for q, f in fits.items():
        for d in f.distribution.values:
            acc = float(f.acceptance_rate.sel(distribution=d))
            pm = float(f.mean_p_value.sel(distribution=d))
            row = {"peak": q, "distribution": str(d), "acceptance_rate": acc, "mean_p_value": pm}
            failed = int(f.failed.sel(distribution=d).sum())
            if failed:  # the rate is over the speeds fitted: say how many were not
                row["failed_speeds"] = failed
            if not math.isfinite(acc):
                row["not_estimable"] = not_estimable_reason(ds[f"peak_{q}"], 8) or "no spread at any speed"
            rows.append(row)
    doc = json_ready({"run_id": run_id_of(ds), "significance": significance, "fits": rows})
    (out / "fits.json").write_text(json.dumps(doc, indent=2, allow_nan=False))
    chosen = speeds or [float(ds.speed[len(ds.speed) // 3]), float(ds.speed[2 * len(ds.speed) // 3])]
    for q in ("deflection", "acceleration"):
        plot_fit_histograms(ds, fits, chosen, out / f"fit_histograms_{q}", q)
    return {**doc, "bins": fits["deflection"].attrs["bins"]}
