"""Benchmark the parametric study: paper-preset projection, strong scaling, task overhead.

Prints:
* the `paper` preset's projected wall time on this machine (short calibration) and where the
  time goes per span, for the Newmark and the exact-modal integrators;
* one full system of the shortest, stiffest span timed against its projection;
* the `quick` preset on a fresh LocalCluster with 1 and 2 workers (median of --repeats runs),
  split into starting the cluster and the rest, and the per-task scheduling overhead (wall
  time of the run minus the tasks' own compute time);
* ``railbridge study run quick --workers 1|2`` end to end, as a user runs it;
* the `quick` preset on an already running cluster of 1 and 2 workers (``run_study`` with
  ``scheduler=``, after one untimed study on it), which separates how the study's own work
  scales from the fixed cost of starting and stopping a LocalCluster.

With ``--compare REV`` it only measures the `quick` preset's scaling, fresh and on a running
cluster, for this checkout and a git worktree of REV, in child processes run in turns
(``--rounds`` of them), and prints the median of the per-pair ratios of each: a same-hour
comparison on a noisy host. With ``--sizes 160,400`` it only measures the fresh-cluster
scaling of the `quick` grid with those profile counts.

Usage: python benchmarks/bench_study.py [--repeats 3] [--skip-plan] [--skip-system] [--skip-quick]
       python benchmarks/bench_study.py --compare REV [--rounds 3] [--repeats 2]
       python benchmarks/bench_study.py --sizes 160,400 [--repeats 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import xarray as xr

import railbridge.study
from railbridge.study import (
    format_seconds,
    plan,
    preset,
    run_study,
    run_system,
    system_steps,
    systems,
)

# A tree of --compare from before WORKER_CONFIG runs its running clusters with Dask's defaults.
WORKER_CONFIG = getattr(railbridge.study, "WORKER_CONFIG", {})


def _warm() -> None:
    """Worker start-up: imports and the kernel's cache, outside the measured time."""
    quick = dataclasses.replace(preset("quick"), speeds=(90.0,))
    run_system(quick, systems(quick)[0])


def _measure(spec_json: str, index: tuple[int, ...]) -> float:
    """Seconds of one system's bridge (all its rail qualities, statistics included) in a
    worker process, as a study's task computes it."""
    from railbridge.study import StudySpec

    spec = StudySpec.from_json(spec_json)
    system = next(s for s in systems(spec) if s.index == index)
    t0 = time.perf_counter()
    run_system(spec, system)
    return time.perf_counter() - t0


def check_systems(spec, proj: dict) -> None:
    """One measured system of each span (its middle frequency and mass) and the costliest
    (stiffest shortest span) against the plan's projection.

    Run two at a time in worker processes with one BLAS thread each, as a study's Dask
    workers run (threads of one process would also share the interpreter and oversubscribe
    the statistics' BLAS)."""
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    sy = systems(spec)
    picks = [max(sy, key=lambda x: (-x.span, x.frequency))]
    mid_f = len({x.index[1] for x in sy}) // 2
    mid_m = len({x.index[2] for x in sy}) // 2
    for span in spec.spans:
        picks.append(next(x for x in sy if x.span == span and x.index[1] == mid_f and x.index[2] == mid_m))
    # One BLAS thread in the workers: set before they start (they import numpy first),
    # and put back after, for the rest of this script.
    saved = {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    os.environ.update(dict.fromkeys(saved, "1"))
    try:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(proj["workers"], mp_context=ctx, initializer=_warm) as pool:
            measured = list(pool.map(_measure, [spec.to_json()] * len(picks), [s.index for s in picks]))
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    total_m = total_p = 0.0
    for s, el in zip(picks, measured, strict=True):
        pr = (
            system_steps(spec, s) / proj["steps_per_second_by_span"][f"{s.span:g}"]
            + proj["setup_seconds_per_system"]
        ) * 1.02
        total_m, total_p = total_m + el, total_p + pr
        print(
            f"{spec.name} system L = {s.span:g} m, f1 = {s.frequency:.2f} Hz ({len(spec.speeds)} speeds x "
            f"{spec.profiles} profiles x {len(spec.qualities)} qualities, cores busy): {el:.1f} s measured, "
            f"{pr:.1f} s projected ({el / pr:.2f})",
            flush=True,
        )
    print(f"{spec.name}: measured systems in sum {total_m / total_p:.2f}x their projection", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-system", action="store_true", help="skip the measured systems")
    ap.add_argument("--skip-quick", action="store_true")
    ap.add_argument("--skip-plan", action="store_true", help="skip the projections and measured systems")
    ap.add_argument(
        "--convergence-systems", action="store_true", help="also measure the convergence preset's systems"
    )
    ap.add_argument("--compare", help="a git revision whose quick-preset scaling to measure in turns")
    ap.add_argument("--rounds", type=int, default=3, help="turns of each tree with --compare")
    ap.add_argument(
        "--sizes",
        help="profile counts (comma-separated) of the quick grid whose fresh-cluster scaling to "
        "measure instead of the rest, e.g. 160,400",
    )
    ap.add_argument("--scaling-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.sizes:
        sizes([int(n) for n in args.sizes.split(",")], args.repeats)
        return
    if args.scaling_child:
        print("RESULT", json.dumps(scaling_pairs(args.repeats)))
        return
    if args.compare:
        compare(args.compare, args.rounds, args.repeats)
        return

    paper, convergence = preset("paper"), preset("convergence")
    projections = {}
    planned = (paper, dataclasses.replace(paper, integrator="newmark"), convergence)
    for spec in () if args.skip_plan else planned:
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
        if spec.integrator == "exact-modal":
            projections[spec.name] = p

    if not (args.skip_system or args.skip_plan):
        for spec in (paper, convergence) if args.convergence_systems else (paper,):
            check_systems(spec, projections[spec.name])

    if args.skip_quick:
        return
    quick = preset("quick")
    walls: dict[int, list[float]] = {1: [], 2: []}
    starts: dict[int, list[float]] = {1: [], 2: []}
    overhead = []
    for _ in range(args.repeats):
        for w in (1, 2):
            d = Path(tempfile.mkdtemp())
            try:
                t0 = time.perf_counter()
                stats = run_study(quick, d / "q.zarr", workers=w)
                walls[w].append(time.perf_counter() - t0)
                starts[w].append(stats.get("cluster_seconds", 0.0))
                task_s = float(np.nansum(xr.open_zarr(d / "q.zarr", consolidated=False).task_seconds.values))
                if w == 1:
                    # Outside the tasks' own compute, after the cluster is up: scheduling,
                    # worker start-up (numba cache load), store writes and flags.
                    busy = stats["seconds"] - stats.get("cluster_seconds", 0.0)
                    overhead.append((busy - task_s) / busy)
            finally:
                shutil.rmtree(d, ignore_errors=True)
    m1, m2 = statistics.median(walls[1]), statistics.median(walls[2])
    s1, s2 = statistics.median(starts[1]), statistics.median(starts[2])
    after = [statistics.median(a - b for a, b in zip(walls[w], starts[w], strict=True)) for w in (1, 2)]
    print(
        f"quick preset ({quick.n_systems} systems) on a fresh LocalCluster: 1 worker {m1:.1f} s, "
        f"2 workers {m2:.1f} s (medians of {args.repeats}); speed-up {m1 / m2:.2f}x"
    )
    print(
        f"  of which starting the cluster (and creating the store): {s1:.1f} s and {s2:.1f} s; "
        f"the rest {after[0]:.1f} s and {after[1]:.1f} s, speed-up {after[0] / after[1]:.2f}x"
    )
    print(
        f"quick preset, 1 worker: share of the run (after the LocalCluster is up) spent outside "
        f"the tasks' compute: {100 * statistics.median(overhead):.1f} %"
    )
    cli_scaling(args.repeats)
    running_cluster(quick, args.repeats)


def cli_scaling(repeats: int) -> None:
    """``railbridge study run quick --workers 1|2`` end to end, as a user runs it (its own
    interpreter, imports, LocalCluster, progress bar and exit); interleaved."""
    import subprocess
    import sys

    exe = Path(sys.executable).with_name("railbridge")
    exe = exe if exe.exists() else Path(shutil.which("railbridge") or "railbridge")
    walls: dict[int, list[float]] = {1: [], 2: []}
    for _ in range(repeats):
        for w in (1, 2):
            d = Path(tempfile.mkdtemp())
            try:
                cmd = [str(exe), "study", "run", "quick", "--store", str(d / "q.zarr"), "--workers", str(w)]
                t0 = time.perf_counter()
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                walls[w].append(time.perf_counter() - t0)
            finally:
                shutil.rmtree(d, ignore_errors=True)
    m1, m2 = statistics.median(walls[1]), statistics.median(walls[2])
    print(
        f"railbridge study run quick (the command, end to end): 1 worker {m1:.1f} s, 2 workers "
        f"{m2:.1f} s (medians of {repeats}); speed-up {m1 / m2:.2f}x"
    )


def sizes(profiles: list[int], repeats: int) -> None:
    """The quick grid with more profiles per system, 1 and 2 workers from a fresh
    LocalCluster (interleaved): the fixed start-up weighs less as the work grows."""
    for n in profiles:
        spec = dataclasses.replace(preset("quick"), profiles=n, description=f"quick with {n} profiles")
        walls: dict[int, list[float]] = {1: [], 2: []}
        for _ in range(repeats):
            for w in (1, 2):
                walls[w].append(_timed_study(spec, workers=w))
        m1, m2 = statistics.median(walls[1]), statistics.median(walls[2])
        print(
            f"quick grid, {n} profiles, fresh LocalCluster: 1 worker {m1:.1f} s, 2 workers {m2:.1f} s "
            f"(medians of {repeats}); speed-up {m1 / m2:.2f}x",
            flush=True,
        )


def _timed_study(spec, **kw) -> float:
    """Wall time of one ``run_study`` into a fresh temporary store [s]."""
    d = Path(tempfile.mkdtemp())
    try:
        t0 = time.perf_counter()
        run_study(spec, d / "q.zarr", **kw)
        return time.perf_counter() - t0
    finally:
        shutil.rmtree(d, ignore_errors=True)


def _running_walls(spec, repeats: int) -> dict[int, list[float]]:
    """1- and 2-worker walls of ``spec`` on clusters that are already up and have run one
    untimed study each (imports and the kernel's cache loaded), interleaved. Both clusters
    stay up throughout: the idle one's workers only send heartbeats. They are started as
    the README advises for a cluster of one's own (``WORKER_CONFIG``), which also keeps
    Dask's ``MALLOC_TRIM_THRESHOLD_`` out of this process's environment (the nanny puts it
    there, and every worker started later would inherit it)."""
    import dask
    from dask.distributed import LocalCluster

    walls: dict[int, list[float]] = {1: [], 2: []}
    with dask.config.set(WORKER_CONFIG):
        clusters = {
            w: LocalCluster(n_workers=w, threads_per_worker=1, processes=True, dashboard_address=None)
            for w in (1, 2)
        }
    try:
        for k in range(repeats + 1):
            for w, cluster in clusters.items():
                t = _timed_study(spec, scheduler=cluster.scheduler_address)
                if k:  # the first study on a cluster warms it
                    walls[w].append(t)
    finally:
        for cluster in clusters.values():
            cluster.close()
    return walls


def running_cluster(spec, repeats: int) -> None:
    """The study on a cluster that is already up, as on a shared cluster (:func:`_running_walls`)."""
    walls = _running_walls(spec, repeats)
    m1, m2 = statistics.median(walls[1]), statistics.median(walls[2])
    print(
        f"quick preset on a running cluster: 1 worker {m1:.1f} s, 2 workers {m2:.1f} s "
        f"(medians of {repeats}); speed-up {m1 / m2:.2f}x"
    )


def scaling_pairs(repeats: int) -> dict[str, list[float]]:
    """1- and 2-worker walls of the quick preset, in pairs: ``run_study`` on a fresh
    LocalCluster, and on running clusters (after one untimed study on each)."""
    quick = preset("quick")
    out: dict[str, list[float]] = {"fresh1": [], "fresh2": []}
    for _ in range(repeats):
        for w in (1, 2):
            out[f"fresh{w}"].append(_timed_study(quick, workers=w))
    running = _running_walls(quick, repeats)
    return {**out, "running1": running[1], "running2": running[2]}


def compare(rev: str, rounds: int, repeats: int) -> None:
    """This checkout's quick-preset scaling against revision ``rev``'s, in turns."""
    root = Path(__file__).resolve().parents[1]
    tmp = Path(tempfile.mkdtemp())
    other = tmp / "other"
    subprocess.run(["git", "-C", str(root), "worktree", "add", "-q", "--detach", str(other), rev], check=True)
    trees = {"this checkout": root / "src", rev: other / "src"}
    pairs: dict[str, dict[str, list[float]]] = {name: {} for name in trees}

    def child(src: Path, n: int) -> subprocess.CompletedProcess:
        env = {**os.environ, "PYTHONPATH": str(src)}
        cmd = [sys.executable, __file__, "--scaling-child", "--repeats", str(n)]
        return subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)

    try:
        # A new worktree's numba cache is empty: its first study would compile the kernel.
        for src in trees.values():
            child(src, 0)
        for r in range(rounds):
            for name, src in trees.items():
                res = child(src, repeats)
                got = json.loads(next(x for x in res.stdout.splitlines() if x.startswith("RESULT"))[7:])
                for key, walls in got.items():
                    pairs[name].setdefault(key, []).extend(walls)
                ratios = {
                    kind: [round(a / b, 2) for a, b in zip(got[f"{kind}1"], got[f"{kind}2"], strict=True)]
                    for kind in ("fresh", "running")
                }
                print(f"round {r + 1}, {name}: 1 -> 2 workers {ratios}", flush=True)
    finally:
        subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(other)])
        shutil.rmtree(tmp, ignore_errors=True)
    for name, got in pairs.items():
        cells = []
        for kind in ("fresh", "running"):
            one, two = got[f"{kind}1"], got[f"{kind}2"]
            ratio = statistics.median(a / b for a, b in zip(one, two, strict=True))
            cells.append(
                f"{kind} cluster {statistics.median(one):.1f} -> {statistics.median(two):.1f} s, "
                f"median of {len(one)} pair ratios {ratio:.2f}x"
            )
        print(f"quick preset, {name}: " + "; ".join(cells))


if __name__ == "__main__":
    main()
