"""Adaptive sample size (beyond the paper): add profiles until the bootstrap criterion holds.

Profiles are drawn in batches from the same root seed; profile k depends only on
(seed, k), so a run that stops at N profiles holds exactly the first N profiles
of a fixed-size run with the same seed.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import xarray as xr

from .bridge import Bridge
from .irregularity import Spectrum, harmonic_profiles
from .simulate import simulate
from .statistics import QUANTITIES, bootstrap, convergence
from .trains import Train

__all__ = ["simulate_adaptive", "required_now"]


def required_now(ds: xr.Dataset, s_limit: float, resamples: int = 2000, seed: int = 0) -> int:
    """Largest required sample size over speeds, both peaks, mean and std."""
    worst = 0
    for q, _ in QUANTITIES:
        cv = convergence(bootstrap(ds[f"peak_{q}"], resamples=resamples, seed=seed), [s_limit])
        worst = max(worst, int(cv["required_means"].max()), int(cv["required_stds"].max()))
    return worst


def simulate_adaptive(bridge: Bridge, train: Train, speeds, spectrum: Spectrum, *,
                      harmonics: int = 1000, seed: int = 0, s_limit: float = 0.01,
                      batch: int = 50, max_profiles: int = 1000, resamples: int = 2000,
                      progress: Callable[[float], None] | None = None,
                      **kwargs) -> xr.Dataset:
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
    need = batch
    while True:
        count = min(max(batch, need - n), max_profiles - n)
        prof = harmonic_profiles(spectrum, count, harmonics, seed, first_profile=n)
        part = simulate(bridge, train, speeds, prof, **kwargs)
        part = part.assign_coords(profile=np.arange(n, n + count))
        parts.append(part)
        n += count
        ds = xr.concat(parts, dim="profile", data_vars="minimal", coords="minimal",
                       compat="override") if len(parts) > 1 else parts[0]
        need = required_now(ds, s_limit, resamples, seed) if n >= 4 else n + batch
        if progress is not None:
            progress(min(1.0, n / max(need, 1)))
        if need <= n or n >= max_profiles:
            break
    ds.attrs["required_profiles"] = int(need)
    ds.attrs["adaptive_converged"] = int(need <= n)
    ds.attrs["adaptive_criterion"] = s_limit
    return ds
