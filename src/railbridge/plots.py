"""Figures in one consistent style (``railbridge.mplstyle`` shipped in the package)."""

from __future__ import annotations

from contextlib import contextmanager
from importlib import resources
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

from .statistics import response_statistics  # noqa: E402

__all__ = ["style", "plot_spectra", "plot_profiles", "save"]


@contextmanager
def style():
    """Context manager applying the package style."""
    path = resources.files("railbridge.data").joinpath("railbridge.mplstyle")
    with plt.style.context(str(path)):
        yield


def save(fig, path: str | Path) -> list[Path]:
    """Save a figure as PNG and PDF next to each other; returns the paths."""
    path = Path(path)
    out = [path.with_suffix(".png"), path.with_suffix(".pdf")]
    for p in out:
        fig.savefig(p)
    plt.close(fig)
    return out


def plot_spectra(ds: xr.Dataset, path: str | Path, max_samples: int = 150) -> list[Path]:
    """Peak deflection and acceleration vs speed with statistics (paper Fig. 5)."""
    stats = response_statistics(ds)
    v = ds.speed.values
    with style():
        fig, axes = plt.subplots(2, 1, sharex=True)
        for ax, q, scale, label in ((axes[0], "deflection", 1e3, "peak deflection [mm]"),
                                    (axes[1], "acceleration", 1.0, "peak acceleration [m/s²]")):
            peaks = ds[f"peak_{q}"].values * scale
            n = min(peaks.shape[1], max_samples)
            if n:
                ax.plot(v, peaks[:, :n], color="0.75", lw=0.4, alpha=0.5, zorder=1)
                ax.plot([], [], color="0.75", lw=0.8, label=f"samples ({n} shown)")
                m, s = stats[f"mean_{q}"].values * scale, stats[f"std_{q}"].values * scale
                ax.plot(v, m, "o-", ms=2.5, color="C1", label="mean μ", zorder=3)
                ax.plot(v, m + s, "--", color="C1", lw=1.0, label="μ ± σ", zorder=3)
                ax.plot(v, m - s, "--", color="C1", lw=1.0, zorder=3)
                ax.plot(v, stats[f"q95_{q}"].values * scale, "-.", color="C0",
                        label="95 % quantile", zorder=3)
            ax.plot(v, ds[f"reference_peak_{q}"].values * scale, "k-", lw=1.6,
                    label="reference (perfect rails)", zorder=4)
            ax.set_ylabel(label)
            ax.set_ylim(bottom=0)
        axes[0].legend(loc="upper left", ncol=2)
        axes[1].set_xlabel("train speed v [m/s]")
        a = ds.attrs
        axes[0].set_title(f"L = {a.get('span', 0):g} m, M = {a.get('mass', 0):.3g} kg, "
                          f"f1 = {a.get('frequency', 0):g} Hz, ζ = {100 * a.get('damping', 0):g} %, "
                          f"{ds.sizes['profile']} profiles")
        return save(fig, path)


def plot_profiles(x: np.ndarray, profiles: dict[str, np.ndarray], path: str | Path) -> list[Path]:
    """Example irregularity profiles (paper Fig. 4): ``profiles`` maps label -> r(x) [m]."""
    with style():
        fig, ax = plt.subplots(figsize=(7.0, 3.0))
        for label, r in profiles.items():
            ax.plot(x, np.asarray(r) * 1e3, lw=1.0, label=label)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("irregularity r [mm] (positive down)")
        ax.invert_yaxis()
        ax.legend(loc="upper right", ncol=3)
        return save(fig, path)
