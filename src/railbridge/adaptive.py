"""Adaptive sample size (beyond the paper): add profiles until the bootstrap criterion holds.

Profiles are drawn in batches from the same root seed; profile k depends only on
(seed, k), so a run that stops at N profiles holds exactly the first N profiles
of a fixed-size run with the same seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import xarray as xr

from .bridge import Bridge
from .errors import warn_caller
from .irregularity import Spectrum, harmonic_profiles
from .options import DEFAULTS
from .simulate import RailbridgeWarning, simulate
from .statistics import MIN_BOOTSTRAP_PROFILES, QUANTITIES, bootstrap, convergence, not_estimable_reason
from .trains import Train

__all__ = ["simulate_adaptive", "required_now"]


def required_now(ds: xr.Dataset, s_limit: float, resamples: int = 2000, seed: int = 0) -> float:
    """Largest required sample size over speeds, both peaks, mean and std.

    NaN when it is not estimable (fewer than MIN_BOOTSTRAP_PROFILES profiles, or
    no spread of a peak at all, see :func:`railbridge.statistics.not_estimable_reason`).
    """
    worst = 0.0
    for q, _ in QUANTITIES:
        if not_estimable_reason(ds[f"peak_{q}"], MIN_BOOTSTRAP_PROFILES) is not None:
            return math.nan
        cv = convergence(bootstrap(ds[f"peak_{q}"], resamples=resamples, seed=seed), [s_limit])
        for name in ("required_means", "required_stds"):
            values = cv[name].values
            if not np.isfinite(values).all():
                return math.nan
            worst = max(worst, float(values.max()))
    return worst


def simulate_adaptive(
    bridge: Bridge,
    train: Train,
    speeds,
    spectrum: Spectrum,
    *,
    harmonics: int = DEFAULTS.harmonics,
    seed: int = 0,
    s_limit: float = 0.01,
    batch: int = 50,
    max_profiles: int = 1000,
    resamples: int = 2000,
    progress: Callable[[float], None] | None = None,
    **kwargs,
) -> xr.Dataset:
    """Simulate in batches of profiles until ``s_r < s_limit`` holds everywhere.

    The criterion (default 1 %) must hold for the mean and the std of both peak
    deflection and peak acceleration at every speed: the required sample size
    from :func:`railbridge.statistics.convergence` must not exceed the number
    of profiles run. Stops at ``max_profiles`` otherwise.

    Returns the Dataset of all profiles run, with attributes
    ``required_profiles`` (the last estimate) and ``adaptive_converged``.
    """
    parts: list[xr.Dataset] = []
    n = 0
    need: float = batch
    while True:
        # An int: the estimate is a float (NaN when not estimable), the profile numbers are not.
        count = int(min(max(batch, need - n), max_profiles - n))
        prof = harmonic_profiles(spectrum, count, harmonics, seed, first_profile=n)
        part = simulate(bridge, train, speeds, prof, **kwargs)
        part = part.assign_coords(profile=np.arange(n, n + count))
        parts.append(part)
        n += count
        ds = (
            xr.concat(parts, dim="profile", data_vars="minimal", coords="minimal", compat="override")
            if len(parts) > 1
            else parts[0]
        )
        estimate = required_now(ds, s_limit, resamples, seed)
        no_spread = any(not_estimable_reason(ds[f"peak_{q}"]) is not None for q, _ in QUANTITIES)
        if no_spread:  # more profiles cannot help: every profile gives the same peaks
            need = math.nan
            break
        need = estimate if math.isfinite(estimate) else n + batch
        if progress is not None:
            progress(min(1.0, n / max(need, 1)))
        if need <= n or n >= max_profiles:
            break
    if math.isfinite(need) and need > n:
        warn_caller(
            f"profiles = auto: stopped at max_profiles = {n} before s_r < {s_limit:g} held "
            f"everywhere (about {need:.0f} profiles needed); raise max_profiles for a converged run",
            RailbridgeWarning,
        )
    # -1: not estimable (no spread of the peaks; the reason is in the summary).
    ds.attrs["required_profiles"] = int(need) if math.isfinite(need) else -1
    ds.attrs["adaptive_converged"] = int(math.isfinite(need) and need <= n)
    ds.attrs["adaptive_criterion"] = s_limit
    return ds
