"""Benchmark the compiled kernel against the dense NumPy path on the same inputs.

Prints, in one run: the kernel's profile-steps per second on the case-study bridge
(Railjet-like train, 150 profiles + reference, a few speeds, one thread); the cost of a step
split into its fixed part (independent of the profiles: the operator, the calls) and its
part per profile, from runs with 8, 151 and 451 columns (451: a study's three rail qualities
of 150 profiles); the step of those three qualities when their profiles share phases and
are superposed from 151 integrated columns (eq. M24); and its speed-up over
:func:`railbridge.system.integrate_numpy` (the plain dense Newmark path, one analysis at a
time) on a few short analyses, so the gain is a ratio measured on this machine today.

Usage: python benchmarks/bench_kernel.py [--repeats 3] [--integrator exact-modal]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

from railbridge import kernel
from railbridge.bridge import Bridge
from railbridge.irregularity import german_spectrum, harmonic_profiles
from railbridge.simulate import _grid_step, track_range
from railbridge.system import auto_time_step, build_system, initial_state, integrate_numpy, wheel_input
from railbridge.trains import Train, get_train


def setup(bridge, train, speed, profiles, integrator, dt=None):
    dt = dt or auto_time_step(bridge, train, speed, 2.0, None, integrator)
    sys = build_system(bridge, train, speed, dt, 10.0, 1.0, integrator)
    ex = wheel_input(profiles, *track_range(bridge, train, 10.0, speed * dt), _grid_step(profiles))
    return sys, ex, initial_state(sys, profiles, ex)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--integrator", default="newmark")
    args = ap.parse_args()
    bridge = Bridge(30.0, 9.47e5, 3.15, 0.01, 5)
    train = get_train("railjet")
    pts = np.linspace(0, 30.0, 61)
    prof = harmonic_profiles(german_spectrum(1.0), 150, seed=2019)
    cases = [setup(bridge, train, v, prof, args.integrator) for v in (40.0, 68.0, 84.0)]
    kernel.integrate(*cases[0], pts)  # compile / load the cache
    rates = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        steps = 0
        for sys, ex, s0 in cases:
            kernel.integrate(sys, ex, s0, pts)
            steps += sys.n_steps * ex.n_profiles
        rates.append(steps / (time.perf_counter() - t0))
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}"
    )
    print(
        f"kernel ({args.integrator}, case study, 151 columns, 3 speeds, one thread): "
        f"{statistics.median(rates):.3e} profile-steps/s (median of {args.repeats})"
    )

    # Fixed and per-profile cost of a step: a straight line through the time per step
    # against the number of columns (one speed, best of the repeats).
    per_step = {}
    for n in (7, 150, 450):
        p = harmonic_profiles(german_spectrum(1.0), n, seed=2019)
        sys, ex, s0 = setup(bridge, train, 68.0, p, args.integrator)
        kernel.integrate(sys, ex, s0, pts)
        best = np.inf
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = kernel.integrate(sys, ex, s0, pts)
            best = min(best, (time.perf_counter() - t0) / res.steps)
        per_step[n + 1] = best
    cols = np.array(list(per_step), float)
    slope, fixed = np.polyfit(cols, np.array(list(per_step.values())), 1)
    print(
        "cost of a step (68 m/s): "
        + ", ".join(f"{c} columns {t * 1e6:.1f} us" for c, t in per_step.items())
        + f"; fixed part {fixed * 1e6:.1f} us, per column {slope * 1e9:.0f} ns"
    )

    # A study's three rail qualities with shared phases (eq. M24): 150 profiles integrated
    # and superposed to 450, against integrating the 450 profiles directly.
    p = harmonic_profiles(german_spectrum(1.0), 150, seed=2019)
    sys, ex, s0 = setup(bridge, train, 68.0, p, args.integrator)
    base = np.concatenate([[0], np.tile(np.arange(1, 151), 3)])
    scale = np.concatenate([[1.0], np.repeat([1.0, 1.36, 1.64], 150)])
    kernel.integrate(sys, ex, s0, pts, superposition=(base, scale))
    best = np.inf
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        res = kernel.integrate(sys, ex, s0, pts, superposition=(base, scale))
        best = min(best, (time.perf_counter() - t0) / res.steps)
    print(
        f"three qualities by superposition (68 m/s): 151 columns integrated, 451 output "
        f"columns {best * 1e6:.1f} us per step against {per_step[451] * 1e6:.1f} us for 451 "
        f"integrated ({per_step[451] / best:.2f}x)"
    )

    # Kernel vs the dense NumPy path, same inputs, one analysis per profile as that path
    # would be used: two coaches, 2 profiles, 68 m/s, a short run.
    short = Train("two coaches", get_train("railjet").vehicles[1:3])
    few = harmonic_profiles(german_spectrum(1.0), 2, seed=1)
    sys, ex, s0 = setup(bridge, short, 68.0, few, args.integrator)
    kernel.integrate(sys, ex, s0, pts)
    tk, tn = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        kernel.integrate(sys, ex, s0, pts)
        tk.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        integrate_numpy(sys, ex, s0, pts)
        tn.append(time.perf_counter() - t0)
    k, n = statistics.median(tk), statistics.median(tn)
    print(
        f"dense NumPy path vs kernel ({sys.n_steps} steps x {ex.n_profiles} columns, two coaches): "
        f"{n:.2f} s vs {k * 1e3:.1f} ms, speed-up {n / k:.0f}x"
    )


if __name__ == "__main__":
    main()
