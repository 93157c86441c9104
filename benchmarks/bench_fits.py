"""Distribution fits: railbridge's GEV fit against scipy's generic maximum likelihood.

On the peaks of a finished run (default ``out/results.zarr``, the case study), fits the normal,
log-normal and GEV distributions at every speed twice: with :func:`railbridge.statistics.
fit_distributions` and with the procedure used before (``scipy.stats.genextreme.fit`` on the
standardised and on the raw data, the better of the two). Prints both wall times, the largest
parameter and p-value differences, changed acceptance decisions and the log-likelihood gain.

Usage: python benchmarks/bench_fits.py [RESULTS_DIR]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import scipy.stats
import xarray as xr

from railbridge.statistics import chi_square_test, fit_distributions


def scipy_gev(xs: np.ndarray) -> tuple:
    mu, sd = xs.mean(), xs.std()
    c, loc, scale = scipy.stats.genextreme.fit((xs - mu) / sd)
    cands = [(c, mu + sd * loc, sd * scale), scipy.stats.genextreme.fit(xs)]
    return max(cands, key=lambda q: np.sum(scipy.stats.genextreme.logpdf(xs, *q)))


def main() -> None:
    path = Path(sys.argv[1] if len(sys.argv) > 1 else "out") / "results.zarr"
    ds = xr.open_zarr(path)
    dist = scipy.stats.genextreme
    t_new = t_old = 0.0
    for q in ("deflection", "acceleration"):
        peaks = ds[f"peak_{q}"].load()
        t0 = time.perf_counter()
        fits = fit_distributions(peaks)
        t_new += time.perf_counter() - t0
        x = peaks.transpose("speed", "profile").values
        t0 = time.perf_counter()
        old = [scipy_gev(r) for r in x]
        t_old += time.perf_counter() - t0
        new = fits.params.sel(distribution="gev").values
        gain = [
            dist.logpdf(r, *n).sum() - dist.logpdf(r, *o).sum() for r, n, o in zip(x, new, old, strict=True)
        ]
        p_old = np.array([chi_square_test(r, dist, o, 3)[1] for r, o in zip(x, old, strict=True)])
        p_new = fits.p_value.sel(distribution="gev").values
        rel = np.max(np.abs(new - np.array(old)) / np.maximum(np.abs(np.array(old)), 1e-300), axis=0)
        flips = int(np.sum((p_old >= 0.05) != (p_new >= 0.05)))
        print(
            f"{q} ({x.shape[0]} speeds x {x.shape[1]} profiles), GEV: largest relative parameter "
            f"difference c {rel[0]:.1e}, loc {rel[1]:.1e}, scale {rel[2]:.1e}; largest p-value "
            f"difference {np.max(np.abs(p_new - p_old)):.1e}; acceptance decisions changed: {flips}; "
            f"log-likelihood gain over scipy's fit: min {min(gain):.1e}, max {max(gain):.1e}; "
            f"GEV accepted at {100 * np.mean(p_new >= 0.05):.1f} % of speeds"
        )
    print(
        f"wall time: railbridge fit_distributions (all three) {t_new:.2f} s; scipy's GEV fits "
        f"alone {t_old:.1f} s; ratio {t_old / t_new:.0f}x"
    )


if __name__ == "__main__":
    main()
