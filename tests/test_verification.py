"""Verification against closed forms (Frýba 1999) and published benchmarks (Cantero, VBI-2D)."""

import dataclasses

import numpy as np
import pytest

from railbridge.bridge import Bridge
from railbridge.eurocode import frequency_upper
from railbridge.irregularity import TabulatedProfile
from railbridge.simulate import RailbridgeWarning, simulate, time_history
from railbridge.trains import Train
from railbridge.vehicles import MovingForce, SprungMass


def fryba_midspan(bridge: Bridge, force: float, speed: float, t: np.ndarray, modes: int = 5):
    """Frýba's closed form for a constant force on an undamped simply supported beam."""
    L, EI = bridge.span, bridge.bending_stiffness
    alpha = speed / bridge.critical_speed
    om = np.pi * speed / L
    w = np.zeros_like(t)
    for n in range(1, modes + 1):
        wn = n**2 * bridge.angular_frequencies[0]
        w += (
            (np.sin(n * om * t) - alpha / n * np.sin(wn * t))
            / (n**2 * (n**2 - alpha**2))
            * np.sin(n * np.pi / 2)
        )
    return 2 * force * L**3 / (np.pi**4 * EI) * w


@pytest.mark.parametrize("speed", [20.0, 45.0, 80.0, 140.0])
def test_moving_force_matches_fryba(cantero_bridge, speed):
    # Within 0.5 % of the peak (the tolerance); Newmark with dt = 0.5 ms
    # gives about 0.05 % here.
    train = Train("P", (MovingForce(1.0, (0.0,), (100e3,)),))
    th = time_history(
        cantero_bridge, train, speed, None, points=[12.5], time_step=5e-4, approach=0.0, free_vibration=0.0
    )
    t = th.time.values
    w = th.deflection.values[:, 0, 0]
    exact = fryba_midspan(cantero_bridge, 100e3, speed, t)
    assert w.max() == pytest.approx(exact.max(), rel=5e-3)
    assert np.abs(w - exact).max() < 5e-3 * np.abs(exact).max()


def _sprung(damping=0.0):
    return Train("sprung mass", (SprungMass(1.0, 0.0, 5750.0, 1595e3, damping),))


def _ramp():
    # Rail surface rising (upward = negative r) by 10 mm between L/3 and L/2.
    L = 25.0
    return TabulatedProfile(
        np.array([-10.0, L / 3, L / 2, L + 30]), np.array([0.0, 0.0, -0.01, -0.01]), "linear"
    )


@pytest.mark.parametrize(
    ("damping", "ramp", "published_mm"), [(0.0, False, 0.4185), (0.0, True, 0.4672), (4e5, True, 0.4626)]
)
def test_sprung_mass_benchmark(cantero_bridge, damping, ramp, published_mm):
    # VBI-2D sprung-mass benchmark: dt = 1 ms, vehicle at the entry in static
    # equilibrium, run to t = L / v; tolerance 0.5 % as the issue asks.
    th = time_history(
        cantero_bridge,
        _sprung(damping),
        25.0,
        _ramp() if ramp else None,
        points=[12.5],
        time_step=1e-3,
        approach=0.0,
        free_vibration=0.0,
        integrator="newmark",
    )  # the benchmark's own method
    col = 1 if ramp else 0
    w = th.deflection.values[:, 0, col]
    assert w.max() * 1e3 == pytest.approx(published_mm, rel=5e-3)
    if not ramp:
        assert th.time.values[np.argmax(w)] == pytest.approx(0.436, abs=2e-3)
        assert w[-1] * 1e3 == pytest.approx(-0.0297, abs=5e-4)  # upward at t = L / v


def static_influence_max(bridge: Bridge, axles: np.ndarray, loads: np.ndarray) -> float:
    """Largest static deflection of a simply supported beam under a load train (exact beam)."""
    L, EI = bridge.span, bridge.bending_stiffness
    x = np.linspace(0, L, 301)[None, :]
    best = 0.0
    for front in np.arange(0.0, L + axles[-1] - axles[0], 0.05):
        a = front - (axles - axles[0])
        on = (a > 0) & (a < L)
        if not on.any():
            continue
        a, p = a[on][:, None], loads[on][:, None]
        b = L - a
        w = np.where(x <= a, p * b * x * (L**2 - b**2 - x**2), p * a * (L - x) * (2 * L * x - a**2 - x**2))
        best = max(best, float((w / (6 * EI * L)).sum(0).max()))
    return best


def test_crawling_train_gives_static_influence_line(case_bridge, railjet):
    # At 1 m/s the response is quasi-static: peak = static influence-line maximum (0.5 %).
    with pytest.warns(RailbridgeWarning, match="steps per period"):  # coarse, as quasi-static allows
        ds = simulate(case_bridge, railjet, [1.0], None, time_step=2e-3, approach=0.0, free_vibration=0.0)
    static = static_influence_max(case_bridge, railjet.axle_positions, railjet.axle_loads)
    assert float(ds.reference_peak_deflection[0]) == pytest.approx(static, rel=5e-3)


def test_rigid_light_vehicle_tends_to_moving_force(case_bridge):
    # A light (0.5 % of the bridge mass), stiff sprung mass behaves like its static load.
    veh = SprungMass(1.0, 0.0, 5000.0, 5e9, 0.0)
    train = Train("light", (veh,))
    ds_i = simulate(case_bridge, train, [30.0, 60.0], None, approach=0.0)
    ds_f = simulate(case_bridge, train, [30.0, 60.0], None, approach=0.0, model="moving-force")
    np.testing.assert_allclose(ds_i.reference_peak_deflection, ds_f.reference_peak_deflection, rtol=1e-2)
    np.testing.assert_allclose(ds_i.reference_peak_acceleration, ds_f.reference_peak_acceleration, rtol=3e-2)
    # ...and the difference shrinks as the vehicle mass goes to zero.
    light = Train("lighter", (SprungMass(1.0, 0.0, 500.0, 5e8, 0.0),))
    heavy = Train("heavier", (SprungMass(1.0, 0.0, 20000.0, 2e10, 0.0),))
    d = []
    for tr in (heavy, train, light):
        a = simulate(case_bridge, tr, [60.0], None, approach=0.0).reference_peak_acceleration
        b = simulate(case_bridge, tr, [60.0], None, approach=0.0, model="moving-force")
        d.append(abs(float(a[0]) / float(b.reference_peak_acceleration[0]) - 1))
    assert d[0] > d[1] > d[2]


def test_exact_modal_free_vibration_has_no_period_error():
    """A freely vibrating damped mode, integrated with a step of a quarter period."""
    from railbridge.system import build_system, integrate_numpy, wheel_input

    bridge = Bridge(20.0, 4e5, 5.0, 0.02, 2)
    far = Train("far", (MovingForce(1.0, (0.0,), (1.0,)),))  # never reaches the bridge
    T = 1 / 5.0
    sys = build_system(bridge, far, 1.0, T / 4, approach=1000.0, free_vibration=0.0, integrator="exact-modal")
    sys = dataclasses.replace(sys, n_steps=40)
    ex = wheel_input(None, -2000.0, 100.0, 1.0)
    u0 = np.zeros((2, 1))
    u0[0] = 1e-3
    w1 = bridge.angular_frequencies[0]
    a0 = -(w1**2) * u0
    out = integrate_numpy(
        sys, ex, (u0, np.zeros((2, 1)), a0, np.zeros(1, int)), np.linspace(0, 20, 3), record=True
    )
    t = sys.times
    wd = w1 * np.sqrt(1 - 0.02**2)
    exact = 1e-3 * np.exp(-0.02 * w1 * t) * (np.cos(wd * t) + 0.02 * w1 / wd * np.sin(wd * t))
    np.testing.assert_allclose(out.history[:, 0, 0, 0], exact, atol=1e-12)


@pytest.mark.parametrize("speed", [30.0, 90.0])
def test_exact_modal_moving_force_matches_fryba_with_coarse_steps(cantero_bridge, speed):
    # Exact for the uncoupled modes: a 2 ms step (Newmark would need far less) stays
    # within 0.5 % of Frýba's closed form over the whole history.
    train = Train("P", (MovingForce(1.0, (0.0,), (100e3,)),))
    th = time_history(
        cantero_bridge,
        train,
        speed,
        None,
        points=[12.5],
        time_step=2e-3,
        approach=0.0,
        free_vibration=0.0,
        integrator="exact-modal",
    )
    w = th.deflection.values[:, 0, 0]
    exact = fryba_midspan(cantero_bridge, 100e3, speed, th.time.values)
    assert np.abs(w - exact).max() < 5e-3 * np.abs(exact).max()


def test_exact_modal_agrees_with_fine_newmark(case_bridge, railjet):
    from railbridge.irregularity import german_spectrum, harmonic_profiles

    prof = harmonic_profiles(german_spectrum(1.0), 6, seed=3)
    fine = simulate(
        case_bridge, railjet, [50.0, 80.0], prof, time_step=1 / (100 * 78.75), integrator="newmark"
    )
    em = simulate(case_bridge, railjet, [50.0, 80.0], prof, integrator="exact-modal")
    assert float(em.time_step[0]) == pytest.approx(1 / (13 * 78.75))
    for k in ("peak_deflection", "peak_acceleration"):
        np.testing.assert_allclose(em[k].values, fine[k].values, rtol=5e-3)
    half = simulate(
        case_bridge,
        railjet,
        [50.0, 80.0],
        prof,
        integrator="exact-modal",
        time_step=float(em.time_step[0]) / 2,
    )
    np.testing.assert_allclose(em.peak_acceleration.values, half.peak_acceleration.values, rtol=5e-3)


# The stiffest 10 m bridge of the EN 1991-2 band (its upper bound, 16.927 Hz; the relaxed
# part of the rule, 12 steps per period of f_N), the case study (13 per period of f_N) and
# the most sensitive bridge of the holdout grid of benchmarks/bench_accuracy.py (12.5 m,
# 14.33 Hz, the lightest mass: 0.58 % off at 8 steps per period of f_N).
@pytest.mark.parametrize(
    ("span", "frequency", "mass"),
    [(10.0, frequency_upper(10.0), 2.0e5), (30.0, 3.15, 6.0e5), (12.5, frequency_upper(12.5), 1.88e5)],
)
def test_automatic_step_within_half_percent_of_converged_reference(railjet, span, frequency, mass):
    """The default rule (exact-modal, eq. M18) against Newmark at a quarter of the former
    automatic step: every single peak within 0.5 % (a subset of benchmarks/bench_accuracy.py,
    whose two grids give at most 0.34 % and 0.41 %, and 0.42 % and 0.43 % with 60 other
    profiles)."""
    from railbridge.bridge import Bridge
    from railbridge.irregularity import german_spectrum, harmonic_profiles
    from railbridge.system import resolved_frequency

    bridge = Bridge(span, mass, frequency, 0.005, 5)
    prof = harmonic_profiles(german_spectrum(1.0), 4, seed=2019)
    for v in (40.0, 80.0):
        auto = simulate(bridge, railjet, [v], prof)
        f_max = resolved_frequency(bridge, railjet, v, 2.0, "newmark")
        ref = simulate(bridge, railjet, [v], prof, integrator="newmark", time_step=1 / (200 * f_max))
        for k in ("peak_deflection", "peak_acceleration", "reference_peak_acceleration"):
            np.testing.assert_allclose(auto[k].values, ref[k].values, rtol=5e-3)


def test_sub_steps_at_support_crossings_follow_the_force_kink():
    """One moving force on the case-study beam, 10 steps per period of the highest mode and a
    step that does not divide the crossing times: with sub-steps ending at the entry and the
    exit (eq. M19) the peak acceleration is within 0.2 % of Newmark at a 16 times finer step
    (without them it was 0.75 % off in the modal state, a rounding-free kink error)."""
    from railbridge.bridge import Bridge
    from railbridge.system import build_system, support_crossings
    from railbridge.trains import Train
    from railbridge.vehicles import MovingForce

    bridge = Bridge(30.0, 9.47e5, 3.15, 0.005, 5)
    train = Train("one", (MovingForce(1.0, (0.5,), (1.7e5,)),))
    k = round(0.5 * 78.75 * 10)
    dt = 0.5 / k * (1 + 0.37 / k)
    sys = build_system(bridge, train, 60.0, dt, 0.0, 0.5, "exact-modal")
    np.testing.assert_allclose(support_crossings(sys), [0.5], rtol=1e-12)  # the exit only
    coarse = simulate(
        bridge, train, [60.0], None, time_step=dt, approach=0.0, free_vibration=0.5, integrator="exact-modal"
    )
    fine = simulate(
        bridge, train, [60.0], None, time_step=dt / 16, approach=0.0, free_vibration=0.5, integrator="newmark"
    )
    np.testing.assert_allclose(
        coarse.reference_peak_acceleration, fine.reference_peak_acceleration, rtol=2e-3
    )


def test_peak_next_to_a_support_crossing_is_refined(railjet):
    """The softest 30 m bridge of the accuracy grid on a perfect rail at 60 m/s: its peak
    acceleration comes 0.43 ms before an axle leaves the bridge. At 10 steps per period of
    f_N the largest sample is the one before that crossing; refined through the crossing's
    sample (which holds the value just before it, eq. M20) the peak is within 0.3 % of
    Newmark at a 20 times finer step (unrefined it was 0.63 % low)."""
    from railbridge.bridge import Bridge
    from railbridge.eurocode import frequency_lower

    bridge = Bridge(30.0, 9.47e5, float(frequency_lower(30.0)), 0.005, 5)
    f_n = float(bridge.frequencies[-1])
    coarse = simulate(bridge, railjet, [60.0], None, time_step=1 / (10 * f_n))
    fine = simulate(bridge, railjet, [60.0], None, time_step=1 / (200 * f_n), integrator="newmark")
    np.testing.assert_allclose(
        coarse.reference_peak_acceleration, fine.reference_peak_acceleration, rtol=3e-3
    )


def test_parabola_refinement_of_a_sampled_sine():
    """Samples of |sin| at 10 per period miss its peak by up to 1 - cos(pi/10) = 4.9 %; the
    parabola through the largest sample and its neighbours (eq. M20) is within 0.4 %, and
    exact for a parabola."""
    from railbridge.kernel import parabola_peak

    assert parabola_peak(0.0, 3.0, 1.0, 4.0, 3.0, 0.0) == pytest.approx(
        max(-(t**2) + 2 * t + 3 for t in np.linspace(0, 3, 30001)), rel=1e-6
    )
    worst = 0.0
    for shift in np.linspace(0.0, 1.0, 11):
        t = (np.arange(30) + shift) * 0.1
        y = np.abs(np.sin(2 * np.pi * t + 0.3))
        k = int(np.argmax(y[1:-1])) + 1
        worst = max(worst, abs(parabola_peak(t[k - 1], y[k - 1], t[k], y[k], t[k + 1], y[k + 1]) - 1))
    assert worst < 4e-3
    assert parabola_peak(0.0, 1.0, 1.0, 0.5, 2.0, 2.0) == 0.5  # not a local maximum: unchanged


@pytest.mark.slow
@pytest.mark.parametrize("span", [10.0, 15.0, 20.0, 30.0])
def test_whole_accuracy_grid(railjet, span):
    """Speed II's accuracy target on its whole grid (slow: ``pytest -m slow``, 1-2 min
    per span on 2 cores): spans x the EN 1991-2 frequency bounds x 20-90 m/s x 20 poor-rail
    profiles, every single peak within 0.5 % of Newmark at a quarter of its former step
    (with 20 t/m; benchmarks/bench_accuracy.py runs the study's masses and a second grid)."""
    from railbridge.bridge import Bridge
    from railbridge.eurocode import frequency_lower, frequency_upper
    from railbridge.irregularity import german_spectrum, harmonic_profiles
    from railbridge.system import resolved_frequency

    prof = harmonic_profiles(german_spectrum(1.0), 20, seed=2019)
    speeds = [float(v) for v in range(20, 91, 10)]
    for frequency in (float(frequency_lower(span)), float(frequency_upper(span))):
        bridge = Bridge(span, 2e4 * span, frequency, 0.005, 5)
        auto = simulate(bridge, railjet, speeds, prof)
        for k, v in enumerate(speeds):
            f_max = resolved_frequency(bridge, railjet, v, 2.0, "newmark")
            ref = simulate(bridge, railjet, [v], prof, integrator="newmark", time_step=1 / (200 * f_max))
            for name in ("peak_deflection", "peak_acceleration"):
                np.testing.assert_allclose(
                    auto[name].values[k],
                    ref[name].values[0],
                    rtol=5e-3,
                    err_msg=f"{name}, f1 = {frequency:g} Hz, v = {v:g}",
                )


def moving_mass_midspan(bridge: Bridge, mass: float, load: float, speed: float, t: np.ndarray, r2=None):
    """Midspan deflection under a moving mass, by an independent dense ODE solve.

    The classical moving-mass equations of a modal beam (Frýba 1999, §7; Akin & Mofid 1989,
    J. Sound Vib. 131(3)): the wheel follows the beam, so its inertia adds ``mass phi phi^T``
    to the modal mass, the Coriolis term ``2 v mass phi phi'^T`` to the damping and the
    centripetal term ``v^2 mass phi phi''^T`` to the stiffness; a rail irregularity with
    curvature ``r2(x)`` [1/m] adds the force ``-mass v^2 r2``. Integrated with scipy's Radau
    at tight tolerances, sharing nothing with the package's integrators.
    """
    from scipy.integrate import solve_ivp

    L, n = bridge.span, bridge.modes
    kn = np.arange(1, n + 1) * np.pi / L
    m = bridge.mass / 2
    om = bridge.angular_frequencies[:n]
    zeta = bridge.damping

    def rhs(time, y):
        q, dq = y[:n], y[n:]
        x = speed * time
        base = -(2 * zeta * om * dq + om**2 * q)
        if 0.0 <= x <= L:
            phi, dphi, ddphi = np.sin(kn * x), kn * np.cos(kn * x), -(kn**2) * np.sin(kn * x)
            force = load - mass * (2 * speed * dphi @ dq + speed**2 * ddphi @ q)
            if r2 is not None:
                force -= mass * speed**2 * r2(x)
            a = np.linalg.solve(m * np.eye(n) + mass * np.outer(phi, phi), m * base + phi * force)
        else:
            a = base
        return np.concatenate([dq, a])

    sol = solve_ivp(rhs, (0.0, t[-1]), np.zeros(2 * n), method="Radau", t_eval=t, rtol=1e-10, atol=1e-14)
    return np.sin(kn * L / 2) @ sol.y[:n]


@pytest.mark.parametrize("irregular", [False, True])
def test_wheel_inertia_matches_an_independent_moving_mass_solution(irregular):
    """Wheel-mass terms (docs/model.md M5, M8a-c, M8f), checked by a moving mass.

    A sprung mass of 1 kg on a 1 N/m spring rides on a 6 t wheel: the wheel is a moving mass,
    and its inertia, Coriolis and centripetal terms carry the whole interaction. A heavy mass
    on a light, fast-crossed beam makes them large: the moving-mass peak differs from the
    moving force's by several per cent, so a missing or mis-signed term fails the test.
    """
    bridge = Bridge(15.0, 1.5e5, 6.0, 0.01, 3)
    wheel, body, speed = 6000.0, 1.0, 60.0
    load = (wheel + body) * 9.81
    train = Train("moving mass", (SprungMass(1.0, 0.0, body, 1.0, 0.0, wheel_mass=wheel),))
    profiles, r2 = None, None
    if irregular:
        # 3 mm, 5 m cosine dip starting at the entry with zero slope (no wheel impulse).
        amp, lam = 3e-3, 5.0
        x = np.linspace(0.0, 40.0, 4001)
        profiles = TabulatedProfile(x, amp / 2 * (1 - np.cos(2 * np.pi * x / lam)), "cubic")

        def r2(s):
            return amp / 2 * (2 * np.pi / lam) ** 2 * np.cos(2 * np.pi * s / lam)

    th = time_history(
        bridge,
        train,
        speed,
        profiles,
        points=[bridge.span / 2],
        time_step=2e-4,
        approach=0.0,
        free_vibration=0.1,
    )
    t = th.time.values
    w = th.deflection.sel(profile=0 if irregular else -1).values[:, 0]
    exact = moving_mass_midspan(bridge, wheel, load, speed, t, r2)
    force_only = moving_mass_midspan(bridge, 0.0, load, speed, t)
    # Measured: 1.1e-6 (smooth rail) and 4.5e-6 (dip) of the peak with the default integrator
    # at 0.2 ms (3 modes, up to 54 Hz); 5e-5 leaves room for the spline of the dip and the
    # solver's tolerance, and is far below the 7 % and 34 % that the wheel mass makes.
    scale = np.abs(exact).max()
    assert np.abs(w - exact).max() < 5e-5 * scale
    assert np.abs(exact - force_only).max() > 0.05 * scale
