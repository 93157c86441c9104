"""Response statistics over the profiles: moments, quantiles, amplification factors.

Amplification factor ``chi = peak with irregular rails / peak with perfect rails``
per profile and speed (paper §3-§4).
"""

from __future__ import annotations

import xarray as xr

__all__ = ["response_statistics"]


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
        factors' ``mean_amplification_*`` and ``std_amplification_*`` [-].
    """
    out = {}
    for q, unit in (("deflection", "m"), ("acceleration", "m/s^2")):
        peaks = ds[f"peak_{q}"]
        ref = ds[f"reference_peak_{q}"]
        ddof = 1 if peaks.sizes["profile"] > 1 else 0
        out[f"mean_{q}"] = peaks.mean("profile").assign_attrs(units=unit)
        out[f"std_{q}"] = peaks.std("profile", ddof=ddof).assign_attrs(units=unit)
        out[f"q{round(quantile * 100)}_{q}"] = (
            peaks.quantile(quantile, dim="profile").drop_vars("quantile").assign_attrs(units=unit))
        out[f"reference_{q}"] = ref.assign_attrs(units=unit)
        chi = peaks / ref
        out[f"mean_amplification_{q}"] = chi.mean("profile").assign_attrs(units="1")
        out[f"std_amplification_{q}"] = chi.std("profile", ddof=ddof).assign_attrs(units="1")
    return xr.Dataset(out)
