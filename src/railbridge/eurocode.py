"""EN 1991-2 (2003) quantities used by the paper: frequency band, damping, phi, chi_EC.

References
----------
.. [1] EN 1991-2:2003, Actions on structures - Part 2: Traffic loads on bridges,
   §6.4.4 (Fig. 6.10, frequency limits), §6.4.6.3.1 (Table 6.6, damping),
   §6.4.6.3.1 (additional damping, Fig. 6.15), Annex C (irregularity factor phi''),
   §6.4.6.5 (deck acceleration limits); the paper §2.1, eq. (1), for the enhancement φ.
.. [2] Paper, eq. (1): phi = alpha/100 [56 e^{-(L/10)^2} + 50 (L n0 / 80 - 1) e^{-(L/20)^2}].
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = [
    "frequency_upper",
    "frequency_lower",
    "damping_lower_limit",
    "additional_damping",
    "irregularity_factor",
    "chi_ec",
    "ACCELERATION_LIMIT_BALLASTED",
    "ACCELERATION_LIMIT_DIRECT_FASTENING",
    "EurocodeCheck",
    "eurocode_check",
]

#: Peak deck acceleration limit for ballasted track [m/s^2] (EN 1990 A2.4.4.2.1).
ACCELERATION_LIMIT_BALLASTED = 3.5
#: Peak deck acceleration limit for direct-fastened track [m/s^2].
ACCELERATION_LIMIT_DIRECT_FASTENING = 5.0


def frequency_upper(span: float | np.ndarray) -> float | np.ndarray:
    """Upper limit of the first bending frequency, ``94.76 L^-0.748`` [Hz] (L in m)."""
    return 94.76 * np.asarray(span, float) ** -0.748


def frequency_lower(span: float | np.ndarray) -> float | np.ndarray:
    """Lower limit of the first bending frequency [Hz].

    ``80 / L`` for 4 <= L <= 20 m, ``23.58 L^-0.592`` for 20 < L <= 100 m.
    """
    L = np.asarray(span, float)
    return np.where(L <= 20.0, 80.0 / L, 23.58 * L**-0.592)


_TABLE_6_6 = {  # (base %, slope % per m below 20 m)
    "steel": (0.5, 0.125),
    "prestressed": (1.0, 0.07),
    "reinforced": (1.5, 0.07),
}


def damping_lower_limit(span: float | np.ndarray, kind: str) -> float | np.ndarray:
    """Lower limit of the damping ratio, EN 1991-2 Table 6.6, as a ratio (not %).

    Parameters
    ----------
    span : float
        Span L [m].
    kind : {"steel", "prestressed", "reinforced"}
        Steel and composite; prestressed concrete; filler beam and reinforced concrete.
    """
    if kind not in _TABLE_6_6:
        raise ValueError(f"damping kind must be one of {sorted(_TABLE_6_6)}, got {kind!r}")
    base, slope = _TABLE_6_6[kind]
    L = np.asarray(span, float)
    pct = np.where(L < 20.0, base + slope * (20.0 - L), base)
    return pct / 100.0


def additional_damping(span: float | np.ndarray) -> float | np.ndarray:
    """Additional damping for train-bridge interaction, L < 30 m, as a ratio (0 beyond)."""
    L = np.asarray(span, float)
    pct = (0.0187 * L - 0.00064 * L**2) / (1 - 0.0441 * L - 0.0044 * L**2 + 0.000255 * L**3)
    return np.where(L < 30.0, pct, 0.0) / 100.0


def irregularity_factor(span: float, frequency: float, speed: float | np.ndarray) -> np.ndarray:
    """EN 1991-2 track-irregularity factor phi (paper eq. 1) [-].

    Parameters
    ----------
    span : float
        Span L [m].
    frequency : float
        First bending frequency n0 [Hz].
    speed : float or array
        Train speed v [m/s]; ``alpha = min(v / 22, 1)``.
    """
    alpha = np.minimum(np.asarray(speed, float) / 22.0, 1.0)
    L = float(span)
    return (
        alpha
        / 100.0
        * (
            56.0 * math.exp(-((L / 10.0) ** 2))
            + 50.0 * (L * frequency / 80.0 - 1.0) * math.exp(-((L / 20.0) ** 2))
        )
    )


def chi_ec(
    span: float, frequency: float, speed: float | np.ndarray = 22.0, careful_maintenance: bool = False
) -> np.ndarray:
    """Eurocode amplification ``1 + phi`` (standard track) or ``1 + phi/2`` (carefully maintained)."""
    phi = irregularity_factor(span, frequency, speed)
    return 1.0 + (0.5 * phi if careful_maintenance else phi)


@dataclass(frozen=True)
class EurocodeCheck:
    """EN 1991-2 quantities for one bridge (ratios, not %)."""

    span: float
    frequency: float
    speed: float
    frequency_lower: float
    frequency_upper: float
    frequency_in_band: bool
    damping_steel: float
    damping_prestressed: float
    damping_reinforced: float
    additional_damping: float
    phi: float
    chi_ec: float
    chi_ec_careful: float
    acceleration_limit_ballasted: float = ACCELERATION_LIMIT_BALLASTED
    acceleration_limit_direct_fastening: float = ACCELERATION_LIMIT_DIRECT_FASTENING

    def to_dict(self) -> dict:
        return asdict(self)


def eurocode_check(span: float, frequency: float, speed: float = 22.0) -> EurocodeCheck:
    """All EN 1991-2 quantities of the paper for a bridge (speed [m/s] enters alpha only)."""
    lo, hi = float(frequency_lower(span)), float(frequency_upper(span))
    phi = float(irregularity_factor(span, frequency, speed))
    return EurocodeCheck(
        span=float(span),
        frequency=float(frequency),
        speed=float(speed),
        frequency_lower=lo,
        frequency_upper=hi,
        frequency_in_band=bool(lo <= frequency <= hi),
        damping_steel=float(damping_lower_limit(span, "steel")),
        damping_prestressed=float(damping_lower_limit(span, "prestressed")),
        damping_reinforced=float(damping_lower_limit(span, "reinforced")),
        additional_damping=float(additional_damping(span)),
        phi=phi,
        chi_ec=1.0 + phi,
        chi_ec_careful=1.0 + 0.5 * phi,
    )
