"""railbridge: dynamics of simply supported railway bridges under high-speed trains
with random rail irregularities (fully coupled vehicle–bridge interaction, Monte Carlo).

The method follows Salcher, Adam & Kuisle (2019), "A stochastic view on the effect of
random rail irregularities on railway bridge vibrations", Structure and Infrastructure
Engineering 15(12).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("railbridge")
except PackageNotFoundError:  # pragma: no cover
    __version__ = "0.0.0"

from .bridge import Bridge
from .irregularity import fra_spectrum, german_spectrum, harmonic_profiles
from .simulate import simulate, time_history
from .trains import Train, get_train, load_train

__all__ = [
    "Bridge",
    "Train",
    "get_train",
    "load_train",
    "german_spectrum",
    "fra_spectrum",
    "harmonic_profiles",
    "simulate",
    "time_history",
    "__version__",
]
