"""Figures in one consistent style (``railbridge.mplstyle`` shipped in the package).

Importing this module leaves matplotlib's backend alone, so interactive users keep
theirs; the command line selects the non-interactive Agg backend itself. Every figure
is closed after it is saved.
"""

from __future__ import annotations

from contextlib import contextmanager
from importlib import resources
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import xarray as xr
from matplotlib.collections import LineCollection

from .statistics import response_statistics

__all__ = [
    "style",
    "plot_spectra",
    "plot_profiles",
    "plot_amplification",
    "plot_bootstrap_histograms",
    "plot_convergence",
    "plot_fit_histograms",
    "save",
]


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


def plot_spectra(
    ds: xr.Dataset,
    path: str | Path,
    max_samples: int = 150,
    train: str | None = None,
    acceleration_limit: float | None = 3.5,
) -> list[Path]:
    """Peak deflection and acceleration vs speed with statistics (paper Fig. 5).

    ``train`` names the train in the title; ``acceleration_limit`` [m/s²] draws the deck
    acceleration limit (EN 1990 A2.4.4.2.1(4): 3.5 ballasted, 5.0 direct fastening;
    None: no line)."""
    stats = response_statistics(ds)
    v = ds.speed.values
    with style():
        fig, axes = plt.subplots(2, 1, sharex=True)
        for ax, q, scale, label in (
            (axes[0], "deflection", 1e3, "peak deflection [mm]"),
            (axes[1], "acceleration", 1.0, "peak acceleration [m/s²]"),
        ):
            peaks = ds[f"peak_{q}"].values * scale
            n = min(peaks.shape[1], max_samples)
            if n:
                # One collection instead of n lines: drawing and PDF writing stay fast.
                segs = np.stack(
                    [np.broadcast_to(v[:, None], peaks[:, :n].shape), peaks[:, :n]], axis=-1
                ).transpose(1, 0, 2)
                ax.add_collection(
                    LineCollection(
                        list(segs), colors="0.75", linewidths=0.4, alpha=0.5, zorder=1, rasterized=True
                    )
                )
                ax.plot([], [], color="0.75", lw=0.8, label=f"samples ({n} shown)")
                m, s = stats[f"mean_{q}"].values * scale, stats[f"std_{q}"].values * scale
                ax.plot(v, m, "o-", ms=2.5, color="C1", label="mean μ", zorder=3)
                ax.plot(v, m + s, "--", color="C1", lw=1.0, label="μ ± σ", zorder=3)
                ax.plot(v, m - s, "--", color="C1", lw=1.0, zorder=3)
                ax.plot(
                    v, stats[f"q95_{q}"].values * scale, "-.", color="C0", label="95 % quantile", zorder=3
                )
            ax.plot(
                v,
                ds[f"reference_peak_{q}"].values * scale,
                "k-",
                lw=1.6,
                label="reference (perfect rails)",
                zorder=4,
            )
            ax.set_ylabel(label)
            ax.set_ylim(bottom=0)
        if acceleration_limit is not None:
            axes[1].axhline(
                acceleration_limit,
                color="#C0392B",
                lw=1.2,
                label=f"limit {acceleration_limit:g} m/s² (EN 1990 A2.4.4.2.1)",
                zorder=2,
            )
        # Legends above the axes: wherever the curves are, they are never hidden.
        for ax in axes:
            ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3, frameon=False, fontsize=7)
        axes[1].set_xlabel("train speed v [m/s]")
        a = ds.attrs
        fig.suptitle(
            f"{train + ': ' if train else ''}L = {a.get('span', 0):g} m, M = {a.get('mass', 0):.3g} kg, "
            f"f1 = {a.get('frequency', 0):g} Hz, ζ = {100 * a.get('damping', 0):g} %, "
            f"{ds.sizes['profile']} profiles",
            fontsize=9,
        )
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
        ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3, frameon=False)
        return save(fig, path)


def plot_amplification(ds: xr.Dataset, path: str | Path) -> list[Path]:
    """Mean amplification +- std vs speed with chi_SLS and chi_EC, for both peaks."""
    from .eurocode import chi_ec

    v = ds.speed.values
    ec = chi_ec(float(ds.attrs["span"]), float(ds.attrs["frequency"]), v)
    ec2 = chi_ec(float(ds.attrs["span"]), float(ds.attrs["frequency"]), v, careful_maintenance=True)
    with style():
        fig, axes = plt.subplots(2, 1, sharex=True)
        for ax, q, label in (
            (axes[0], "deflection", "χ deflection [-]"),
            (axes[1], "acceleration", "χ acceleration [-]"),
        ):
            m, s = ds[f"mean_amplification_{q}"].values, ds[f"std_amplification_{q}"].values
            n = ds.sizes["profile"]
            ax.plot(v, m, "o-", ms=2.5, color="C1", label="mean χ" if n > 1 else "χ (one profile)")
            # A statistic that is not estimable (NaN everywhere) gets no legend entry that
            # would suggest it was drawn.
            if np.isfinite(s).any():
                ax.fill_between(v, m - s, m + s, color="C1", alpha=0.2, lw=0, label="mean ± std")
            if f"chi_sls_{q}" in ds and np.isfinite(ds[f"chi_sls_{q}"].values).any():
                pf = ds[f"chi_sls_{q}"].attrs.get("pf", 1e-3)
                ax.plot(v, ds[f"chi_sls_{q}"].values, "-", color="C0", label=f"χ_SLS (p_f = {pf:g})")
            elif f"chi_sls_{q}" in ds:
                ax.plot([], [], " ", label=f"χ_SLS not estimable ({n} profile{'s' * (n != 1)})")
            ax.plot(v, ec, "k--", lw=1.2, label="χ_EC = 1 + φ")
            ax.plot(v, ec2, "k:", lw=1.2, label="1 + φ/2")
            ax.axhline(1.0, color="0.5", lw=0.6)
            ax.set_ylabel(label)
        # Above the axes: wherever the curves are, the legend never hides them.
        axes[0].legend(loc="lower left", bbox_to_anchor=(0.0, 1.02), ncol=3, frameon=False)
        axes[1].set_xlabel("train speed v [m/s]")
        return save(fig, path)


def plot_bootstrap_histograms(
    samples: np.ndarray,
    sizes: list[int],
    path: str | Path,
    resamples: int = 5000,
    seed: int = 0,
    unit: str = "m/s²",
    title: str = "",
) -> list[Path]:
    """Histograms of resampled means with fitted Gaussian densities (paper Fig. 6)."""
    from scipy import stats

    rng = np.random.default_rng(seed)
    with style():
        fig, axes = plt.subplots(1, len(sizes), figsize=(3.0 * len(sizes), 3.0), sharey=False)
        for ax, nl in zip(np.atleast_1d(axes), sizes, strict=True):
            means = samples[rng.integers(0, samples.size, (resamples, nl))].mean(axis=1)
            ax.hist(means, bins=50, density=True, color="0.7", edgecolor="white", lw=0.3)
            mu, sd = means.mean(), means.std(ddof=1)
            x = np.linspace(means.min(), means.max(), 200)
            ax.plot(x, stats.norm.pdf(x, mu, sd), color="C1", label=f"N({mu:.3g}, {sd:.2g})")
            ax.set_title(f"N_l = {nl}")
            ax.set_xlabel(f"resampled mean [{unit}]")
            ax.legend(loc="best")
        np.atleast_1d(axes)[0].set_ylabel("density")
        if title:
            fig.suptitle(title)
        return save(fig, path)


def plot_convergence(
    bs: xr.Dataset, cv: xr.Dataset, path: str | Path, unit: str = "m/s²", title: str = ""
) -> list[Path]:
    """Mean of resampled means +- std, fitted sigma_f and relative slope (paper Fig. 7)."""
    from .statistics import relative_slope

    n = bs["size"].values
    m, s = bs["mean_of_means"].values, bs["std_of_means"].values
    a, b, c = (float(cv[f"{k}_means"]) for k in "abc")
    with style():
        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7.0, 7.0))
        axes[0].plot(n, m, "k-", label="mean of resampled means")
        axes[0].fill_between(n, m - s, m + s, color="C0", alpha=0.25, lw=0, label="± σ_Nl")
        axes[0].set_ylabel(f"μ [{unit}]")
        axes[0].legend(loc="best")
        axes[1].plot(n, s, "o", ms=3, color="C0", label="σ_Nl (bootstrap)")
        axes[1].plot(
            n,
            a * n**b + c,
            "-",
            color="C1",
            label=f"σ_f = {a:.3g} N^{b:.3f} {'-' if c < 0 else '+'} {abs(c):.2g}",
        )
        axes[1].set_ylabel(f"σ_Nl [{unit}]")
        axes[1].legend(loc="best")
        sr = relative_slope(n, b)
        axes[2].semilogy(n, 100 * sr, "-", color="C2")
        for lim in cv["slope_limit"].values:
            axes[2].axhline(100 * lim, color="0.6", lw=0.6, ls="--")
            req = int(cv["required_means"].sel(slope_limit=lim))
            axes[2].annotate(
                f"{100 * lim:g} %: N = {req}",
                (req, 100 * lim),
                fontsize=7,
                xytext=(3, 3),
                textcoords="offset points",
            )
        axes[2].set_ylabel("relative slope s_r [%]")
        axes[2].set_xlabel("resample size N_l")
        if title:
            axes[0].set_title(title)
        return save(fig, path)


def plot_fit_histograms(
    ds: xr.Dataset, fits: dict, speeds: list[float], path: str | Path, quantity: str = "acceleration"
) -> list[Path]:
    """Histograms of the peaks with fitted normal, log-normal and GEV densities (paper Fig. 11)."""
    from .statistics import DISTRIBUTIONS

    unit, scale = ("mm", 1e3) if quantity == "deflection" else ("m/s²", 1.0)
    fit = fits[quantity]
    with style():
        fig, axes = plt.subplots(1, len(speeds), figsize=(3.6 * len(speeds), 3.2))
        for ax, v in zip(np.atleast_1d(axes), speeds, strict=True):
            x = ds[f"peak_{quantity}"].sel(speed=v, method="nearest").values
            vv = float(ds.speed.sel(speed=v, method="nearest"))
            ax.hist(x * scale, bins="auto", density=True, color="0.75", edgecolor="white", lw=0.3)
            grid = np.linspace(x.min(), x.max(), 300)
            for name in fit.distribution.values:
                dist, _ = DISTRIBUTIONS[str(name)]
                pr = fit.params.sel(distribution=name, speed=vv).values
                pr = tuple(p for p in pr if np.isfinite(p))
                if not pr:
                    continue
                pv = float(fit.p_value.sel(distribution=name, speed=vv))
                ax.plot(grid * scale, dist.pdf(grid, *pr) / scale, label=f"{name} (p = {pv:.2f})")
            ax.set_title(f"v = {vv:g} m/s")
            ax.set_xlabel(f"peak {quantity} [{unit}]")
            ax.legend(loc="best")
        np.atleast_1d(axes)[0].set_ylabel("density")
        return save(fig, path)
