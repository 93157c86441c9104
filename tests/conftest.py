import numpy as np
import pytest

from railbridge.bridge import Bridge
from railbridge.trains import get_train


@pytest.fixture(scope="session")
def case_bridge() -> Bridge:
    """The paper's case-study bridge (paper §3.1)."""
    return Bridge(30.0, 9.47e5, 3.15, 0.01, 5)


@pytest.fixture(scope="session")
def railjet():
    return get_train("railjet")


@pytest.fixture(scope="session")
def cantero_bridge() -> Bridge:
    """VBI-2D sprung-mass benchmark beam (Cantero, VBI-2D verification suite): L = 25 m,
    EI = 3.5e10 * 1.3901."""
    span = 25.0
    return Bridge.from_stiffness(span, 18358.0 * span, 3.5e10 * 1.3901, 0.0, 5)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
