"""Time-step convergence, the start on the approach, and the case-study resonance."""

import dataclasses

import numpy as np
import pytest

from railbridge.irregularity import german_spectrum, harmonic_profiles
from railbridge.simulate import RailbridgeWarning, simulate
from railbridge.system import auto_time_step, build_system, initial_state, wheel_input
from railbridge.trains import Train


@pytest.mark.parametrize("speed", [30.0, 50.0, 68.0])
def test_halving_auto_time_step_changes_peaks_below_half_percent(case_bridge, railjet, speed):
    prof = harmonic_profiles(german_spectrum(1.0), 8, seed=21)
    a = simulate(case_bridge, railjet, [speed], prof)
    dt = float(a.time_step[0])
    b = simulate(case_bridge, railjet, [speed], prof, time_step=dt / 2)
    for k in ("peak_deflection", "peak_acceleration"):
        change = np.abs(a[k].values / b[k].values - 1)
        assert change.max() < 5e-3, (k, change.max())
    # With Newmark a 1 ms step is not enough for accelerations (the observation).
    with pytest.warns(RailbridgeWarning, match="steps per period"):
        c = simulate(case_bridge, railjet, [speed], prof, time_step=1e-3, integrator="newmark")
    d = simulate(case_bridge, railjet, [speed], prof, time_step=5e-4, integrator="newmark")
    assert np.abs(c.peak_acceleration.values / d.peak_acceleration.values - 1).max() > 1e-2


def test_auto_time_step_rule(case_bridge, railjet):
    # Highest bridge mode 25 * 3.15 Hz dominates: dt = 1 / (n * 78.75 Hz), n = 13 (exact-modal,
    # the default) or 50 (Newmark).
    assert auto_time_step(case_bridge, railjet, 50.0, 2.0) == pytest.approx(1 / (13 * 78.75))
    assert auto_time_step(case_bridge, railjet, 50.0, 2.0, integrator="newmark") == pytest.approx(
        1 / (50 * 78.75)
    )
    # At very high speed over short wavelengths the rail excitation takes over.
    assert auto_time_step(case_bridge, railjet, 200.0, 1.0) == pytest.approx(1 / (13 * 200.0))


def test_auto_time_step_rule_for_stiff_bridges(railjet):
    """Exact-modal (eq. M18): f_N in full (13 steps per period) up to 156.25 Hz, then
    156.25 Hz (2031.25 steps per second) until 12 steps per period of f_N is more; Newmark
    always resolves f_N in full."""
    from railbridge.bridge import Bridge

    stiff = Bridge(10.0, 2e5, 16.928, 0.005, 5)  # f_N = 423.2 Hz
    assert auto_time_step(stiff, railjet, 50.0, 2.0) == pytest.approx(1 / (12 * 25 * 16.928))
    newmark = auto_time_step(stiff, railjet, 50.0, 2.0, integrator="newmark")
    assert newmark == pytest.approx(1 / (50 * 25 * 16.928))
    middle = Bridge(20.0, 5e5, 6.5, 0.005, 5)  # f_N = 162.5 Hz: 12.5 steps per period
    assert auto_time_step(middle, railjet, 50.0, 2.0) == pytest.approx(1 / 2031.25)
    soft = Bridge(20.0, 5e5, 6.0, 0.005, 5)  # f_N = 150 Hz: in full
    assert auto_time_step(soft, railjet, 50.0, 2.0) == pytest.approx(1 / (13 * 150.0))
    # An explicit n scales the whole rule.
    assert auto_time_step(middle, railjet, 50.0, 2.0, steps_per_period=32) == pytest.approx(1 / 5000)


def test_vehicles_start_stationary_no_startup_shock(case_bridge, railjet):
    """Integrated on the approach, the vehicles stay on the closed-form stationary response."""
    prof = harmonic_profiles(german_spectrum(1.0), 3, seed=4)
    train = Train("two", railjet.vehicles[:2])
    speed, approach, run = 60.0, 200.0, 2.0
    dt = 5e-4
    sys = build_system(case_bridge, train, speed, dt, approach, 0.0)
    ex = wheel_input(prof, sys.x0.min() - 1, case_bridge.span + 30, 0.02)
    s0 = initial_state(sys, prof, ex, skip_approach=False)
    sys = dataclasses.replace(sys, n_steps=int(round(run / dt)))
    u, v = _vehicle_state_after(sys, ex, s0)
    # The stationary state of the same train 120 m further on.
    later = build_system(case_bridge, train, speed, dt, approach - run * speed, 0.0)
    s1 = initial_state(later, prof, ex, skip_approach=False)
    N = sys.n_modes
    np.testing.assert_allclose(u[N:], s1[0][N:], atol=3e-3 * np.abs(s1[0][N:]).max())
    np.testing.assert_allclose(v[N:], s1[1][N:], atol=5e-3 * np.abs(s1[1][N:]).max())
    assert np.all(u[:N] == 0)  # the bridge was never touched


def test_skipping_the_approach_matches_integrating_it(case_bridge, railjet):
    """Vehicles enter the integration at the bridge; integrating the approach too agrees."""
    from railbridge import kernel

    prof = harmonic_profiles(german_spectrum(1.0), 4, seed=6)
    sys = build_system(case_bridge, railjet, 70.0, 2.5e-4, 30.0, 0.5)
    ex = wheel_input(prof, sys.x0.min() - 1, case_bridge.span + 30, 0.03)
    pts = np.linspace(0, 30, 31)
    fast = kernel.integrate(sys, ex, initial_state(sys, prof, ex), pts)
    full = kernel.integrate(sys, ex, initial_state(sys, prof, ex, skip_approach=False), pts)
    for k in ("peak_deflection", "peak_acceleration"):
        np.testing.assert_allclose(getattr(fast, k), getattr(full, k), rtol=3e-3)


def _vehicle_state_after(sys, ex, s0):
    """Newmark on the rigid approach (vehicles only), dense, to read back the state."""
    from railbridge.system import assemble, force

    u, v, a = (x.copy() for x in s0[:3])
    dt = sys.dt
    for step in range(1, sys.n_steps + 1):
        t = step * dt
        ut = u + dt * v + dt * dt / 4 * a
        vt = v + dt / 2 * a
        m, c, k = assemble(sys, t)
        a = np.linalg.solve(m + dt / 2 * c + dt * dt / 4 * k, force(sys, t, ex) - c @ vt - k @ ut)
        u, v = ut + dt * dt / 4 * a, vt + dt / 2 * a
    return u, v


def test_results_independent_of_approach_length(case_bridge, railjet):
    prof = harmonic_profiles(german_spectrum(1.0), 4, seed=8)
    a = simulate(case_bridge, railjet, [55.0], prof, approach=0.0)
    b = simulate(case_bridge, railjet, [55.0], prof, approach=80.0)
    np.testing.assert_allclose(a.peak_acceleration, b.peak_acceleration, rtol=5e-3)
    np.testing.assert_allclose(a.peak_deflection, b.peak_deflection, rtol=1e-3)


def test_case_study_spectra_peak_near_resonance(case_bridge, railjet):
    # Paper: resonance of the spectra at f1 * 26.5 m = 83.5 m/s.
    prof = harmonic_profiles(german_spectrum(1.0), 6, seed=2)
    speeds = np.arange(60.0, 90.01, 1.0)
    ds = simulate(case_bridge, railjet, speeds, prof)
    for var in ("reference_peak_deflection", "reference_peak_acceleration"):
        assert abs(speeds[int(np.argmax(ds[var].values))] - 83.5) <= 2.5
    mean_acc = ds.peak_acceleration.mean("profile").values
    assert abs(speeds[int(np.argmax(mean_acc))] - 83.5) <= 2.5
    # Deflection barely changes with irregularities, acceleration clearly grows.
    k = int(np.argmin(np.abs(speeds - 68.0)))
    chi_w = float(ds.peak_deflection.mean("profile")[k] / ds.reference_peak_deflection[k])
    chi_a = float(ds.peak_acceleration.mean("profile")[k] / ds.reference_peak_acceleration[k])
    assert abs(chi_w - 1) < 0.05
    assert chi_a > 1.2
