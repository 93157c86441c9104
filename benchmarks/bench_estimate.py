"""The time estimate of a run against its measured simulation (``estimate_cost``).

Simulates the case-study bridge (L = 30 m, f1 = 3.15 Hz) with the Railjet-like train on one
thread with 1-50 modes and 2 or 150 profiles (1000 harmonics, poor rails), at one or two
speeds, and prints the wall time of ``simulate``, the estimate that ``railbridge run`` prints
as "up to", and their ratio, which must stay below 1 on a quiet machine. The constants of
:data:`railbridge.simulate.COST_MODEL` were fitted to this benchmark's output.

Usage: python benchmarks/bench_estimate.py
"""

from __future__ import annotations

import time
import warnings

from railbridge import Bridge, german_spectrum, get_train, harmonic_profiles, simulate
from railbridge.simulate import estimate_cost


def main() -> None:
    warnings.simplefilter("ignore")  # few modes on purpose
    train = get_train("railjet")
    spectrum = german_spectrum(1.0)
    # Untimed: the kernel's numba cache is loaded once.
    simulate(Bridge(30.0, 9.47e5, 3.15, 0.01, 5), train, [80.0], harmonic_profiles(spectrum, 2, 200, 1))
    worst = 0.0
    for modes in (1, 5, 10, 20, 35, 50):
        for count in (2, 150):
            bridge = Bridge(30.0, 9.47e5, 3.15, 0.01, modes)
            profiles = harmonic_profiles(spectrum, count, 1000, 1)
            speeds = [80.0] if modes >= 20 else [60.0, 80.0]
            est = estimate_cost(
                bridge, train, speeds, count, harmonics=1000, shortest_wavelength=3.0, workers=1
            )
            t0 = time.perf_counter()
            simulate(bridge, train, speeds, profiles, workers=1)
            wall = time.perf_counter() - t0
            ratio = wall / est["seconds"]
            worst = max(worst, ratio)
            print(
                f"{modes:2d} modes, {count:3d} profiles, {len(speeds)} speed(s): "
                f"{est['time_steps']:.3g} steps, measured {wall:6.2f} s, "
                f"estimated {est['seconds']:6.2f} s, ratio {ratio:.2f}",
                flush=True,
            )
    print(f"largest measured / estimated: {worst:.2f}")


if __name__ == "__main__":
    main()
