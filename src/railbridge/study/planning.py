"""Planning a study: time steps per system, a calibrated wall-time projection (:func:`plan`).

Named ``planning`` rather than ``plan`` so that the submodule does not share its name
with the :func:`plan` function the package exports.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence

import numpy as np

from ..system import auto_time_step, build_system
from ..trains import get_train
from .spec import StudySpec, System, bridge_profiles, systems

__all__ = [
    "system_steps",
    "plan",
    "format_seconds",
]


def system_steps(spec: StudySpec, system: System) -> int:
    """Total time steps of one system over all speeds (known without running it)."""
    bridge = system.bridge(spec.modes)
    train = get_train(spec.train)
    lam = spec.wavelengths[0]
    steps = 0
    for v in spec.speeds:
        dt = auto_time_step(bridge, train, v, lam, spec.steps_per_period, spec.integrator)
        steps += build_system(bridge, train, v, dt, spec.approach, spec.free_vibration).n_steps
    return steps


def plan(
    spec: StudySpec, calibration_speeds: Sequence[float] = (20.0, 50.0, 80.0), workers: int | None = None
) -> dict:
    """Number of analyses and projected wall time from a short measured calibration.

    Every system's step count follows from the time-step rule (the nominal count: the
    early end of the free vibration only makes runs shorter). The rate in steps per second
    is measured on the costliest system (shortest span, highest frequency), the cheapest
    (longest span, lowest frequency) and one of the middle span, at three speeds with the
    study's profile count, with every worker busy at once as in the study: on a machine whose cores share
    memory bandwidth a kernel runs slower when its neighbours run too. Each system's
    statistics are timed too (:func:`_statistics_seconds`). All of it runs with one BLAS
    thread, as a study's workers do.
    """
    # OpenBLAS's own threads, which spin after each call, took the cores from the other
    # calibration thread: with the process's two, the paper preset's calibration measured
    # 57e3 steps/s for its middle system where a study's one-BLAS-thread workers run it at
    # 71-73e3, and the plan came out 1.2x too long. threadpoolctl limits the libraries
    # loaded when the limit is set: scipy.linalg's own OpenBLAS is imported first.
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _plan(spec, calibration_speeds, workers)


def _plan(spec: StudySpec, calibration_speeds: Sequence[float], workers: int | None) -> dict:
    from concurrent.futures import ThreadPoolExecutor

    sy = systems(spec)
    # A study runs each bridge once with all its rail qualities as one set of profiles.
    bridges = [s for s in sy if s.index[4] == 0]
    by_span: dict[float, int] = {}
    step_cache: dict[tuple, int] = {}
    for s in bridges:
        key = (s.span, s.frequency)
        if key not in step_cache:
            step_cache[key] = system_steps(spec, s)
        by_span[s.span] = by_span.get(s.span, 0) + step_cache[key]
    from .. import kernel
    from ..simulate import _grid_step, integration_batches, track_range
    from ..system import initial_state, wheel_input

    train = get_train(spec.train)
    n_workers = workers or os.cpu_count() or 1
    costliest = max(sy, key=lambda x: (-x.span, x.frequency))
    cheapest = min(sy, key=lambda x: (-x.span, x.frequency))
    # And one of the middle span, at its middle frequency: the rate is not linear in the
    # span (measured systems of the paper grid ran up to 1.24x a two-point projection).
    spans = sorted({x.span for x in sy})
    mid_span = spans[len(spans) // 2]
    at_mid = sorted((x for x in sy if x.span == mid_span), key=lambda x: x.frequency)
    middle = at_mid[len(at_mid) // 2]
    calibrated = list(dict.fromkeys([costliest, middle, cheapest]))
    rates, setups, inits = [], [], []
    prof = bridge_profiles(spec)
    # The kernel calls of a study's simulate: with shared phases, the qualities' profiles
    # integrated once and superposed.
    batches = integration_batches(prof)
    for s in calibrated:
        bridge = s.bridge(spec.modes)
        t0 = time.perf_counter()
        track = track_range(bridge, train, spec.approach, 1.0)
        inputs = [wheel_input(b.profiles, *track, _grid_step(prof), reference=b.reference) for b in batches]
        setups.append(time.perf_counter() - t0)
        pts = np.linspace(0.0, s.span, spec.points)
        cases = []
        for v in calibration_speeds:
            dt = auto_time_step(bridge, train, v, spec.wavelengths[0], spec.steps_per_period, spec.integrator)
            sys_ = build_system(bridge, train, v, dt, spec.approach, spec.free_vibration, spec.integrator)
            t0 = time.perf_counter()
            for b, ex in zip(batches, inputs, strict=True):
                cases.append((sys_, ex, initial_state(sys_, b.profiles, ex, reference=b.reference), b))
            inits.append(time.perf_counter() - t0)
        sys_, ex, state, b = cases[0]
        kernel.integrate(sys_, ex, state, pts, superposition=b.superposition)  # compile / load the cache

        def calibrate(_: int, cases=cases, pts=pts) -> float:
            t0 = time.perf_counter()
            for sys_, ex, state, b in cases:
                kernel.integrate(sys_, ex, state, pts, superposition=b.superposition)
            return sum(case[0].n_steps for case in cases) / len(batches) / (time.perf_counter() - t0)

        with ThreadPoolExecutor(n_workers) as pool:
            rates.append(float(np.mean(list(pool.map(calibrate, range(n_workers))))))
    # Steps per second (all profiles of one system, per core) depend on the span: more
    # vehicles act on a longer bridge at once. Interpolated piecewise linearly in span.
    by_cal: dict[float, list[float]] = {}
    for c, r in zip(calibrated, rates, strict=True):
        by_cal.setdefault(c.span, []).append(r)
    cal_spans = sorted(by_cal)
    cal_rates = [float(np.mean(by_cal[x])) for x in cal_spans]

    def rate_at(span: float) -> float:
        return float(np.interp(span, cal_spans, cal_rates))

    rate = float(np.mean(rates))
    statistics = _statistics_seconds(spec, cheapest)
    # Per bridge: the wheel input, the vehicles' start states, and the statistics of
    # each rail quality (about a sixth of a paper-preset bridge's time).
    setup = (
        float(np.mean(setups)) + len(spec.speeds) * float(np.mean(inits)) + len(spec.qualities) * statistics
    )
    total_steps = sum(by_span.values())
    # A small allowance for store writes and scheduling.
    overhead = 0.02
    per_span = {
        L: v / rate_at(L) + setup * sum(1 for x in bridges if x.span == L) for L, v in by_span.items()
    }
    core_seconds = sum(per_span.values())
    return {
        "name": spec.name,
        "systems": spec.n_systems,
        "profiles": spec.profiles,
        "speeds": len(spec.speeds),
        "analyses": spec.n_analyses,
        "time_steps": total_steps,
        "steps_per_second_one_core": rate,
        "steps_per_second_by_span": {f"{k:g}": rate_at(k) for k in sorted(by_span)},
        "calibration": [f"L = {c.span:g} m, f1 = {c.frequency:.2f} Hz" for c in calibrated],
        "superposed_qualities": batches[0].superposition is not None,
        "workers": n_workers,
        "projected_seconds": core_seconds * (1 + overhead) / n_workers,
        "seconds_by_span": {f"{k:g}": v * (1 + overhead) / n_workers for k, v in sorted(per_span.items())},
        "seconds_per_system": {
            f"{k:g}": v * (1 + overhead) / sum(1 for x in sy if x.span == k)
            for k, v in sorted(per_span.items())
        },
        "setup_seconds_per_system": setup,
        "statistics_seconds_per_system": statistics,
    }


def _statistics_seconds(spec: StudySpec, system: System) -> float:
    """Seconds of a system's statistics (:func:`railbridge.statistics.analyse`, with the
    bootstrap of the required sample sizes) at all the study's speeds.

    Timed on real peaks: one speed of ``system`` is simulated and its peaks repeated at
    every speed of the study. The bootstrap's draws are shared by the speeds, so its time
    is not linear in their number: timing a few speeds and scaling overestimated a
    ``paper`` system's statistics 3.4 times (7.5 s against 2.2 s).
    """
    import xarray as xr

    from ..statistics import analyse
    from .runner import simulate_bridge

    ds = simulate_bridge(spec, system, [max(spec.speeds)])
    one = ds.isel(profile=slice(0, spec.profiles)).assign_coords(profile=np.arange(spec.profiles))
    tiled = xr.concat([one.assign_coords(speed=[float(i)]) for i in range(len(spec.speeds))], dim="speed")
    t0 = time.perf_counter()
    analyse(tiled, pf=spec.pf, resamples=spec.resamples, seed=spec.seed)
    return time.perf_counter() - t0


def format_seconds(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    h, rem = divmod(int(round(s)), 3600)
    m, sec = divmod(rem, 60)
    return f"{h} h {m:02d} min" if h else f"{m} min {sec:02d} s"
