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

from railbridge.study import format_seconds, plan, preset, run_study, run_system, systems


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-system", action="store_true")
    args = ap.parse_args()

    paper = preset("paper")
    for integ in ("newmark", "exact-modal"):
        spec = dataclasses.replace(paper, integrator=integ)
        p = plan(spec)
        spans = ", ".join(f"{k} m: {format_seconds(v)}" for k, v in p["seconds_by_span"].items())
        print(f"paper preset, {integ}: {p['time_steps']:.3e} steps, "
              f"{p['steps_per_second_one_core']:.3e} steps/s/core -> projected "
              f"{format_seconds(p['projected_seconds'])} on {p['workers']} workers")
        print(f"  by span: {spans}")
    proj = p

    if not args.skip_system:
        s = max((x for x in systems(paper) if x.span == min(paper.spans)), key=lambda x: x.frequency)
        t0 = time.perf_counter()
        run_system(paper, s)
        el = time.perf_counter() - t0
        n_span = sum(1 for x in systems(paper) if x.span == s.span)
        per = proj["seconds_by_span"][f"{s.span:g}"] * proj["workers"] / n_span
        print(f"one system (L = {s.span:g} m, f1 = {s.frequency:.2f} Hz, all 81 speeds x 150 "
              f"profiles): {el:.1f} s measured, {per:.1f} s projected (span average)")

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
                task_s = float(np.nansum(xr.open_zarr(d / "q.zarr", consolidated=False)
                                         .task_seconds.values))
                if w == 1:
                    # Outside the tasks' own compute, after the cluster is up: scheduling,
                    # worker start-up (numba cache load), store writes and flags.
                    busy = stats["seconds"] - stats.get("cluster_seconds", 0.0)
                    overhead.append((busy - task_s) / busy)
            finally:
                shutil.rmtree(d, ignore_errors=True)
    m1, m2 = statistics.median(walls[1]), statistics.median(walls[2])
    print(f"quick preset ({quick.n_systems} systems): 1 worker {m1:.1f} s, 2 workers {m2:.1f} s "
          f"(medians of {args.repeats}); speed-up {m1 / m2:.2f}x")
    print(f"quick preset, 1 worker: share of the run (after the LocalCluster is up) spent outside "
          f"the tasks' compute: {100 * statistics.median(overhead):.1f} %")


if __name__ == "__main__":
    main()
