"""Physics properties that need no reference values (hypothesis where it fits)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from railbridge.bridge import Bridge
from railbridge.irregularity import HarmonicProfiles, german_spectrum, harmonic_profiles
from railbridge.simulate import simulate, time_history
from railbridge.system import build_system, initial_state, integrate_numpy, wheel_input
from railbridge.trains import Train, get_train
from railbridge.vehicles import MovingForce

FAST = settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
BRIDGE = Bridge(25.0, 6e5, 4.0, 0.015, 4)
TWO = Train("two coaches", get_train("railjet").vehicles[1:3])


def _dyn(th):
    """Response minus the perfect-rail reference (profile -1)."""
    w = th.deflection.values
    a = th.acceleration.values
    return w[:, :, 1:] - w[:, :, :1], a[:, :, 1:] - a[:, :, :1]


@FAST
@given(
    speed=st.floats(20.0, 90.0),
    quality=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**31),
    factor=st.floats(0.3, 3.0),
)
def test_linear_in_the_irregularity(speed, quality, seed, factor):
    prof = harmonic_profiles(german_spectrum(quality), 2, 200, seed)
    kw = dict(points=[6.25, 12.5], approach=5.0, free_vibration=0.2, time_step=1e-3)
    w1, a1 = _dyn(time_history(BRIDGE, TWO, speed, prof, **kw))
    w2, a2 = _dyn(time_history(BRIDGE, TWO, speed, prof.scaled(factor), **kw))
    np.testing.assert_allclose(w2, factor * w1, rtol=1e-7, atol=1e-9 * np.abs(w1).max())
    np.testing.assert_allclose(a2, factor * a1, rtol=1e-7, atol=1e-9 * np.abs(a1).max())


@FAST
@given(speed=st.floats(20.0, 90.0), seeds=st.tuples(st.integers(0, 999), st.integers(1000, 1999)))
def test_superposition_of_two_profiles(speed, seeds):
    p1 = harmonic_profiles(german_spectrum(1.0), 1, 150, seeds[0])
    p2 = harmonic_profiles(german_spectrum(0.0), 1, 150, seeds[1])  # same band: same grid
    both = HarmonicProfiles(
        np.concatenate([p1.omega, p2.omega]),
        np.concatenate([p1.amplitude, p2.amplitude]),
        np.concatenate([p1.phase, p2.phase], axis=1),
    )
    kw = dict(points=[12.5], approach=3.0, free_vibration=0.1, time_step=1e-3)
    w1, a1 = _dyn(time_history(BRIDGE, TWO, speed, p1, **kw))
    w2, a2 = _dyn(time_history(BRIDGE, TWO, speed, p2, **kw))
    w12, a12 = _dyn(time_history(BRIDGE, TWO, speed, both, **kw))
    np.testing.assert_allclose(w12, w1 + w2, atol=1e-9 * np.abs(w12).max())
    np.testing.assert_allclose(a12, a1 + a2, atol=1e-8 * np.abs(a12).max())


def test_symmetric_train_gives_time_mirrored_quasi_static_response():
    # A symmetric axle pattern crawling over the bridge: w(x, t) = w(L - x, T - t), where T
    # is twice the time at which the train's centre passes midspan.
    L = BRIDGE.span
    train = Train("sym", (MovingForce(30.0, (2.0, 5.0, 25.0, 28.0), (1e5, 2e5, 2e5, 1e5)),))
    v, dt = 0.5, 0.01
    th = time_history(
        BRIDGE,
        train,
        v,
        None,
        points=[L / 4, 3 * L / 4],
        time_step=dt,
        approach=0.0,
        free_vibration=0.0,
        model="moving-force",
    )
    t = th.time.values
    t_mid = (L / 2 + 13.0) / v  # first axle at L/2 + half the axle spread
    k = int(round(2 * t_mid / dt))
    w = th.deflection.values[:, :, 0]
    left, right = w[: k + 1, 0], w[k::-1, 1]
    assert t[k] == pytest.approx(2 * t_mid)
    # The dynamic part left at 0.5 m/s (damped, so not time-reversible) stays below 0.4 %.
    np.testing.assert_allclose(left, right, atol=4e-3 * np.abs(w).max())


@pytest.mark.parametrize("speed", [40.0, 83.0])
@pytest.mark.filterwarnings("ignore:.*3 modes reach")  # too few modes is what the test measures
def test_mode_count_convergence(railjet, speed):
    prof = harmonic_profiles(german_spectrum(1.0), 3, 300, 1)
    peaks = {}
    for n in (3, 5, 8):
        b = Bridge(30.0, 9.47e5, 3.15, 0.01, n)
        peaks[n] = simulate(b, railjet, [speed], prof, time_step=1 / (50 * 64 * 3.15))
    for k in ("peak_deflection", "reference_peak_deflection"):
        d35 = np.abs(peaks[3][k].values / peaks[8][k].values - 1).max()
        d58 = np.abs(peaks[5][k].values / peaks[8][k].values - 1).max()
        assert d58 < 2e-3 and d58 <= d35 + 1e-4, (k, d35, d58)


def test_energy_balance_undamped_moving_forces():
    """Newmark's rule conserves the discrete energy: work in = energy left after the train.

    The axles cross the supports at multiples of 4/37 s; with dt = (4/37)/100 every crossing
    falls on a step boundary, so no step is split (eq. M19) and the work is the trapezoid
    sum over the steps."""
    bridge = Bridge(20.0, 4e5, 5.0, 0.0, 4)
    train = Train("mf", (MovingForce(20.0, (2.0, 6.0, 14.0, 18.0), (1.5e5,) * 4),))
    sys = build_system(
        bridge, train, 37.0, 4.0 / 37.0 / 100, approach=0.0, free_vibration=0.5, integrator="newmark"
    )
    ex = wheel_input(None, -40.0, 60.0, 0.5)
    out = integrate_numpy(sys, ex, initial_state(sys, None, ex), np.linspace(0, 20, 5), record=True)
    q, qd = out.history[:, 0, :, 0], out.history[:, 1, :, 0]
    m, w = sys.modal_mass, sys.omega
    energy = 0.5 * m * (qd**2 + (w * q) ** 2).sum(axis=1)
    t = sys.times
    forces = np.array([sys.mode_shapes(sys.x0 + sys.speed * ti).T @ sys.static_loads for ti in t])
    work = np.concatenate(
        [[0.0], np.cumsum(0.5 * ((forces[1:] + forces[:-1]) * (q[1:] - q[:-1])).sum(axis=1))]
    )
    np.testing.assert_allclose(energy, work, rtol=1e-9, atol=1e-12 * energy.max())
    gone = t > (20.0 + 16.0) / 37.0 + 2e-3
    assert np.ptp(energy[gone]) < 1e-10 * energy[gone].mean()


@FAST
@given(perm_seed=st.integers(0, 10**6), batch=st.integers(1, 5))
def test_results_independent_of_profile_order_and_batches(perm_seed, batch):
    prof = harmonic_profiles(german_spectrum(1.0), 5, 100, 3)
    perm = np.random.default_rng(perm_seed).permutation(5)
    shuffled = HarmonicProfiles(prof.omega, prof.amplitude, prof.phase[perm])
    kw = dict(time_step=1e-3, approach=2.0, free_vibration=0.1)
    a = simulate(BRIDGE, TWO, [55.0], prof, **kw)
    b = simulate(BRIDGE, TWO, [55.0], shuffled, batch=batch, **kw)
    # Equal to rounding: BLAS sums the harmonics of a block of profiles in an order that can
    # depend on the block's size (1 ulp); within a study every system uses the same blocks,
    # so studies are bit for bit reproducible (test_study.py).
    for k in ("peak_deflection", "peak_acceleration"):
        np.testing.assert_allclose(b[k].values[0], a[k].values[0][perm], rtol=1e-13)
    assert float(a.reference_peak_acceleration[0]) == float(b.reference_peak_acceleration[0])


def test_bridge_rows_do_not_change_when_an_axle_crosses_a_support(railjet):
    """Why a sample at a support crossing may end the parabola of eq. M20: every term of the
    bridge's rows of (M7)-(M8) carries phi(xi) = 0 for an axle at a support, so the rows are
    the same with the axle on or off, and the modal acceleration is continuous there (only
    the vehicle rows change). Checked at an entry and an exit, rail profiles included."""
    from railbridge.simulate import track_range
    from railbridge.system import assemble, force, support_crossings

    bridge = Bridge(20.0, 5e5, 5.0, 0.01, 5)
    sys = build_system(bridge, railjet, 60.0, 1e-3, 10.0, 0.5, "exact-modal")
    prof = harmonic_profiles(german_spectrum(1.0), 3, seed=4)
    ex = wheel_input(prof, *track_range(bridge, railjet, 10.0, 0.06), 0.05)
    N = sys.n_modes
    crossings = support_crossings(sys)
    for tc in (crossings[0], crossings[-1]):  # the first entry and the last exit
        xi = sys.x0 + sys.speed * tc
        i = int(np.argmin(np.minimum(np.abs(xi), np.abs(xi - bridge.span))))
        inside = (xi > 1e-9) & (xi < bridge.span - 1e-9)
        on, off = inside.copy(), inside.copy()
        on[i], off[i] = True, False
        for a, b in zip(assemble(sys, tc, on), assemble(sys, tc, off), strict=True):
            np.testing.assert_allclose(a[:N], b[:N], rtol=0, atol=1e-9 * np.abs(a[:N]).max())
        fa, fb = force(sys, tc, ex, on), force(sys, tc, ex, off)
        # phi(xi) is zero to rounding (1e-16) there: compared on the scale of an axle load
        np.testing.assert_allclose(fa[:N], fb[:N], rtol=0, atol=1e-9 * sys.static_loads.max())
        assert not np.allclose(assemble(sys, tc, on)[2][N:], assemble(sys, tc, off)[2][N:])
