"""Accuracy of the automatic time step against a converged reference.

Grid (Speed II issue): spans 10, 15, 20, 30 m x the lowest and the highest EN 1991-2 first
frequency x speeds 20-90 m/s in 10 m/s steps x poor rails (a = 1), 20 profiles plus the
perfect-rail reference; the mean mass of the study's mass law and the lowest damping law
(steel, EN 1991-2 Table 6.6: the most resonant case). The reference is Newmark's average
acceleration rule at a quarter of the former automatic step, ``dt = 1 / (200 f_max)`` with
``f_max = max(N^2 f1, f_vehicle, v / lambda_min)``.

For every analysis (system, speed, profile) the relative error of the peak deflection and of
the peak acceleration is computed; the script prints the worst over the whole grid and per
system. ``--sweep`` also prints the worst errors for other step rules (for choosing one).

``--holdout`` runs a second grid that played no part in choosing the rule: spans 12.5,
17.5 and 25 m, each at its lowest EN 1991-2 frequency with the lightest mass (steel
damping), the middle frequency with the heaviest mass (steel) and the highest frequency
with the lightest mass (prestressed concrete damping); speeds 25-95 m/s; other profiles
(seed 7).

``--seed`` and ``--profiles`` draw other and more profiles on either grid (a further check
of a rule chosen on the defaults).

Usage: python benchmarks/bench_accuracy.py [--profiles 20] [--seed S] [--cache FILE] [--sweep] [--holdout]
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from railbridge import system
from railbridge.bridge import Bridge
from railbridge.eurocode import frequency_lower, frequency_upper
from railbridge.irregularity import german_spectrum, harmonic_profiles
from railbridge.simulate import simulate
from railbridge.study import damping_value, mass_values, preset
from railbridge.system import auto_time_step, resolved_frequency, vehicle_frequency_max
from railbridge.trains import get_train

SPANS = (10.0, 15.0, 20.0, 30.0)
SPEEDS = tuple(float(v) for v in range(20, 91, 10))
LAMBDA_MIN = 2.0


def grid(spans=SPANS) -> list[Bridge]:
    spec = preset("paper")
    out = []
    for span in spans:
        mass = float(np.median(mass_values(spec, span)))
        zeta = damping_value(spec, span, "steel")
        for f1 in (float(frequency_lower(span)), float(frequency_upper(span))):
            out.append(Bridge(span, mass, f1, zeta, 5))
    return out


def holdout_grid() -> list[Bridge]:
    """The second grid (see the module docstring)."""
    spec = preset("paper")
    out = []
    for span in (12.5, 17.5, 25.0):
        light, heavy = float(mass_values(spec, span).min()), float(mass_values(spec, span).max())
        lo, hi = float(frequency_lower(span)), float(frequency_upper(span))
        cases = ((lo, light, "steel"), ((lo + hi) / 2, heavy, "steel"), (hi, light, "prestressed"))
        for f1, mass, law in cases:
            out.append(Bridge(span, mass, f1, damping_value(spec, span, law), 5))
    return out


def peaks(bridge, train, profiles, dts, integrator, workers) -> np.ndarray:
    """(2, speed, 1 + profile) peaks [deflection, acceleration], reference in column 0."""

    def one(k):
        ds = simulate(
            bridge, train, [SPEEDS[k]], profiles, time_step=float(dts[k]), integrator=integrator, workers=1
        )
        return np.stack(
            [
                np.concatenate([ds[f"reference_peak_{q}"].values, ds[f"peak_{q}"].values[0]])
                for q in ("deflection", "acceleration")
            ]
        )

    order = np.argsort(-1.0 / (np.asarray(dts) * np.asarray(SPEEDS)))  # longest runs first
    with ThreadPoolExecutor(workers) as pool:
        res = dict(zip(order, pool.map(one, order), strict=True))
    return np.stack([res[k] for k in range(len(SPEEDS))], axis=1)


def reference_dt(bridge, train, v) -> float:
    return 1.0 / (200 * max(bridge.frequencies[-1], vehicle_frequency_max(train), v / LAMBDA_MIN))


def rule_dt(bridge, train, v, n, band) -> float:
    """Candidate rules for the sweep: n steps per period of the exact-modal resolved frequency
    with the bridge band ``band``."""
    return 1.0 / (n * resolved_frequency(bridge, train, v, LAMBDA_MIN, "exact-modal", band))


def errors(test: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Worst relative error per quantity over speeds and profiles."""
    return np.max(np.abs(test - ref) / ref, axis=(1, 2))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profiles", type=int, default=20)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/railbridge_accuracy_references.npz"))
    ap.add_argument("--sweep", action="store_true")
    ap.add_argument("--skip-auto", action="store_true")
    ap.add_argument("--bands", default="f1,30Hz,f3,fN")
    ap.add_argument("--steps", default="10,15,20,30")
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--holdout", action="store_true", help="the second grid, not used to choose the rule")
    ap.add_argument("--seed", type=int, help="profiles' seed (default 2019, or 7 with --holdout)")
    args = ap.parse_args()
    global SPEEDS
    train = get_train("railjet")
    seed = args.seed if args.seed is not None else 7 if args.holdout else 2019
    if args.holdout:
        SPEEDS = tuple(float(v) for v in range(25, 96, 10))
    profiles = harmonic_profiles(german_spectrum(1.0), args.profiles, seed=seed)
    bridges = holdout_grid() if args.holdout else grid()
    cache = dict(np.load(args.cache)) if args.cache.exists() else {}
    refs = []
    for b in bridges:
        # Everything the reference depends on is in the key (a change of the grid's masses
        # once left a cache of other bridges in use).
        key = f"{b.span:g}_{b.frequency:.4f}_{b.mass:.0f}_{b.damping:.5f}_{args.profiles}_{seed}"
        key += f"_{SPEEDS[0]:g}"
        if key not in cache:
            t0 = time.perf_counter()
            dts = [reference_dt(b, train, v) for v in SPEEDS]
            cache[key] = peaks(b, train, profiles, dts, "newmark", args.workers)
            np.savez(args.cache, **cache)
            print(
                f"reference L = {b.span:g} m, f1 = {b.frequency:.2f} Hz: {time.perf_counter() - t0:.0f} s",
                flush=True,
            )
        refs.append(cache[key])

    def evaluate(label, dt_of, integrator):
        worst = np.zeros(2)
        rows = []
        t0 = time.perf_counter()
        for b, ref in zip(bridges, refs, strict=True):
            dts = [dt_of(b, v) for v in SPEEDS]
            test = peaks(b, train, profiles, dts, integrator, args.workers)
            e = errors(test, ref)
            worst = np.maximum(worst, e)
            rel = np.abs(test[1] - ref[1]) / ref[1]
            k, p = np.unravel_index(np.argmax(rel), rel.shape)
            where = (
                f" (worst at {SPEEDS[k]:g} m/s, {'reference' if p == 0 else f'profile {p - 1}'}: "
                f"{ref[1, k, p]:.4g} m/s^2)"
            )
            rows.append(
                f"  L = {b.span:4g} m, f1 = {b.frequency:6.2f} Hz, dt = {min(dts) * 1e3:.3f}-"
                f"{max(dts) * 1e3:.3f} ms: deflection {100 * e[0]:.3f} %, "
                f"acceleration {100 * e[1]:.3f} %{where}"
            )
        print(
            f"{label}: worst error over the grid: deflection {100 * worst[0]:.3f} %, "
            f"acceleration {100 * worst[1]:.3f} % ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
        if args.verbose:
            print("\n".join(rows), flush=True)
        return rows

    for integ in () if args.skip_auto else ("newmark", "exact-modal"):
        rows = evaluate(
            f"automatic step, {integ}",
            lambda b, v, i=integ: auto_time_step(b, train, v, LAMBDA_MIN, None, i),
            integ,
        )
        print("\n".join(rows))
    if args.sweep:
        for band in args.bands.split(","):
            system.EXACT_MODAL_BAND = band  # the numerical checks use the same band
            for n in (int(k) for k in args.steps.split(",")):
                evaluate(
                    f"sweep exact-modal, n = {n}, band {band}",
                    lambda b, v, n=n, band=band: rule_dt(b, train, v, n, band),
                    "exact-modal",
                )


if __name__ == "__main__":
    main()
