"""Simply supported Euler–Bernoulli beam bridge by modal superposition.

Signs and coordinates are those of ``docs/model.md`` ("Sign conventions", the one
place they are defined): ``w`` positive downward, ``x = 0`` at the entry support.

References
----------
.. [1] Salcher, P., Adam, C., Kuisle, A. (2019). A stochastic view on the effect
   of random rail irregularities on railway bridge vibrations. Structure and
   Infrastructure Engineering 15(12), 1649-1664, §2.2, eqs. (2)-(5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Bridge", "bending_stiffness", "sine_modes"]


def sine_modes(x: np.ndarray, span: float, modes: int, derivative: int = 0) -> np.ndarray:
    """``sin(n pi x / L)``, n = 1..modes, or its x-derivatives; 0 outside ``[0, L]``.

    Returns an array of shape ``x.shape + (modes,)`` in units of 1/m^derivative.
    """
    x = np.asarray(x, float)
    k = np.arange(1, modes + 1) * math.pi / span
    arg = x[..., None] * k
    if derivative == 0:
        out = np.sin(arg)
    elif derivative == 1:
        out = k * np.cos(arg)
    elif derivative == 2:
        out = -(k**2) * np.sin(arg)
    else:
        raise ValueError("derivative must be 0, 1 or 2")
    inside = (x >= 0.0) & (x <= span)
    return np.where(inside[..., None], out, 0.0)


def bending_stiffness(span: float, mass: float, frequency: float) -> float:
    """Bending stiffness EI that gives a first bending frequency.

    Parameters
    ----------
    span : float
        Span L [m].
    mass : float
        Total mass M [kg]; the mass per unit length is ``mu = M / L``.
    frequency : float
        First bending frequency f1 [Hz].

    Returns
    -------
    float
        EI [N m^2] from ``EI = mu (2 pi f1)^2 (L / pi)^4`` [1]_.
    """
    mu = mass / span
    return mu * (2.0 * math.pi * frequency) ** 2 * (span / math.pi) ** 4


@dataclass(frozen=True)
class Bridge:
    """A simply supported, uniform Euler–Bernoulli beam.

    Parameters
    ----------
    span : float
        Span L [m].
    mass : float
        Total mass M [kg] (structure, ballast, sleepers and rails).
    frequency : float
        First bending frequency f1 [Hz].
    damping : float
        Modal damping ratio zeta [-], equal in all modes (0.01 is 1 %).
    modes : int
        Number of bending modes N kept in the modal expansion (paper: 5).
    """

    span: float
    mass: float
    frequency: float
    damping: float = 0.01
    modes: int = 5

    def __post_init__(self) -> None:
        for name in ("span", "mass", "frequency"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"bridge {name} must be a positive finite number, got {value!r}")
        if not (0.0 <= self.damping < 1.0):
            raise ValueError(f"bridge damping must be in [0, 1), got {self.damping!r}")
        if int(self.modes) != self.modes or self.modes < 1:
            raise ValueError(f"bridge modes must be a positive integer, got {self.modes!r}")

    @classmethod
    def from_stiffness(
        cls, span: float, mass: float, bending_stiffness: float, damping: float = 0.01, modes: int = 5
    ) -> Bridge:
        """Build a bridge from EI [N m^2] instead of the first frequency."""
        mu = mass / span
        f1 = (math.pi / span) ** 2 * math.sqrt(bending_stiffness / mu) / (2.0 * math.pi)
        return cls(span=span, mass=mass, frequency=f1, damping=damping, modes=modes)

    @property
    def mass_per_length(self) -> float:
        """Mass per unit length mu [kg/m]."""
        return self.mass / self.span

    @property
    def bending_stiffness(self) -> float:
        """Bending stiffness EI [N m^2]."""
        return bending_stiffness(self.span, self.mass, self.frequency)

    @property
    def modal_mass(self) -> float:
        """Modal mass of every mode, ``mu L / 2`` [kg] (mode shapes ``sin(n pi x / L)``)."""
        return 0.5 * self.mass

    @property
    def mode_numbers(self) -> np.ndarray:
        """Mode numbers 1..N."""
        return np.arange(1, self.modes + 1)

    @property
    def angular_frequencies(self) -> np.ndarray:
        """Circular frequencies ``omega_n = n^2 omega_1`` [rad/s]."""
        return self.mode_numbers**2 * (2.0 * math.pi * self.frequency)

    @property
    def frequencies(self) -> np.ndarray:
        """Natural frequencies ``f_n = n^2 f_1`` [Hz]."""
        return self.mode_numbers**2 * self.frequency

    @property
    def critical_speed(self) -> float:
        """Frýba's critical speed ``v_cr = (pi / L) sqrt(EI / mu)`` [m/s]."""
        return math.pi / self.span * math.sqrt(self.bending_stiffness / self.mass_per_length)

    def mode_shapes(self, x: np.ndarray, derivative: int = 0) -> np.ndarray:
        """Mode shapes ``phi_n(x) = sin(n pi x / L)`` or their x-derivatives.

        Parameters
        ----------
        x : array_like
            Positions along the span [m]. Outside ``[0, L]`` the shapes are 0
            (the approach and exit track is rigid).
        derivative : {0, 1, 2}
            Order of the derivative with respect to x (units 1/m^derivative).

        Returns
        -------
        numpy.ndarray
            Array of shape ``x.shape + (N,)``.
        """
        return sine_modes(x, self.span, self.modes, derivative)
