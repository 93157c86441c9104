"""The paper's study figures (Figs. 2, 8-10, 12-18) from a study store.

Each figure follows the definition in the paper's text and caption (§3.3-§4.4):

- Fig. 2: the parameter space, EN 1991-2 frequency bounds and the mass range vs span,
  with the grid, the convergence-study points and the case-study bridge;
- Figs. 8/9: bootstrap sample size vs speed, every system (thin) and their mean (thick),
  per slope criterion, for the mean and std of the peak deflection / acceleration;
- Fig. 10: 95 % confidence bounds of the mean and std vs resample size (mean over all
  systems and speeds, solid; upper envelope, dashed);
- Figs. 12/14: maximum mean and std amplification (over mass and speed), lowest damping
  and poor rails, over span and frequency;
- Figs. 13/16: maximum χ_SLS, lowest and highest damping (rows) x rail qualities (columns);
- Fig. 15: χ_SLS of acceleration vs span per frequency line, for v <= 56, 70, 84 m/s;
- Figs. 17/18: χ_SLS against χ_EC = 1 + φ, most favourable (highest damping, good rails)
  and most unfavourable (lowest damping, poor rails) combinations.

The paper's combinations are steel damping with poor rails (a = 1) and reinforced-concrete
damping with good rails (a = 0). A grid without them (the ``quick`` preset) is drawn at its
nearest: its least damped law with its poorest rails, and its most damped with its best
(:func:`extreme_cases`); each figure names the combination drawn.

The paper draws Figs. 12-14, 16 and 17 as 3-D surfaces; here they are maps with the
value written in each cell (Figs. 12-14, 16) and a scatter against χ_EC (Fig. 17).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import xarray as xr

from .eurocode import damping_lower_limit, frequency_lower, frequency_upper
from .plots import save, style
from .study import preset
from .study.spec import (
    CASE_STUDY_MASS,
    CASE_STUDY_SPAN,
    frequency_line_name,
    frequency_values,
    mass_bounds,
    mass_values,
    paper_frequency_line,
)
from .study.summary import HIGHEST_DAMPING, LOWEST_DAMPING, chi_ec_map, select_case, spec_of

__all__ = [
    "FREQUENCY_LINE_STYLES",
    "extreme_cases",
    "study_figures",
]

#: Line style, marker and colour of frequency lines fg(1) .. fg(5), as in the paper's Fig. 2.
FREQUENCY_LINE_STYLES = (
    {"linestyle": "-", "marker": "o", "color": "#0072B2"},
    {"linestyle": "--", "marker": "s", "color": "#009E73"},
    {"linestyle": "-.", "marker": "^", "color": "#E69F00"},
    {"linestyle": ":", "marker": "v", "color": "#CC79A7"},
    {"linestyle": (0, (5, 1, 1, 1, 1, 1)), "marker": "D", "color": "#D55E00"},
)
_UNFAVOURABLE = "#0072B2"  # the paper draws it blue
_FAVOURABLE = "#D55E00"  # and the most favourable red
_CRITERIA_COLOURS = ("#C0392B", "#2E64B5", "#B0B0B0", "#505050")  # red, blue, light, dark grey


def _line_style(ds: xr.Dataset, j: int) -> dict:
    """The paper's style of the fg(k) that line j is (so fg(5) looks the same in every
    grid), or one by position for lines that are none of them."""
    k = paper_frequency_line(spec_of(ds), j, ds.sizes["frequency"])
    return FREQUENCY_LINE_STYLES[(k - 1 if k is not None else j) % len(FREQUENCY_LINE_STYLES)]


def _line_label(ds: xr.Dataset, j: int) -> str:
    return frequency_line_name(spec_of(ds), j, ds.sizes["frequency"])


def _case_label(damping: str, quality: float) -> str:
    return f"{damping} damping (EN 1991-2 Table 6.6), a = {quality:g}"


def _map(
    ax,
    fig,
    ds: xr.Dataset,
    z: np.ndarray,
    label: str,
    fmt: str = "{:.2f}",
    scale: np.ndarray | None = None,
) -> None:
    """A span x frequency-line map: one cell per grid point, its value written in it.

    The colours span the finite values of ``scale`` (default ``z``): panels meant to be
    compared share one."""
    spans = ds.span.values
    nf = ds.sizes["frequency"]
    ref = z if scale is None else scale
    finite = ref[np.isfinite(ref)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if hi <= lo:  # one value (e.g. a one-system study): a colour bar still needs a range
        lo, hi = lo - 0.5 * max(abs(lo), 1e-3), hi + 0.5 * max(abs(hi), 1e-3)
    norm = matplotlib.colors.Normalize(lo, hi)
    cmap = plt.get_cmap("viridis").with_extremes(bad="#eeeeee")
    mesh = ax.pcolormesh(
        np.arange(len(spans) + 1) - 0.5,
        np.arange(nf + 1) - 0.5,
        np.ma.masked_invalid(z.T),
        cmap=cmap,
        norm=norm,
        shading="flat",
    )
    for i in range(len(spans)):
        for j in range(nf):
            v = z[i, j]
            text = "n/a" if not np.isfinite(v) else fmt.format(v)
            dark = np.isfinite(v) and norm(v) < 0.55
            ax.text(i, j, text, ha="center", va="center", fontsize=7, color="white" if dark else "black")
    ax.set_xticks(range(len(spans)), [f"{x:g}" for x in spans])
    ax.set_yticks(range(nf), [_line_label(ds, j) for j in range(nf)])
    ax.set_xlabel("span L [m]")
    ax.set_ylabel("first bending frequency (EN 1991-2 band)")
    ax.grid(False)
    fig.colorbar(mesh, ax=ax, label=label, shrink=0.9)


def extreme_cases(ds: xr.Dataset) -> tuple[tuple[str, float], tuple[str, float] | None]:
    """The most unfavourable and most favourable (damping law, rail quality) of the grid.

    The paper's steel with a = 1 and reinforced with a = 0 when the grid has them; else the
    grid's least damped law (EN 1991-2 Table 6.6 at spans of 20 m and more, the paper's
    ζD1 < ζD2 < ζD3) with its poorest rails, and its most damped with its best. The
    favourable one is None when it is the same combination.
    """
    laws = sorted(map(str, ds.damping.values), key=lambda law: float(damping_lower_limit(20.0, law)))
    qualities = sorted(float(q) for q in ds.quality.values)
    worst, best = (laws[0], qualities[-1]), (laws[-1], qualities[0])
    return worst, (best if best != worst else None)


# --------------------------------------------------------------------------------------
# Fig. 2


def fig02_parameter_space(ds: xr.Dataset, path: Path) -> list[Path]:
    """Fig. 2: EN 1991-2 frequency band and the mass range vs span, with the grid points."""
    spec = spec_of(ds)
    spans = ds.span.values
    fv = ds.frequency_value.values
    mv = ds.mass_value.values
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10.0, 4.2))
    L = np.linspace(min(spans.min(), 10.0), max(spans.max(), 30.0), 200)
    lo, hi = np.asarray(frequency_lower(L)), np.asarray(frequency_upper(L))
    ax1.fill_between(L, lo, hi, color="0.9", label="EN 1991-2 Fig. 6.10 band")
    nf = fv.shape[1]
    for j in range(nf):
        st = _line_style(ds, j)
        frac = j / (nf - 1) if nf > 1 else 0.0
        ax1.plot(L, lo + frac * (hi - lo), color=st["color"], linestyle=st["linestyle"], lw=1.0)
        ax1.plot(
            spans, fv[:, j], linestyle="none", marker="^", color=st["color"], ms=5, label=_line_label(ds, j)
        )
    # The convergence-study points (paper §3.3): min, mean and max frequency and mass at
    # 10, 20, 30 m, with this store's mass laws.
    conv_spec = preset("convergence")
    if spec is not None:
        conv_spec = dataclasses.replace(conv_spec, mass_min=spec.mass_min, mass_max=spec.mass_max)
    conv = [L0 for L0 in conv_spec.spans if L0 in spans]
    for L0 in conv:
        f = frequency_values(conv_spec, L0)
        ax1.plot([L0] * f.size, f, linestyle="none", marker="D", mfc="none", mec="#C0392B", ms=9)
    ax1.plot([], [], linestyle="none", marker="D", mfc="none", mec="#C0392B", label="convergence study")
    f_case = float(frequency_lower(CASE_STUDY_SPAN))  # the case study is fg(1) at 30 m
    ax1.plot(
        CASE_STUDY_SPAN,
        f_case,
        linestyle="none",
        marker="o",
        mfc="none",
        mec="k",
        ms=13,
        label="case study (§3.1)",
    )
    ax1.set_xlabel("span L [m]")
    ax1.set_ylabel("first bending frequency fg [Hz]")
    ax1.set_title("(a) frequency range")
    ax1.legend(loc="upper right", fontsize=7)
    if spec is not None:
        m_lo, m_hi = mass_bounds(spec, L)
        ax2.fill_between(L, m_lo / 1e3, m_hi / 1e3, color="0.9", label="mass range (assumed)")
    for k in range(mv.shape[1]):
        ax2.plot(spans, mv[:, k] / 1e3, linestyle="none", marker="^", color="0.3", ms=5)
    ax2.plot([], [], linestyle="none", marker="^", color="0.3", label="grid masses")
    for L0 in conv:
        m = mass_values(conv_spec, L0)
        ax2.plot([L0] * m.size, m / 1e3, linestyle="none", marker="D", mfc="none", mec="#C0392B", ms=9)
    ax2.plot([], [], linestyle="none", marker="D", mfc="none", mec="#C0392B", label="convergence study")
    ax2.plot(
        CASE_STUDY_SPAN,
        CASE_STUDY_MASS / 1e3,
        linestyle="none",
        marker="o",
        mfc="none",
        mec="k",
        ms=13,
        label=f"case study, {CASE_STUDY_MASS / 1e3:.0f} t",
    )
    ax2.set_xlabel("span L [m]")
    ax2.set_ylabel("total bridge mass [t]")
    ax2.set_title("(b) mass range (assumed: the catalogue is not published)")
    ax2.legend(loc="upper left", fontsize=7)
    return save(fig, path)


# --------------------------------------------------------------------------------------
# Figs. 8-10


def _required(ds: xr.Dataset, stat: str, q: str) -> xr.DataArray:
    req = ds[f"required_profiles_{stat}_{q}"].astype(float)
    return req.where(req >= 0)  # -1 not written, -2 not estimable: not numbers


def fig08_09_sample_size(ds: xr.Dataset, q: str, path: Path) -> list[Path]:
    """Figs. 8 (deflection) and 9 (acceleration): required sample size vs speed."""
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.0), sharey=True)
    speeds = ds.speed.values
    n0 = ds.sizes.get("profile", 0)
    for ax, stat, title in zip(axes, ("mean", "std"), ("(a) mean", "(b) standard deviation"), strict=True):
        req = _required(ds, stat, q)
        for k, lim in enumerate(ds.slope_limit.values):
            stacked = req.isel(slope_limit=k).stack(
                system=("span", "frequency", "mass", "damping", "quality")
            )
            r = stacked.transpose("speed", "system").values
            keep = np.isfinite(r).any(axis=0)
            colour = _CRITERIA_COLOURS[k % len(_CRITERIA_COLOURS)]
            if keep.any():
                ax.plot(speeds, r[:, keep], color=colour, lw=0.4, alpha=0.35)
                with np.errstate(invalid="ignore"):
                    mean = np.nanmean(np.where(np.isfinite(r[:, keep]), r[:, keep], np.nan), axis=1)
                ax.plot(speeds, mean, color="k", lw=2.0)
                ax.plot(speeds, mean, color=colour, lw=1.0, label=f"s_r,limit = {100 * lim:g} %")
        ax.axhline(150, color="k", linestyle="--", lw=1.0, label="150 profiles (paper)")
        ax.set_yscale("log")
        ax.set_xlabel("train speed v [m/s]")
        ax.set_title(f"{title} of the peak {q}")
    axes[0].set_ylabel("required sample size N_l [profiles]")
    axes[1].plot([], [], color="k", lw=2.0, label="mean over systems (thick)")
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8)
    fig.suptitle(
        f"Bootstrap sample size for the peak {q}: every system (thin), mean (thick); N0 = {n0} profiles"
    )
    return save(fig, path)


def confidence_bounds(ds: xr.Dataset, resamples: int = 500, seed: int = 0) -> xr.Dataset:
    """95 % confidence bounds ±1.96 σ_Nl of the resampled mean and std, in % of their
    value, at every done system and speed (paper Fig. 10), by the bootstrap of
    :func:`railbridge.statistics.bootstrap` with ``resamples`` resamples."""
    from .statistics import bootstrap

    done = np.argwhere(ds["done"].values.astype(bool))
    out: dict[str, list] = {}
    sizes = None
    for q in ("deflection", "acceleration"):
        means, stds = [], []
        for idx in done:
            peaks = ds[f"peak_{q}"][tuple(idx)]
            bs = bootstrap(peaks, resamples=resamples, seed=seed)
            sizes = bs["size"].values
            means.append((196.0 * bs.std_of_means / bs.mean_of_means).values)
            stds.append((196.0 * bs.std_of_stds / bs.mean_of_stds).values)
        out[q] = [np.concatenate(means, axis=1), np.concatenate(stds, axis=1)]  # (size, cases)
    return xr.Dataset(
        {
            f"cb_{stat}_{q}": (("size", "case"), out[q][k], {"units": "%"})
            for q in out
            for k, stat in enumerate(("mean", "std"))
        },
        coords={"size": sizes},
    )


def fig10_confidence_bounds(ds: xr.Dataset, path: Path, resamples: int = 500) -> list[Path]:
    """Fig. 10: 95 % confidence bounds of the mean and std vs resample size."""
    cb = confidence_bounds(ds, resamples)
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.0))
    n = cb["size"].values
    for ax, stat, title in zip(axes, ("mean", "std"), ("(a) mean", "(b) standard deviation"), strict=True):
        for q, colour, marker in (("deflection", "#C0392B", "s"), ("acceleration", "#2E64B5", "o")):
            x = cb[f"cb_{stat}_{q}"].values
            with np.errstate(invalid="ignore"):
                ax.plot(n, np.nanmean(x, axis=1), color=colour, marker=marker, ms=3, label=f"{q}, mean")
                ax.plot(n, np.nanmax(x, axis=1), color=colour, linestyle="--", label=f"{q}, upper envelope")
        ax.set_xlabel("resample size N_l [profiles]")
        ax.set_ylabel(f"95 % bound of the {stat} [± % of it]")
        ax.set_yscale("log")
        ax.set_title(f"{title} of the peak response")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle(
        f"95 % confidence bounds of the bootstrap ({resamples} resamples) over "
        f"{cb.sizes['case']} cases (done systems x speeds)"
    )
    return save(fig, path)


# --------------------------------------------------------------------------------------
# Figs. 12-18


def fig12_14_amplification(ds: xr.Dataset, q: str, path: Path) -> list[Path]:
    """Figs. 12 (deflection) and 14 (acceleration): max mean and std amplification."""
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.4))
    worst, _ = extreme_cases(ds)
    case = _selected(ds, worst)
    for ax, stat, title in zip(
        axes, ("mean", "std"), ("(a) mean χ(μ)", "(b) standard deviation χ(σ)"), strict=True
    ):
        z = case[f"{stat}_amplification_{q}"].max(("mass", "speed")).values
        _map(ax, fig, ds, z, f"{stat} amplification of the peak {q} [-]")
        ax.set_title(title)
    fig.suptitle(f"Max amplification of the peak {q} over mass and speed; {_case_label(*worst)}")
    return save(fig, path)


def fig13_16_chi_sls(ds: xr.Dataset, q: str, path: Path) -> list[Path]:
    """Figs. 13 (deflection) and 16 (acceleration): χ_SLS, lowest/highest damping x qualities."""
    laws = [d for d in (LOWEST_DAMPING, HIGHEST_DAMPING) if d in ds.damping.values] or [
        str(ds.damping.values[0])
    ]
    nq = ds.sizes["quality"]
    fig, axes = plt.subplots(len(laws), nq, figsize=(4.4 * nq, 3.5 * len(laws)), squeeze=False)
    z_all = ds[f"chi_sls_{q}"].max(("mass", "speed"))
    shared = z_all.sel(damping=laws).values  # one colour scale: the panels are compared
    for r, law in enumerate(laws):
        for c in range(nq):
            z = z_all.sel(damping=law).isel(quality=c).values
            _map(axes[r, c], fig, ds, z, "χ_SLS [-]", scale=shared)
            axes[r, c].set_title(f"({chr(97 + r * nq + c)}) {law} damping, a = {float(ds.quality[c]):g}")
    v = float(ds.speed.max())
    fig.suptitle(f"χ_SLS of the peak {q} at pf = 1e-3, max over mass and speeds v <= {v:g} m/s")
    return save(fig, path)


def fig15_speed_limits(ds: xr.Dataset, path: Path) -> list[Path]:
    """Fig. 15: χ_SLS of acceleration vs span per frequency line, three upper speed limits."""
    vmax = float(ds.speed.max())
    limits = [v for v in (56.0, 70.0, 84.0) if v <= vmax] or [vmax]
    fig, axes = plt.subplots(1, len(limits), figsize=(4.0 * len(limits), 4.0), sharey=True, squeeze=False)
    worst, _ = extreme_cases(ds)
    case = _selected(ds, worst)
    nf = ds.sizes["frequency"]
    for ax, lim in zip(axes[0], limits, strict=True):
        z = case["chi_sls_acceleration"].where(case.speed <= lim).max(("mass", "speed")).values
        for j in range(nf):
            ax.plot(ds.span.values, z[:, j], label=_line_label(ds, j), ms=4, **_line_style(ds, j))
        ax.set_title(f"v <= {lim:g} m/s ({3.6 * lim:.0f} km/h)")
        ax.set_xlabel("span L [m]")
    axes[0, 0].set_ylabel("χ_SLS of the peak acceleration [-]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=5, fontsize=8)
    fig.suptitle(f"χ_SLS of the peak acceleration, pf = 1e-3; {_case_label(*worst)}")
    return save(fig, path)


def _selected(ds: xr.Dataset, case: tuple[str, float]) -> xr.Dataset:
    selected = select_case(ds, *case)
    assert selected is not None  # extreme_cases picks from the grid
    return selected


def _extremes(ds: xr.Dataset) -> list[tuple[str, str, xr.Dataset, str]]:
    """(name, label, the store at it, colour) of each extreme combination of the grid."""
    worst, best = extreme_cases(ds)
    out = [("most unfavourable", _case_label(*worst), _selected(ds, worst), _UNFAVOURABLE)]
    if best is not None:
        out.append(("most favourable", _case_label(*best), _selected(ds, best), _FAVOURABLE))
    return out


def fig17_chi_sls_vs_chi_ec(ds: xr.Dataset, path: Path) -> list[Path]:
    """Fig. 17: χ_SLS against χ_EC, most favourable and most unfavourable combinations."""
    ec = chi_ec_map(ds, float(ds.speed.max()))
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.4))
    for ax, q in zip(axes, ("deflection", "acceleration"), strict=True):
        top = 1.0
        for name, label, case, colour in _extremes(ds):
            z = case[f"chi_sls_{q}"].max(("mass", "speed")).values
            ax.scatter(ec.ravel(), z.ravel(), s=18, color=colour, label=f"{name}: {label}")
            top = max(top, float(np.nanmax(z)) if np.isfinite(z).any() else 1.0)
        lo = min(1.0, float(ec.min()))
        hi = max(top, float(ec.max())) * 1.05
        ax.plot([lo, hi], [lo, hi], color="k", linestyle="--", lw=0.8, label="χ_SLS = χ_EC")
        # The code's factor spans a narrow range: keep it readable, not the diagonal's extent.
        ax.set_xlim(lo - 0.02, float(ec.max()) + 0.05)
        ax.set_xlabel("χ_EC = 1 + φ (paper eq. 1, EN 1991-2 standard track) [-]")
        ax.set_ylabel(f"χ_SLS of the peak {q} [-]")
        ax.set_title(f"({'ab'[q == 'acceleration']}) {q}")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8)
    fig.suptitle(
        "χ_SLS (pf = 1e-3, max over mass and speed) against the code's χ_EC; one point per span and frequency"
    )
    return save(fig, path)


def fig18_per_frequency_line(ds: xr.Dataset, path: Path) -> list[Path]:
    """Fig. 18: χ_SLS and χ_EC vs span for each frequency line, both extreme combinations."""
    ec = chi_ec_map(ds, float(ds.speed.max()))
    nf = ds.sizes["frequency"]
    fig, axes = plt.subplots(2, nf, figsize=(2.9 * nf + 1.0, 6.0), squeeze=False, sharex=True)
    spans = ds.span.values
    for r, q in enumerate(("deflection", "acceleration")):
        for j in range(nf):
            ax = axes[r, j]
            st = _line_style(ds, j)
            for name, _, case, colour in _extremes(ds):
                z = case[f"chi_sls_{q}"].max(("mass", "speed")).values[:, j]
                ax.plot(
                    spans, z, color=colour, linestyle=st["linestyle"], marker=st["marker"], ms=4, label=name
                )
            ax.plot(spans, ec[:, j], color="k", linestyle=st["linestyle"], lw=1.0, label="χ_EC = 1 + φ")
            if r == 0:
                ax.set_title(_line_label(ds, j))
            if r == 1:
                ax.set_xlabel("span L [m]")
        axes[r, 0].set_ylabel(f"χ of the peak {q} [-]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8)
    # One line per combination: two on one line were wider than a two-line grid's figure.
    cases = "\n".join(f"{name}: {label}" for name, label, _, _ in _extremes(ds))
    title = "χ_SLS (pf = 1e-3, max over mass and speed) and χ_EC per frequency line"
    fig.suptitle(f"{title}\n{cases}", fontsize=9)
    return save(fig, path)


def study_figures(ds: xr.Dataset, outdir: str | Path, confidence_resamples: int = 500) -> list[Path]:
    """Every study figure the store supports, as PNG and PDF in ``outdir``; the paths."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    done = ds["done"].values.astype(bool)
    ds = ds.where(xr.DataArray(done, dims=ds["done"].dims)).assign_attrs(ds.attrs)
    ds["done"] = ds["done"].fillna(0)
    written: list[Path] = []
    with style():
        written += fig02_parameter_space(ds, outdir / "fig02_parameter_space")
        written += fig08_09_sample_size(ds, "deflection", outdir / "fig08_sample_size_deflection")
        written += fig08_09_sample_size(ds, "acceleration", outdir / "fig09_sample_size_acceleration")
        if "peak_acceleration" in ds:
            written += fig10_confidence_bounds(ds, outdir / "fig10_confidence_bounds", confidence_resamples)
        written += fig12_14_amplification(ds, "deflection", outdir / "fig12_amplification_deflection")
        written += fig13_16_chi_sls(ds, "deflection", outdir / "fig13_chi_sls_deflection")
        written += fig12_14_amplification(ds, "acceleration", outdir / "fig14_amplification_acceleration")
        written += fig15_speed_limits(ds, outdir / "fig15_chi_sls_acceleration_speed_limits")
        written += fig13_16_chi_sls(ds, "acceleration", outdir / "fig16_chi_sls_acceleration")
        written += fig17_chi_sls_vs_chi_ec(ds, outdir / "fig17_chi_sls_vs_chi_ec")
        written += fig18_per_frequency_line(ds, outdir / "fig18_chi_per_frequency_line")
    return written
