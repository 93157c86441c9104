"""Benchmark: the paper's case study, 150 profiles + reference, 81 speeds 10-90 m/s.

Simulation only (``simulate``), with the default exact-modal integrator and with Newmark
in the same run: wall time (median of several repeats), the time-step rule and nominal
profile-steps per second (the early end of the free vibration makes real runs shorter).
Usage: python benchmarks/bench_case_study.py [--repeats 3] [--workers N]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

from railbridge.bridge import Bridge
from railbridge.irregularity import german_spectrum, harmonic_profiles
from railbridge.simulate import simulate
from railbridge.system import STEPS_PER_PERIOD, build_system
from railbridge.trains import get_train


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--profiles", type=int, default=150)
    args = ap.parse_args()
    bridge = Bridge(30.0, 9.47e5, 3.15, 0.01, 5)
    train = get_train("railjet")
    speeds = np.arange(10.0, 90.0 + 1e-9, 1.0)
    profiles = harmonic_profiles(german_spectrum(1.0), args.profiles, seed=2019)
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}"
    )
    medians = {}
    for integ in ("exact-modal", "newmark"):
        # warm-up: compile the kernel (cached on disk afterwards)
        simulate(bridge, train, [90.0], harmonic_profiles(german_spectrum(1.0), 2, seed=0), integrator=integ)
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            ds = simulate(bridge, train, speeds, profiles, workers=args.workers, integrator=integ)
            times.append(time.perf_counter() - t0)
        steps = sum(
            build_system(bridge, train, v, float(dt), 10.0, 1.0).n_steps
            for v, dt in zip(speeds, ds.time_step.values, strict=True)
        )
        med = medians[integ] = statistics.median(times)
        print(
            f"{integ}: dt = 1 / ({STEPS_PER_PERIOD[integ]} * max(f_N bridge, f vehicle, "
            f"v / lambda_min)) = {ds.time_step.values.min() * 1e3:.4f} ms; {steps} steps over all "
            f"speeds x {args.profiles + 1} columns; wall times [s]: "
            f"{', '.join(f'{t:.1f}' for t in times)}; median {med:.1f} s; "
            f"{steps * (args.profiles + 1) / med:.3e} nominal profile-steps/s"
        )
    print(f"exact-modal (default) vs Newmark: {medians['newmark'] / medians['exact-modal']:.2f}x faster")


if __name__ == "__main__":
    main()
