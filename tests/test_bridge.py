import math

import numpy as np
import pytest

from railbridge.bridge import Bridge, bending_stiffness


def test_stiffness_frequency_round_trip():
    b = Bridge(30.0, 9.47e5, 3.15, 0.01, 5)
    b2 = Bridge.from_stiffness(30.0, 9.47e5, b.bending_stiffness)
    assert b2.frequency == pytest.approx(3.15, rel=1e-12)
    # An independent computation: the first eigenvalue of the beam equation
    # EI w^(4) = omega^2 mu w, simply supported, by finite differences (w = w" = 0 at the
    # supports, so the fourth difference is the square of the Dirichlet second
    # difference); the O(h^2) error is 0.0004 % at 800 intervals.
    L, mu = 30.0, 9.47e5 / 30.0
    n = 800
    h = L / n
    d2 = (np.diag(-2.0 * np.ones(n - 1)) + np.diag(np.ones(n - 2), 1) + np.diag(np.ones(n - 2), -1)) / h**2
    lam = np.linalg.eigvalsh(d2 @ d2)[0]
    f1 = math.sqrt(bending_stiffness(L, 9.47e5, 3.15) / mu * lam) / (2 * math.pi)
    assert f1 == pytest.approx(3.15, rel=2e-5)


def test_modes_follow_n_squared_and_modal_mass():
    b = Bridge(20.0, 4e5, 5.0, 0.02, 4)
    np.testing.assert_allclose(b.frequencies, [5, 20, 45, 80])
    assert b.modal_mass == pytest.approx(2e5)
    # The modal mass is the integral of mu phi_n^2 over the span.
    x = np.linspace(0, 20, 20001)
    phi = b.mode_shapes(x)
    np.testing.assert_allclose(np.trapezoid(b.mass_per_length * phi**2, x, axis=0), 2e5, rtol=1e-6)


def test_mode_shapes_vanish_off_the_bridge():
    b = Bridge(10.0, 1e5, 8.0)
    assert np.all(b.mode_shapes(np.array([-1.0, 10.5]), 1) == 0)
    np.testing.assert_allclose(b.mode_shapes(np.array([5.0]))[0, :3], [1, 0, -1], atol=1e-12)


@pytest.mark.parametrize("kw", [dict(span=-1.0), dict(mass=0.0), dict(damping=1.0), dict(modes=0)])
def test_bad_bridge_rejected(kw):
    args = dict(span=30.0, mass=1e6, frequency=3.0, damping=0.01, modes=5) | kw
    with pytest.raises(ValueError, match=f"bridge {next(iter(kw))}"):  # names the argument
        Bridge(**args)
