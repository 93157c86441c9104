"""Benchmark the parametric study: paper-preset projection, strong scaling, task overhead.

Prints:
* the `paper` preset's projected wall time on this machine (short calibration) and where the
  time goes per span, for the Newmark and the exact-modal integrators;
* one full system of the shortest, stiffest span timed against its projection;
* the `quick` preset on a LocalCluster with 1 and 2 workers (median of --repeats runs) and the
  per-task scheduling overhead (wall time of the run minus the tasks' own compute time).

Usage: python benchmarks/bench_study.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import xarray as xr

from railbridge.study import (
    format_seconds,
    plan,
    preset,
    run_study,
    run_system,
    system_steps,
    systems,
)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-system", action="store_true", help="skip the measured systems")
    ap.add_argument("--skip-quick", action="store_true")
    args = ap.parse_args()

    paper = preset("paper")
    for spec in (paper, dataclasses.replace(paper, integrator="newmark"), preset("convergence")):
        p = plan(spec)
        spans = ", ".join(f"{k} m: {format_seconds(v)}" for k, v in p["seconds_by_span"].items())
        print(
            f"{spec.name} preset, {spec.integrator}: {p['time_steps']:.3e} steps, "
            f"{min(p['steps_per_second_by_span'].values()):.3e}-"
            f"{max(p['steps_per_second_by_span'].values()):.3e} steps/s/core with "
            f"{p['workers']} cores busy "
            f"(calibrated on {'; '.join(p['calibration'])}) -> projected "
            f"{format_seconds(p['projected_seconds'])} on {p['workers']} workers",
            flush=True,
        )
        print(f"  by span: {spans}", flush=True)
        if spec is paper:
            proj = p

    if not args.skip_system:
        # One measured system of each span (its middle frequency and mass) and the costliest
        # (stiffest 10 m), run two at a time so that both cores are busy as in a study.
        from concurrent.futures import ThreadPoolExecutor

        sy = systems(paper)
        picks = [max(sy, key=lambda x: (-x.span, x.frequency))]
        for span in paper.spans:
            picks.append(next(x for x in sy if x.span == span and x.index[1] == 2 and x.index[2] == 1))

        def measure(s):
            t0 = time.perf_counter()
            run_system(paper, s)
            return time.perf_counter() - t0

        with ThreadPoolExecutor(proj["workers"]) as pool:
            measured = list(pool.map(measure, picks))
        for s, el in zip(picks, measured, strict=True):
            pr = (
                system_steps(paper, s) / proj["steps_per_second_by_span"][f"{s.span:g}"]
                + proj["setup_seconds_per_system"]
            ) * 1.02
            print(
                f"system L = {s.span:g} m, f1 = {s.frequency:.2f} Hz (81 speeds x 150 profiles, "
                f"cores busy): {el:.1f} s measured, {pr:.1f} s projected ({el / pr:.2f})",
                flush=True,
            )

    if args.skip_quick:
        return
    quick = preset("quick")
    walls: dict[int, list[float]] = {1: [], 2: []}
    overhead = []
    for _ in range(args.repeats):
        for w in (1, 2):
            d = Path(tempfile.mkdtemp())
            try:
                t0 = time.perf_counter()
                stats = run_study(quick, d / "q.zarr", workers=w)
                walls[w].append(time.perf_counter() - t0)
                task_s = float(np.nansum(xr.open_zarr(d / "q.zarr", consolidated=False).task_seconds.values))
                if w == 1:
                    # Outside the tasks' own compute, after the cluster is up: scheduling,
                    # worker start-up (numba cache load), store writes and flags.
                    busy = stats["seconds"] - stats.get("cluster_seconds", 0.0)
                    overhead.append((busy - task_s) / busy)
            finally:
                shutil.rmtree(d, ignore_errors=True)
    m1, m2 = statistics.median(walls[1]), statistics.median(walls[2])
    print(
        f"quick preset ({quick.n_systems} systems): 1 worker {m1:.1f} s, 2 workers {m2:.1f} s "
        f"(medians of {args.repeats}); speed-up {m1 / m2:.2f}x"
    )
    print(
        f"quick preset, 1 worker: share of the run (after the LocalCluster is up) spent outside "
        f"the tasks' compute: {100 * statistics.median(overhead):.1f} %"
    )


if __name__ == "__main__":
    main()
