"""Statistics of the Monte Carlo peaks: moments, modified bootstrap, fits, design values.

* :func:`response_statistics` - mean, std, 95 % quantile, reference and
  amplification factors ``chi = peak / reference`` per speed (paper §3.1).
* :func:`bootstrap` / :func:`convergence` - the paper's modified bootstrap
  (§3.2): resample sizes Nl <= N0, K resamples, fit ``sigma_f = a Nl^b + c``,
  relative slope ``s_r = (Nl / 5)^(b - 1)`` and the required sample size.
* :func:`fit_distributions` - normal, log-normal and GEV fits per speed with a
  chi-square goodness-of-fit test (§3.4), all from scipy.stats.
* :func:`design_values` - chi_SLS at an exceedance probability (eqs. 19-21).

References
----------
.. [1] Paper §3.2-§4, eqs. (13)-(21).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Hashable, Sequence
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.stats
import xarray as xr

from .options import MIN_BOOTSTRAP_PROFILES, SLOPE_LIMITS

__all__ = [
    "analyse",
    "response_statistics",
    "bootstrap",
    "fit_convergence",
    "relative_slope",
    "required_sample_size",
    "convergence",
    "fit_distributions",
    "fit_gev",
    "chi_square_test",
    "chi_sls_normal",
    "chi_sls_lognormal",
    "design_values",
    "bootstrap_interval",
    "summary",
    "statistics_table",
    "not_estimable_reason",
    "json_ready",
    "range_notes",
    "SLOPE_LIMITS",
    "MIN_BOOTSTRAP_PROFILES",
    "REQUIRED_PROFILES_DEFINITION",
]

QUANTITIES = (("deflection", "m"), ("acceleration", "m/s^2"))
#: How the one "required profiles" number of a run is defined (terminal, summary.json,
#: the results store and ``railbridge bootstrap`` all report this one).
REQUIRED_PROFILES_DEFINITION = (
    "largest required resample size Nl over speeds, over mean and std, and over peak "
    "deflection and peak acceleration, for relative slope s_r below each criterion "
    "(paper §3.2)"
)


def not_estimable_reason(peaks: xr.DataArray, minimum: int = 2) -> str | None:
    """Why statistics of ``peaks`` (dimension ``profile``) cannot be estimated, or None.

    ``minimum`` is the fewest profiles the statistic needs (2 for a standard deviation,
    :data:`MIN_BOOTSTRAP_PROFILES` for the bootstrap convergence fit, 8 for the fits).
    """
    n = int(peaks.sizes.get("profile", 0))
    if n == 0:
        return "no random profiles (perfect rails only)"
    if n < minimum:
        return f"{n} profile(s): needs at least {minimum}"
    values = peaks.values
    if not np.isfinite(values).all():
        return "non-finite peaks"
    if np.all(np.ptp(values.reshape(-1, n), axis=1) == 0):
        return (
            "no spread: every profile gives the same peak (moving forces, amplitude 0 or "
            "no irregularity reaches the bridge)"
        )
    return None


def json_ready(obj, reasons: dict | None = None, path: str = ""):
    """``obj`` with every NaN or infinity replaced by None (valid JSON, ``allow_nan=False``).

    When ``reasons`` is given, each replaced value's dotted key is recorded in it (with
    "not estimable" unless the key already has a reason).
    """
    if isinstance(obj, dict):
        return {k: json_ready(v, reasons, f"{path}.{k}" if path else str(k)) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_ready(v, reasons, f"{path}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, float | np.floating) and not math.isfinite(float(obj)):
        if reasons is not None:
            reasons.setdefault(path, "not estimable")
        return None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def response_statistics(ds: xr.Dataset, quantile: float = 0.95) -> xr.Dataset:
    """Mean, standard deviation and quantile of the peaks over profiles, per speed.

    Parameters
    ----------
    ds : xarray.Dataset
        Output of :func:`railbridge.simulate.simulate`.
    quantile : float
        Quantile level (paper: 0.95).

    Returns
    -------
    xarray.Dataset
        For ``deflection`` [m] and ``acceleration`` [m/s^2]: ``mean_*``, ``std_*``
        (sample std, ddof = 1), ``q95_*``, ``reference_*``, and the amplification
        factors' ``mean_amplification_*``, ``std_amplification_*`` and
        ``q95_amplification_*`` [-].
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # std of one profile: NaN, reported
        return _response_statistics(ds, quantile)


def _quantile(x: xr.DataArray, level: float) -> xr.DataArray:
    if x.sizes["profile"] == 0:  # no random profiles: not estimable (NaN), not an error
        return xr.full_like(x.mean("profile"), np.nan)
    return x.quantile(level, dim="profile").drop_vars("quantile")


def _response_statistics(ds: xr.Dataset, quantile: float) -> xr.Dataset:
    out = {}
    tag = f"q{round(quantile * 100)}"
    for q, unit in QUANTITIES:
        peaks = ds[f"peak_{q}"]
        ref = ds[f"reference_peak_{q}"]
        # ddof = 1 always: one profile has no standard deviation (NaN, not 0).
        ddof = 1
        out[f"mean_{q}"] = peaks.mean("profile").assign_attrs(units=unit)
        out[f"std_{q}"] = peaks.std("profile", ddof=ddof).assign_attrs(units=unit)
        out[f"{tag}_{q}"] = _quantile(peaks, quantile).assign_attrs(units=unit)
        out[f"reference_{q}"] = ref.assign_attrs(units=unit)
        chi = peaks / ref
        out[f"amplification_{q}"] = chi.assign_attrs(units="1", long_name="peak / reference")
        out[f"mean_amplification_{q}"] = chi.mean("profile").assign_attrs(units="1")
        out[f"std_amplification_{q}"] = chi.std("profile", ddof=ddof).assign_attrs(units="1")
        out[f"{tag}_amplification_{q}"] = _quantile(chi, quantile).assign_attrs(units="1")
    return xr.Dataset(out)


# --------------------------------------------------------------------------------------
# Modified bootstrap (paper §3.2)


def default_sizes(n0: int, count: int = 40) -> np.ndarray:
    """Resample sizes: every even size up to 20, then ``count`` even sizes spaced
    geometrically up to N0 (N0 itself included)."""
    if n0 < 2:
        return np.array([n0])
    small = np.arange(2, min(20, n0) + 1, 2)
    big = 2 * np.round(np.geomspace(20, n0, count) / 2).astype(int) if n0 > 20 else np.array([], int)
    out = np.unique(np.concatenate([small, big, [n0]]))
    return out[(out >= 2) & (out <= n0)]


def bootstrap(
    samples: xr.DataArray,
    sizes: Sequence[int] | None = None,
    resamples: int = 5000,
    seed: int | np.random.SeedSequence = 0,
    dim: str = "profile",
) -> xr.Dataset:
    """Modified bootstrap of the sample mean and standard deviation.

    For each resample size Nl, K resamples of Nl values are drawn with
    replacement from the N0 values along ``dim``; for each, the mean and the
    sample std (ddof = 1). Vectorised over every other dimension (speeds): the
    same draws serve all speeds, gathered directly for small Nl and as count
    vectors times the data (one matrix product) for large Nl.

    Parameters
    ----------
    samples : xarray.DataArray
        Peaks with dimension ``dim`` (N0 values) and any others (e.g. speed).
    sizes : sequence of int, optional
        Resample sizes Nl (default 2, 4, ..., N0).
    resamples : int
        K (paper: 5000).
    seed : int or SeedSequence
        Root seed (the same resampling counts serve every speed).

    Returns
    -------
    xarray.Dataset
        ``mean_of_means``, ``std_of_means`` (sigma_Nl), ``mean_of_stds``,
        ``std_of_stds`` with dimensions (size, ...).
    """
    x = samples.transpose(dim, ...)
    n0 = x.sizes[dim]
    other = [d for d in x.dims if d != dim]
    flat = x.values.reshape(n0, -1)
    shift = flat.mean(axis=0)
    xc = flat - shift  # centring keeps the second-moment formula accurate
    s_cols = flat.shape[1]
    both = np.concatenate([xc, xc * xc], axis=1)  # first and second moments in one product
    nls = default_sizes(n0) if sizes is None else np.asarray(sizes, int)
    if np.any(nls < 2):
        raise ValueError("resample sizes must be >= 2 (the sample std needs two values)")
    root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    res = np.empty((4, nls.size, s_cols))
    for k, nl in enumerate(nls):
        rng = np.random.default_rng(
            np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, int(nl)))
        )
        idx = rng.integers(0, n0, size=(resamples, int(nl)))
        # The count-vector product cost as much as gathering about N0 / 36 draws (measured
        # with two BLAS threads); N0 / 24 leaves room for a study worker's single thread.
        if nl * 24 <= n0:  # in blocks to bound memory
            m1 = np.empty((resamples, s_cols))
            m2 = np.empty_like(m1)
            blk = max(1, 2**24 // max(1, int(nl) * s_cols))
            for s0 in range(0, resamples, blk):
                g = xc[idx[s0 : s0 + blk]]  # (k, Nl, S)
                m1[s0 : s0 + blk] = g.mean(axis=1)
                m2[s0 : s0 + blk] = (g * g).mean(axis=1)
        else:  # a resample is a count vector; one matrix product for all speeds and both moments
            cells = (idx + (np.arange(resamples) * n0)[:, None]).ravel()
            counts = np.bincount(cells, minlength=resamples * n0).reshape(resamples, n0).astype(float)
            m = counts @ both / nl
            m1, m2 = m[:, :s_cols], m[:, s_cols:]
        var = np.maximum(m2 - m1 * m1, 0.0) * nl / (nl - 1)
        means, stds = m1 + shift, np.sqrt(var)
        res[:, k] = means.mean(0), means.std(0, ddof=1), stds.mean(0), stds.std(0, ddof=1)
    shape = (nls.size, *[x.sizes[d] for d in other])
    coords: dict[Hashable, Any] = {d: x[d] for d in other if d in x.coords}
    coords["size"] = ("size", nls, {"long_name": "resample size Nl"})
    units = samples.attrs.get("units", "")
    names = ("mean_of_means", "std_of_means", "mean_of_stds", "std_of_stds")
    return xr.Dataset(
        {n: (("size", *other), res[i].reshape(shape), {"units": units}) for i, n in enumerate(names)},
        coords=coords,
        attrs={"resamples": resamples, "n0": n0},
    )


def _power_law(n, a, b, c):
    return a * n**b + c


def fit_convergence(sizes: np.ndarray, sigma: np.ndarray) -> tuple[float, float, float]:
    """Least-squares fit of ``sigma_f(Nl) = a Nl^b + c`` (scipy ``curve_fit``).

    Returns NaNs when the fit is not determined: fewer than four finite points for
    three parameters, no spread at all (sigma_f = 0: every profile gives the same
    peak), or a fit that does not converge. No default exponent is substituted.
    """
    sizes = np.asarray(sizes, float)
    sigma = np.asarray(sigma, float)
    ok = np.isfinite(sigma)
    nan = (math.nan, math.nan, math.nan)
    if ok.sum() < 4 or not np.any(sigma[ok] > 0):
        return nan
    s0 = float(sigma[ok][0] * math.sqrt(sizes[ok][0]))
    try:
        popt, _ = scipy.optimize.curve_fit(_power_law, sizes[ok], sigma[ok], p0=(s0, -0.5, 0.0), maxfev=20000)
    except RuntimeError:
        return nan
    if not np.all(np.isfinite(popt)):
        return nan
    return tuple(float(v) for v in popt)  # type: ignore[return-value]


def relative_slope(size: np.ndarray | float, b: float) -> np.ndarray:
    """``s_r(Nl) = sigma_f'(Nl) / sigma_f'(5) = (Nl / 5)^(b - 1)``."""
    return (np.asarray(size, float) / 5.0) ** (b - 1.0)


def required_sample_size(b: float, s_limit: float, step: int = 2) -> float:
    """Smallest resample size on the grid 2, 4, 6, ... where ``s_r < s_limit``.

    The even grid reproduces the paper's worked example (b = -0.486 gives 112,
    178, 60, 38 for 1 %, 0.5 %, 2.5 %, 5 %); the exact root is
    ``5 s_limit^(1 / (b - 1))``.

    NaN when ``b`` is NaN (the convergence fit was not determined).
    """
    if math.isnan(b):
        return math.nan
    if not b < 1:
        return 0
    exact = 5.0 * s_limit ** (1.0 / (b - 1.0))
    n = step * math.floor(exact / step) + step  # strictly above the root
    return int(n)


def convergence(bs: xr.Dataset, limits: Sequence[float] = SLOPE_LIMITS) -> xr.Dataset:
    """Fit the bootstrap spreads and find the required sample sizes.

    For each of ``std_of_means`` and ``std_of_stds`` (and every speed) returns
    the fitted ``a``, ``b``, ``c`` and the ``required`` Nl per slope limit, and
    the 95 % confidence half-width ``1.96 sigma_Nl`` in % of the mean.
    """
    sizes = bs["size"].values
    out: dict[str, Any] = {}
    for stat, ref in (("means", "mean_of_means"), ("stds", "mean_of_stds")):
        da = bs[f"std_of_{stat}"]
        other = [d for d in da.dims if d != "size"]
        flat = da.transpose("size", ...).values.reshape(sizes.size, -1)
        abc = np.array([fit_convergence(sizes, flat[:, i]) for i in range(flat.shape[1])])
        req = np.array([[required_sample_size(b, s) for s in limits] for b in abc[:, 1]])
        shape = [da.sizes[d] for d in other]
        for i, name in enumerate("abc"):
            out[f"{name}_{stat}"] = (other, abc[:, i].reshape(shape))
        out[f"required_{stat}"] = ((*other, "slope_limit"), req.reshape((*shape, len(limits))))
        mean = bs[ref]
        out[f"confidence_{stat}"] = (100 * 1.96 * da / mean).assign_attrs(
            units="%", long_name="95 % half-width 1.96 sigma_Nl in % of the mean"
        )
    coords: dict[Hashable, Any] = {d: bs[d] for d in bs.coords if d != "size"}
    coords["slope_limit"] = ("slope_limit", np.asarray(limits, float))
    coords["size"] = bs["size"]
    return xr.Dataset(out, coords=coords)


# --------------------------------------------------------------------------------------
# Distribution fits (paper §3.4)

DISTRIBUTIONS = {
    "normal": (scipy.stats.norm, {}),
    "lognormal": (scipy.stats.lognorm, {"floc": 0.0}),
    "gev": (scipy.stats.genextreme, {}),
}


def n_bins(n: int) -> int:
    """Number of equiprobable chi-square bins: ``ceil(2 n^(2/5))`` (Mann-Wald rule), >= 5."""
    return max(5, math.ceil(2.0 * n**0.4))


def chi_square_test(x: np.ndarray, dist, params: tuple, n_fitted: int) -> tuple[float, float]:
    """Chi-square goodness of fit with equiprobable bins under the fitted distribution.

    Returns ``(statistic, p_value)`` with ``k - 1 - n_fitted`` degrees of freedom
    (scipy ``chisquare`` with ``ddof = n_fitted``).
    """
    x = np.asarray(x, float)
    k = n_bins(x.size)
    edges = dist.ppf(np.linspace(0, 1, k + 1)[1:-1], *params)
    observed = np.bincount(np.searchsorted(edges, x), minlength=k)
    expected = x.size / k
    stat = float(np.sum((observed - expected) ** 2) / expected)
    return stat, float(scipy.stats.chi2.sf(stat, k - 1 - n_fitted))


def _gev_nll(theta: np.ndarray, z: np.ndarray) -> tuple[float, np.ndarray]:
    """Negative log-likelihood of the GEV and its gradient in ``(loc, log scale, c)``.

    scipy's parametrisation: ``F = exp(-(1 - c y)^(1/c))``, ``y = (z - loc) / scale``,
    support ``1 - c y > 0``.
    """
    loc, log_scale, c = theta
    if not abs(log_scale) < 700.0:  # a trial step far outside (or NaN): reject it, no overflow
        return math.inf, np.zeros(3)
    scale = math.exp(log_scale)
    y = (z - loc) / scale
    arg = 1.0 - c * y
    if not np.all(arg > 0):
        return math.inf, np.zeros(3)
    if abs(c) < 1e-7:  # the Gumbel limit, approached continuously
        c = math.copysign(1e-7, c)
    log_arg = np.log(arg)
    t = np.exp(log_arg / c)
    inv = 1.0 / arg
    n = z.size
    f = n * log_scale - (1.0 / c - 1.0) * log_arg.sum() + t.sum()
    t_inv = t * inv
    y_inv = y * inv
    grad = np.array(
        [
            (-(1.0 - c) * inv.sum() + t_inv.sum()) / scale,
            n - (1.0 - c) * y_inv.sum() + (t_inv * y).sum(),
            log_arg.sum() / c**2 + (1.0 / c - 1.0) * y_inv.sum() - (t_inv * y / c + t * log_arg / c**2).sum(),
        ]
    )
    return float(f), grad


def _gev_lmoments(z: np.ndarray) -> np.ndarray:
    """Start ``(loc, log scale, c)`` from the sample L-moments (Hosking, Wallis & Wood 1985,
    Technometrics 27(3), eq. 15), moved inside the support if needed."""
    x = np.sort(z)
    n = x.size
    i = np.arange(n)
    b0 = x.mean()
    b1 = np.sum(i * x) / (n * (n - 1))
    b2 = np.sum(i * (i - 1) * x) / (n * (n - 1) * (n - 2))
    l1, l2, l3 = b0, 2 * b1 - b0, 6 * b2 - 6 * b1 + b0
    zz = 2.0 / (3.0 + l3 / l2) - math.log(2) / math.log(3)
    c = 7.8590 * zz + 2.9554 * zz * zz
    for _ in range(60):
        if abs(c) < 1e-6:
            c = 1e-6
        g = math.gamma(1 + c)
        scale = l2 * c / ((1 - 2.0 ** (-c)) * g)
        loc = l1 - scale * (1 - g) / c
        theta = np.array([loc, math.log(scale), c])
        if math.isfinite(_gev_nll(theta, z)[0]):
            return theta
        c *= 0.5  # towards the Gumbel limit, whose support is unbounded
    return np.array([l1 - 0.5772 * l2 / math.log(2), math.log(l2 / math.log(2)), 1e-6])


def _newton(fun, theta: np.ndarray, z: np.ndarray, iterations: int = 50) -> np.ndarray | None:
    """Minimise ``fun(theta, z) -> (f, grad)`` by damped Newton steps; None if the
    Hessian is not positive definite on the way."""
    f, g = fun(theta, z)
    for _ in range(iterations):
        h = np.empty((3, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1e-6 * max(1.0, abs(theta[k]))
            h[:, k] = (fun(theta + e, z)[1] - fun(theta - e, z)[1]) / (2 * e[k])
        h = 0.5 * (h + h.T)
        try:
            step = scipy.linalg.solve(h, g, assume_a="pos")
        except (np.linalg.LinAlgError, ValueError):
            return None
        t = 1.0
        for _ in range(40):
            trial = theta - t * step
            ft, gt = fun(trial, z)
            if ft <= f - 1e-4 * t * float(g @ step):
                break
            t *= 0.5
        else:
            return theta  # no decrease possible: at the optimum to rounding
        theta, f, g = trial, ft, gt
        if np.max(np.abs(t * step)) < 1e-10 or np.max(np.abs(g)) < 1e-9 * z.size:
            break
    return theta


def fit_gev(x: np.ndarray) -> tuple[float, float, float]:
    """Maximum-likelihood fit of the generalised extreme value distribution.

    The data are standardised (the shape is scale-free; a scale of 1e-4 m around a
    location of 5e-3 m is badly conditioned otherwise), the fit starts from the
    L-moment estimate and the log-likelihood is maximised by Newton's method (analytic
    gradient, Hessian by differences of it, backtracking), BFGS where that fails. It
    reaches the maximum that ``scipy.stats.genextreme.fit`` approaches (never a lower
    likelihood on the tested data, sometimes a clearly higher one) some 50 times faster.

    Returns
    -------
    (c, loc, scale)
        In ``scipy.stats.genextreme``'s parametrisation (c > 0: bounded upper tail).
    """
    x = np.asarray(x, float)
    mean, sd = float(x.mean()), float(x.std())
    z = (x - mean) / sd
    theta = _newton(_gev_nll, _gev_lmoments(z), z)
    if theta is None:  # no positive-definite Hessian on the way: quasi-Newton instead
        theta0 = _gev_lmoments(z)
        with np.errstate(all="ignore"):
            res = scipy.optimize.minimize(
                _gev_nll, theta0, args=(z,), jac=True, method="BFGS", options={"gtol": 1e-9}
            )
        theta = res.x if math.isfinite(res.fun) and res.fun <= _gev_nll(theta0, z)[0] else theta0
    loc, log_scale, c = (float(t) for t in theta)
    return c, mean + sd * loc, sd * math.exp(log_scale)


def fit_distributions(
    peaks: xr.DataArray, alpha: float = 0.05, distributions: Sequence[str] = ("normal", "lognormal", "gev")
) -> xr.Dataset:
    """Fit each distribution to the peaks at every speed and test it.

    Returns ``params(distribution, speed, param)``, ``statistic``, ``p_value`` and
    ``accepted`` (p >= alpha) per distribution and speed, plus the acceptance rate
    and mean p-value across speeds in the attributes and as variables. A fit that
    fails numerically leaves NaN there and is flagged in ``failed``; fewer than 8
    values or all equal leave NaN unflagged (nothing to fit).
    """
    x = peaks.transpose("speed", "profile").values
    nd, ns = len(distributions), x.shape[0]
    params = np.full((nd, ns, 3), np.nan)
    stat = np.full((nd, ns), np.nan)
    pval = np.full((nd, ns), np.nan)
    failed = np.zeros((nd, ns), bool)
    for i, name in enumerate(distributions):
        dist, fixed = DISTRIBUTIONS[name]
        for s in range(ns):
            xs = x[s]
            if xs.size < 8 or np.ptp(xs) == 0:
                continue
            try:
                pr = fit_gev(xs) if name == "gev" else dist.fit(xs, **fixed)
                st, pv = chi_square_test(xs, dist, pr, len(pr) - len(fixed))
            except (ArithmeticError, ValueError, np.linalg.LinAlgError):
                # One sample the optimiser cannot fit: not estimable (NaN, flagged in
                # ``failed``), not the end of a study's summary.
                failed[i, s] = True
                continue
            params[i, s, : len(pr)] = pr
            stat[i, s], pval[i, s] = st, pv
    accepted = pval >= alpha
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # no speed fitted: NaN, reported
        rate = np.nanmean(np.where(np.isnan(pval), np.nan, accepted), axis=1)
        mean_p = np.nanmean(pval, axis=1)
    ds = xr.Dataset(
        {
            "params": (("distribution", "speed", "param"), params),
            "statistic": (("distribution", "speed"), stat),
            "p_value": (("distribution", "speed"), pval),
            "accepted": (("distribution", "speed"), accepted),
            "failed": (("distribution", "speed"), failed),
            "acceptance_rate": ("distribution", rate),
            "mean_p_value": ("distribution", mean_p),
        },
        coords={
            "distribution": list(distributions),
            "speed": peaks["speed"].values,
            "param": ["p0", "p1", "p2"],
        },
        attrs={
            "alpha": alpha,
            "bins": f"equiprobable, ceil(2 N^0.4) = {n_bins(x.shape[1])}",
            "params": "scipy.stats order: norm (loc, scale), lognorm (s, loc=0, scale), "
            "genextreme (c, loc, scale)",
        },
    )
    return ds


# --------------------------------------------------------------------------------------
# Design values (paper eqs. 19-21)


def chi_sls_normal(mean: np.ndarray, std: np.ndarray, pf: float = 1e-3) -> np.ndarray:
    """``chi_SLS = mu + z sigma``, ``z = Phi^-1(1 - pf)`` (3.0902 for pf = 1e-3)."""
    return np.asarray(mean) + scipy.stats.norm.isf(pf) * np.asarray(std)


def chi_sls_lognormal(mean: np.ndarray, std: np.ndarray, pf: float = 1e-3) -> np.ndarray:
    """Log-normal quantile from mean and std: ``exp(m + s z)``.

    ``m = ln(mu / sqrt(1 + sigma^2/mu^2))``, ``s^2 = ln(1 + sigma^2/mu^2)``.
    """
    mean, std = np.asarray(mean, float), np.asarray(std, float)
    cv2 = (std / mean) ** 2
    m = np.log(mean / np.sqrt(1 + cv2))
    s = np.sqrt(np.log(1 + cv2))
    return np.exp(m + s * scipy.stats.norm.isf(pf))


def design_values(stats: xr.Dataset, pf: float = 1e-3) -> xr.Dataset:
    """chi_SLS per speed: deflection from the normal model, acceleration from the log-normal."""
    return xr.Dataset(
        {
            "chi_sls_deflection": (
                stats["mean_amplification_deflection"].dims,
                chi_sls_normal(
                    stats["mean_amplification_deflection"].values,
                    stats["std_amplification_deflection"].values,
                    pf,
                ),
                {"units": "1", "pf": pf, "model": "normal"},
            ),
            "chi_sls_acceleration": (
                stats["mean_amplification_acceleration"].dims,
                chi_sls_lognormal(
                    stats["mean_amplification_acceleration"].values,
                    stats["std_amplification_acceleration"].values,
                    pf,
                ),
                {"units": "1", "pf": pf, "model": "lognormal"},
            ),
        },
        coords={"speed": stats["speed"]},
    )


def bootstrap_interval(
    amplification: np.ndarray,
    statistic: str,
    pf: float = 1e-3,
    resamples: int = 2000,
    level: float = 0.95,
    seed: int | np.random.SeedSequence = 0,
) -> tuple[float, float]:
    """Percentile bootstrap interval of one amplification statistic at one system and speed.

    The N0 amplification factors are resampled with replacement (K = ``resamples``
    samples of N0) and the statistic is computed on each; the interval is the
    ((1 - level)/2, (1 + level)/2) percentiles of the K values (Efron & Tibshirani
    1993, §13.3). It is the sampling error of the statistic where it is evaluated; a
    maximum over many systems and speeds is in addition biased upward by the selection.

    Parameters
    ----------
    amplification : numpy.ndarray
        Peak / reference of the N0 random profiles [-] (NaNs dropped).
    statistic : {"mean", "std", "chi_sls_normal", "chi_sls_lognormal"}
        The mean, the sample std (ddof = 1), or χ_SLS at ``pf`` from the normal or the
        log-normal model of the resampled mean and std (paper eqs. 19-21).
    pf : float
        Exceedance probability of χ_SLS.
    resamples : int
        K.
    level : float
        Coverage of the interval.
    seed : int or SeedSequence
        Seed of the resampling.

    Returns
    -------
    (low, high) : tuple of float
        The interval, or (NaN, NaN) with fewer than two finite values.
    """
    x = np.asarray(amplification, float).ravel()
    x = x[np.isfinite(x)]
    if x.size < 2:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    draws = x[rng.integers(0, x.size, size=(resamples, x.size))]
    mean, std = draws.mean(axis=1), draws.std(axis=1, ddof=1)
    values = {
        "mean": lambda: mean,
        "std": lambda: std,
        "chi_sls_normal": lambda: chi_sls_normal(mean, std, pf),
        "chi_sls_lognormal": lambda: chi_sls_lognormal(mean, std, pf),
    }
    if statistic not in values:
        raise ValueError(f"statistic must be one of {sorted(values)}, not {statistic!r}")
    lo, hi = np.percentile(values[statistic](), [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


# --------------------------------------------------------------------------------------
# Everything a run reports


def analyse(
    ds: xr.Dataset,
    pf: float = 1e-3,
    resamples: int = 5000,
    seed: int = 0,
    limits: Sequence[float] = SLOPE_LIMITS,
    with_bootstrap: bool = True,
) -> xr.Dataset:
    """Statistics, amplification factors, design values and bootstrap sample sizes.

    Returns one Dataset (dimension ``speed``, and ``slope_limit`` for the
    required sample sizes) to merge into the results.
    """
    stats = response_statistics(ds)
    out = xr.merge([stats, design_values(stats, pf)])
    if with_bootstrap:
        attrs = {
            "units": "count",
            "definition": "smallest even Nl with s_r below the slope limit (paper §3.2)",
            "resamples": resamples,
            "seed": seed,
        }
        reasons = {q: not_estimable_reason(ds[f"peak_{q}"], MIN_BOOTSTRAP_PROFILES) for q, _ in QUANTITIES}
        fit = [q for q, reason in reasons.items() if reason is None]
        if fit:
            # One call for every quantity that can be estimated: the draws are the same for
            # all columns (one seed per resample size), so they are drawn and counted once.
            stacked = xr.concat([ds[f"peak_{q}"] for q in fit], dim="quantity", coords="minimal")
            cv_all = convergence(bootstrap(stacked, resamples=resamples, seed=seed), limits)
        for q, _ in QUANTITIES:
            peaks = ds[f"peak_{q}"]
            reason = reasons[q]
            if reason is None:
                cv = cv_all.isel(quantity=fit.index(q))
                out[f"required_profiles_mean_{q}"] = cv["required_means"].assign_attrs(attrs)
                out[f"required_profiles_std_{q}"] = cv["required_stds"].assign_attrs(attrs)
                continue
            for stat in ("mean", "std"):
                out[f"required_profiles_{stat}_{q}"] = xr.DataArray(
                    np.full((peaks.sizes["speed"], len(limits)), np.nan),
                    dims=("speed", "slope_limit"),
                    coords={"speed": peaks["speed"], "slope_limit": np.asarray(limits, float)},
                    attrs={**attrs, "not_estimable": reason},
                )
    return out


def summary(ds: xr.Dataset, pf: float = 1e-3, acceleration_limit: float = 3.5) -> dict:
    """The headline numbers of a run as a JSON-ready dict (maxima over speed).

    A number that cannot be estimated (one profile, no spread, too few profiles for
    the bootstrap fit, a zero reference peak) is None, and ``not_estimable`` maps its
    key to the reason; the dict has no NaN (``json.dumps(..., allow_nan=False)`` works).

    ``peak_acceleration_limit_exceeded`` is true when, at some speed, the design
    acceleration ``reference x chi_SLS,acc`` (exceedance probability pf) exceeds
    ``acceleration_limit``; ``limit_exceeded_speeds`` lists those speeds.
    """
    from .eurocode import eurocode_check

    speeds = ds["speed"].values

    def at_max(name: str) -> tuple[float, float]:
        vals = ds[name].values
        if not np.isfinite(vals).any():
            return float("nan"), float("nan")
        k = int(np.nanargmax(vals))
        return float(vals[k]), float(speeds[k])

    out: dict = {"profiles": int(ds.sizes["profile"]), "speeds": [float(speeds.min()), float(speeds.max())]}
    for key in (
        "mean_amplification_deflection",
        "mean_amplification_acceleration",
        "std_amplification_deflection",
        "std_amplification_acceleration",
        "chi_sls_deflection",
        "chi_sls_acceleration",
        "mean_deflection",
        "mean_acceleration",
        "reference_deflection",
        "reference_acceleration",
    ):
        if key in ds:
            value, speed = at_max(key)
            name = key if key.startswith("chi_sls") else f"max_{key}"
            out[name] = value
            out[f"{name}_speed"] = speed
    span, freq = float(ds.attrs["span"]), float(ds.attrs["frequency"])
    ec = eurocode_check(span, freq, float(speeds.max()))
    out["chi_ec"] = ec.chi_ec
    out["chi_ec_careful_maintenance"] = ec.chi_ec_careful
    out["eurocode"] = ec.to_dict()
    reasons: dict[str, str] = {}
    for q, _ in QUANTITIES:
        why = not_estimable_reason(ds[f"peak_{q}"])
        ref = ds[f"reference_peak_{q}"].values
        if why is None and not np.all(ref > 0):
            why = f"the perfect-rail peak {q} is 0 at some speed: no amplification factor"
        if why is not None:
            for key in (f"max_std_amplification_{q}", f"chi_sls_{q}"):
                if key in out and not math.isfinite(out[key]):
                    reasons[key] = reasons[f"{key}_speed"] = why
    req: dict[str, float] = {}
    by_stat: dict[str, dict[str, float]] = {}
    for k, lim in enumerate(ds["slope_limit"].values if "slope_limit" in ds.coords else []):
        label = f"{100 * lim:g}%"
        values = []
        for q, _ in QUANTITIES:
            for stat in ("mean", "std"):
                name = f"required_profiles_{stat}_{q}"
                if name in ds:
                    v = ds[name].isel(slope_limit=k).values
                    worst = float(np.nanmax(v)) if np.isfinite(v).any() else math.nan
                    by_stat.setdefault(f"{stat}_{q}", {})[label] = worst
                    values.append(worst)
                    if not math.isfinite(worst):
                        reasons[f"required_profiles_by_statistic.{stat}_{q}.{label}"] = ds[name].attrs.get(
                            "not_estimable", "the convergence fit is not determined"
                        )
        finite = [v for v in values if math.isfinite(v)]
        req[label] = max(finite) if finite and len(finite) == len(values) else math.nan
        if not math.isfinite(req[label]):
            reasons[f"required_profiles.{label}"] = next(
                (r for key, r in reasons.items() if key.endswith(f".{label}")),
                "the convergence fit is not determined",
            )
    out["required_profiles"] = req
    out["required_profiles_definition"] = REQUIRED_PROFILES_DEFINITION
    out["required_profiles_by_statistic"] = by_stat
    if "chi_sls_acceleration" in ds:
        design = ds["reference_acceleration"].values * ds["chi_sls_acceleration"].values
        out["peak_acceleration_limit"] = acceleration_limit
        if np.isfinite(design).all():
            over = speeds[design > acceleration_limit]
            out["design_acceleration_max"] = float(np.max(design))
            out["peak_acceleration_limit_exceeded"] = bool(over.size)
            out["limit_exceeded_speeds"] = [float(v) for v in over]
        else:
            why = reasons.get(
                "chi_sls_acceleration", "chi_SLS of acceleration is not estimable at some speed"
            )
            out["design_acceleration_max"] = math.nan
            out["peak_acceleration_limit_exceeded"] = None
            reasons["design_acceleration_max"] = reasons["peak_acceleration_limit_exceeded"] = why
    out["max_peak_acceleration_any_profile"] = (
        float(ds["peak_acceleration"].max()) if ds.sizes["profile"] else math.nan
    )
    out["pf"] = pf
    out = json_ready(out, reasons)
    out["not_estimable"] = reasons
    return out


def range_notes(ds: xr.Dataset) -> list[str]:
    """Warnings about the speed range: the governing peak at its last speed.

    A peak response that is largest at the fastest speed run may grow beyond it (the
    resonance may lie above the range), so the maximum over speeds is then a lower bound.
    """
    speeds = ds["speed"].values
    if speeds.size < 2:
        return []
    notes = []
    for q, _ in QUANTITIES:
        name = f"mean_{q}" if f"mean_{q}" in ds and ds.sizes["profile"] else f"reference_peak_{q}"
        vals = ds[name].values
        if np.isfinite(vals).any() and speeds[int(np.nanargmax(vals))] == speeds.max():
            notes.append(
                f"the largest peak {q} is at the last speed, {speeds.max():g} m/s: it may "
                f"grow above the speed range (extend the speeds)"
            )
    return notes


def statistics_table(ds: xr.Dataset) -> list[dict]:
    """One row per speed for ``statistics.csv``."""
    cols = [
        "reference_deflection",
        "mean_deflection",
        "std_deflection",
        "q95_deflection",
        "mean_amplification_deflection",
        "std_amplification_deflection",
        "q95_amplification_deflection",
        "chi_sls_deflection",
        "reference_acceleration",
        "mean_acceleration",
        "std_acceleration",
        "q95_acceleration",
        "mean_amplification_acceleration",
        "std_amplification_acceleration",
        "q95_amplification_acceleration",
        "chi_sls_acceleration",
    ]
    rows = []
    for k, v in enumerate(ds["speed"].values):
        row = {"speed": float(v)}
        for c in cols:
            if c in ds:
                row[c] = float(ds[c].values[k])
        rows.append(row)
    return rows
