import math

import numpy as np
import pytest

from railbridge.bridge import Bridge, bending_stiffness


def test_stiffness_frequency_round_trip():
    b = Bridge(30.0, 9.47e5, 3.15, 0.01, 5)
    b2 = Bridge.from_stiffness(30.0, 9.47e5, b.bending_stiffness)
    assert b2.frequency == pytest.approx(3.15, rel=1e-12)
    # Paper §2.2: EI = mu (2 pi f1)^2 (L / pi)^4
    mu = 9.47e5 / 30
    assert bending_stiffness(30.0, 9.47e5, 3.15) == pytest.approx(
        mu * (2 * math.pi * 3.15) ** 2 * (30 / math.pi) ** 4, rel=1e-14)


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
    with pytest.raises(ValueError):
        Bridge(**args)
