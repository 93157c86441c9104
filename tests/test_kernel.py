"""The numba kernel against the plain dense NumPy path (1e-9 relative)."""

import numpy as np
import pytest

from railbridge import kernel
from railbridge.irregularity import TabulatedProfile, german_spectrum, harmonic_profiles
from railbridge.system import build_system, initial_state, integrate_numpy, wheel_input
from railbridge.trains import Train, get_train
from railbridge.vehicles import MovingForce, RailVehicle, SprungMass


def _setup(bridge, train, speed, profiles, dt, approach=5.0, free=0.1, integrator="newmark", points=21):
    sys = build_system(bridge, train, speed, dt, approach, free, integrator=integrator)
    ex = wheel_input(profiles, sys.x0.min() - 1, bridge.span + 30, 0.05)
    return sys, ex, initial_state(sys, profiles, ex), np.linspace(0, bridge.span, points)


def _compare(bridge, train, speed, profiles, dt, approach=5.0, free=0.1):
    sys, ex, s0, pts = _setup(bridge, train, speed, profiles, dt, approach, free)
    a = integrate_numpy(sys, ex, s0, pts, record=True)
    b = kernel.integrate(sys, ex, s0, pts, record=True)
    for key in ("peak_deflection", "peak_acceleration"):
        np.testing.assert_allclose(getattr(b, key), getattr(a, key), rtol=1e-9)
    for key in ("deflection_point", "acceleration_point"):
        np.testing.assert_array_equal(getattr(b, key), getattr(a, key))
    for key in ("deflection_time", "acceleration_time"):
        np.testing.assert_allclose(getattr(b, key), getattr(a, key), rtol=0, atol=1e-12)
    scale = np.abs(a.history).max(axis=(0, 2, 3), keepdims=True)
    np.testing.assert_allclose(b.history / scale, a.history / scale, rtol=0, atol=1e-9)


def test_kernel_matches_numpy_railjet(case_bridge):
    # Two coaches of the 10-DOF train over a short span keep the dense path quick.
    train = get_train("railjet")
    short = Train("two", train.vehicles[:2])
    prof = harmonic_profiles(german_spectrum(1.0), 3, seed=5)
    _compare(case_bridge, short, 70.0, prof, 1e-3)


def test_kernel_matches_numpy_mixed_train(case_bridge):
    coach = get_train("railjet").vehicles[1]
    train = Train(
        "mixed",
        (MovingForce(10.0, (2.0, 8.0), (1e5, 1.2e5)), SprungMass(6.0, 3.0, 8000.0, 2e6, 3e4, 500.0), coach),
    )
    x = np.linspace(-80, 60, 300)
    prof = TabulatedProfile(x, 1e-3 * np.sin(x / 3.0), "cubic")
    _compare(case_bridge, train, 45.0, prof, 1e-3)


def test_kernel_drops_vehicles_that_left(case_bridge):
    # A long free vibration: vehicles leave and are dropped; results still agree.
    v = RailVehicle(26.5, 2.5, 19.0, 2.5, 34518.0, 2.12e6, 2615.0, 1476.0, 1813.0, 2.4e6, 8e3, 0.86e6, 40e3)
    train = Train("3", (v, v, v))
    prof = harmonic_profiles(german_spectrum(0.0), 2, seed=9)
    _compare(case_bridge, train, 80.0, prof, 2e-3, approach=0.0, free=0.5)


@pytest.mark.parametrize("speed", [15.0, 90.0])
@pytest.mark.filterwarnings("ignore:.*steps per period")  # a coarse step, the same for both backends
def test_simulate_backends_agree(case_bridge, speed):
    from railbridge.simulate import simulate

    train = Train("two", get_train("railjet").vehicles[:2])
    prof = harmonic_profiles(german_spectrum(1.0), 2, seed=1)
    a = simulate(case_bridge, train, [speed], prof, backend="numpy", time_step=2e-3, approach=2.0)
    b = simulate(case_bridge, train, [speed], prof, backend="numba", time_step=2e-3, approach=2.0)
    for k in ("peak_deflection", "peak_acceleration", "reference_peak_acceleration"):
        np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=1e-9)


def test_kernel_matches_numpy_exact_modal(case_bridge):
    train = Train("two", get_train("railjet").vehicles[:2])
    prof = harmonic_profiles(german_spectrum(1.0), 3, seed=5)
    sys, ex, s0, pts = _setup(case_bridge, train, 70.0, prof, 1e-3, integrator="exact-modal")
    a = integrate_numpy(sys, ex, s0, pts)
    b = kernel.integrate(sys, ex, s0, pts)
    for key in ("peak_deflection", "peak_acceleration"):
        np.testing.assert_allclose(getattr(b, key), getattr(a, key), rtol=1e-9)


def test_early_end_of_free_vibration_changes_no_peak(case_bridge):
    """The run may end once the free-vibration bound (M17) is below every peak: same peaks,
    points and steps as the full run (recording a history disables the early end)."""
    train = Train("two", get_train("railjet").vehicles[:2])
    prof = harmonic_profiles(german_spectrum(1.0), 4, seed=8)
    # 50 m/s is far from resonance, so the free vibration after the train is small.
    sys, ex, s0, pts = _setup(case_bridge, train, 50.0, prof, 1e-3, free=2.0, integrator="exact-modal")
    short = kernel.integrate(sys, ex, s0, pts)
    full = kernel.integrate(sys, ex, s0, pts, record=True)
    assert short.steps < 0.9 * sys.n_steps and full.steps == sys.n_steps
    for key in (
        "peak_deflection",
        "peak_acceleration",
        "deflection_point",
        "deflection_time",
        "acceleration_point",
        "acceleration_time",
    ):
        np.testing.assert_array_equal(getattr(short, key), getattr(full, key))


def test_peak_bound_never_skips_a_peak(case_bridge):
    """The kernel searches the points only where the bound (M16) exceeds the running peak;
    the dense path searches every point at every step: identical peaks and places."""
    train = Train("one", get_train("railjet").vehicles[1:2])
    prof = harmonic_profiles(german_spectrum(1.0), 5, seed=2)
    sys, ex, s0, pts = _setup(
        case_bridge, train, 83.0, prof, 2e-3, 0.0, 0.3, integrator="exact-modal", points=61
    )
    a = integrate_numpy(sys, ex, s0, pts)
    b = kernel.integrate(sys, ex, s0, pts)
    for key in ("deflection_point", "acceleration_point"):
        np.testing.assert_array_equal(getattr(b, key), getattr(a, key))
    for key in ("deflection_time", "acceleration_time"):
        np.testing.assert_allclose(getattr(b, key), getattr(a, key), rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.peak_acceleration, a.peak_acceleration, rtol=1e-9)


def test_superposed_columns_equal_scaled_profiles(case_bridge):
    """The model is linear in the rail (no lift-off), so the response to s times a profile
    is the reference plus s times that profile's own part (eq. M24): integrating one
    profile and superposing gives the peaks, points, times and history of integrating its
    scaled copies directly."""
    train = Train("two", get_train("railjet").vehicles[:2])
    prof = harmonic_profiles(german_spectrum(0.0), 2, seed=3)
    scales = (1.0, 0.5, 1.7)
    direct = harmonic_profiles(german_spectrum(0.0), 2, seed=3)
    from railbridge.irregularity import stack_profiles

    stacked = stack_profiles([direct.scaled(s) for s in scales])
    kw = dict(integrator="exact-modal", free=0.6)
    sys, ex, s0, pts = _setup(case_bridge, train, 62.0, stacked, 1e-3, **kw)
    want = kernel.integrate(sys, ex, s0, pts, record=True)
    want_short = kernel.integrate(sys, ex, s0, pts)
    sys, ex1, s1, pts = _setup(case_bridge, train, 62.0, prof, 1e-3, **kw)
    base = np.array([0] + [1 + k for s in scales for k in range(2)])
    scale = np.array([1.0] + [s for s in scales for _ in range(2)])
    got = kernel.integrate(sys, ex1, s1, pts, record=True, superposition=(base, scale))
    got_short = kernel.integrate(sys, ex1, s1, pts, superposition=(base, scale))
    for key in ("peak_deflection", "peak_acceleration"):
        # rounding of the sums in a different order: 1e-13 measured
        np.testing.assert_allclose(getattr(got, key), getattr(want, key), rtol=1e-9)
        np.testing.assert_allclose(getattr(got_short, key), getattr(want_short, key), rtol=1e-9)
    for key in ("deflection_point", "acceleration_point"):
        np.testing.assert_array_equal(getattr(got, key), getattr(want, key))
    for key in ("deflection_time", "acceleration_time"):
        np.testing.assert_allclose(getattr(got, key), getattr(want, key), rtol=0, atol=1e-12)
    # the free vibration ends at the same step on the superposed columns
    assert got_short.steps == want_short.steps < sys.n_steps
    scale_h = np.abs(want.history).max(axis=(0, 2, 3), keepdims=True)
    np.testing.assert_allclose(got.history / scale_h, want.history / scale_h, rtol=0, atol=1e-9)


@pytest.mark.parametrize("modes", [1, 3, 8])
def test_point_search_with_fewer_or_more_modes_than_its_six_rows(modes):
    """The point search sums six rows of mode shapes in one loop (zero rows beyond the
    bridge's modes) and adds any further modes after: with 1, 3 and 8 modes the kernel's
    peaks and their points are those of the dense path, which searches every point."""
    from railbridge.bridge import Bridge

    bridge = Bridge(20.0, 5e5, 5.0, 0.01, modes)
    train = Train("one", get_train("railjet").vehicles[1:2])
    prof = harmonic_profiles(german_spectrum(1.0), 3, seed=4)
    sys, ex, s0, pts = _setup(bridge, train, 70.0, prof, 5e-4, 0.0, 0.3, integrator="exact-modal", points=31)
    a = integrate_numpy(sys, ex, s0, pts)
    b = kernel.integrate(sys, ex, s0, pts)
    for key in ("peak_deflection", "peak_acceleration"):
        np.testing.assert_allclose(getattr(b, key), getattr(a, key), rtol=1e-9)
    for key in ("deflection_point", "acceleration_point"):
        np.testing.assert_array_equal(getattr(b, key), getattr(a, key))


def test_superposed_copies_track_peaks_like_the_integrated_columns(case_bridge):
    """Output columns that are exact copies of the integrated ones (s = 1, in any order,
    repeated) go through the superposed peak tracking (bounds from the integrated
    columns, a column formed only where searched or refined) and must give, bit for bit,
    the peaks, points and times of those columns tracked directly."""
    train = Train("two", get_train("railjet").vehicles[:2])
    prof = harmonic_profiles(german_spectrum(1.0), 4, seed=5)
    sys, ex, s0, pts = _setup(case_bridge, train, 71.0, prof, 1e-3, integrator="exact-modal", free=0.6)
    want = kernel.integrate(sys, ex, s0, pts)
    base = np.array([0, 3, 1, 4, 2, 3, 0])
    got = kernel.integrate(sys, ex, s0, pts, superposition=(base, np.ones(base.size)))
    for key in (
        "peak_deflection",
        "peak_acceleration",
        "deflection_point",
        "acceleration_point",
        "deflection_time",
        "acceleration_time",
    ):
        np.testing.assert_array_equal(getattr(got, key), getattr(want, key)[base])
    assert got.steps == want.steps


def test_superposition_is_checked(case_bridge):
    train = Train("two", get_train("railjet").vehicles[:2])
    prof = harmonic_profiles(german_spectrum(0.0), 2, seed=3)
    sys, ex, s0, pts = _setup(case_bridge, train, 62.0, prof, 1e-3)
    for bad in ((np.array([0, 3]), np.ones(2)), (np.array([0, 1]), np.array([1.0, np.nan]))):
        with pytest.raises(ValueError, match="superposition"):
            kernel.integrate(sys, ex, s0, pts, superposition=bad)


@pytest.mark.filterwarnings("ignore:.*steps per period")  # a coarse step, the same for both backends
def test_simulate_superposed_qualities_match_the_numpy_path(case_bridge):
    """Qualities with shared phases: the kernel integrates one of them and superposes the
    others (eq. M24); the NumPy path integrates every profile. Same peaks to 1e-9."""
    from railbridge.irregularity import stack_profiles
    from railbridge.simulate import integration_batches, simulate

    train = Train("two", get_train("railjet").vehicles[:2])
    seed = np.random.SeedSequence(11, spawn_key=(0,))
    prof = stack_profiles([harmonic_profiles(german_spectrum(a), 2, 200, seed) for a in (0.0, 0.5, 1.0)])
    assert integration_batches(prof)[0].superposition is not None
    assert integration_batches(prof, backend="numpy")[0].superposition is None
    kw = dict(time_step=2e-3, approach=2.0, integrator="exact-modal")
    a = simulate(case_bridge, train, [35.0, 80.0], prof, backend="numpy", **kw)
    b = simulate(case_bridge, train, [35.0, 80.0], prof, backend="numba", **kw)
    for k in ("peak_deflection", "peak_acceleration", "reference_peak_acceleration"):
        np.testing.assert_allclose(b[k].values, a[k].values, rtol=1e-9)
    for k in ("peak_deflection_position", "peak_acceleration_position"):
        np.testing.assert_array_equal(b[k].values, a[k].values)


def test_speeds_integrated_in_parts_assemble_to_the_whole_run_bit_for_bit(case_bridge):
    """What a study does with its last bridges: the speeds split into parts, each part
    prepared without warnings and integrated in its own call, then assembled. The peaks,
    the time steps and the warnings are the whole run's, to the last bit (a speed's run
    depends on the whole speed set only through what ``prepare_simulation`` settles)."""
    import json
    import warnings

    from railbridge.bridge import Bridge
    from railbridge.simulate import (
        RailbridgeWarning,
        integrate_speeds,
        peaks_dataset,
        prepare_simulation,
        simulate,
    )

    train = Train("two", get_train("railjet").vehicles[:2])
    prof = harmonic_profiles(german_spectrum(1.0), 3, 200, seed=4)
    speeds = [30.0, 95.0, 55.0, 70.0]  # not in order
    # Two modes: the run warns that they do not reach the excitation's frequencies.
    bridge = Bridge(case_bridge.span, case_bridge.mass, case_bridge.frequency, case_bridge.damping, 2)
    kw = dict(approach=2.0, free_vibration=0.05, points=11)
    with pytest.warns(RailbridgeWarning):
        whole = simulate(bridge, train, speeds, prof, workers=1, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the parts warn nothing: their assembly does
        sim = prepare_simulation(bridge, train, speeds, prof, warn=False, **kw)
        parts = [integrate_speeds(sim, idx, workers=1) for idx in ([1, 3], [0], [2])]
    results = {k: v for part in parts for k, v in part.items()}
    split = peaks_dataset(sim, results)
    assert split.attrs == whole.attrs and json.loads(split.attrs["warnings"])
    for name in whole.variables:
        np.testing.assert_array_equal(split[name].values, whole[name].values, err_msg=name)
    with pytest.raises(ValueError, match="all 4 speeds"):
        peaks_dataset(sim, {k: results[k] for k in (0, 1, 3)})
