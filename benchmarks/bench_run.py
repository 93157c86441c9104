"""End to end: the default ``railbridge run`` (the paper's case study) as a user runs it.

Prints
* the wall time of ``railbridge run -o DIR`` in a fresh process (median of --repeats), which
  includes start-up, the simulation, statistics, bootstrap, fits, figures and writing;
* the first run after a fresh install: the same command with an empty numba cache (the
  kernel is compiled once and cached on disk);
* the cold start of the command itself (``railbridge --version``);
* where the time of one run goes, from the same pipeline called in-process.

Usage: python benchmarks/bench_run.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path


def timed(cmd: list[str], env: dict | None = None) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env=env)
    return time.perf_counter() - t0


def breakdown(outdir: Path) -> dict[str, float]:
    from railbridge.config import build_run, load_config
    from railbridge.outputs import write_run
    from railbridge.simulate import simulate

    t = {}
    t0 = time.perf_counter()
    cfg = load_config(None)
    bridge, train, profiles, speeds, kwargs = build_run(cfg)
    t["configuration and profiles"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ds = simulate(bridge, train, speeds, profiles, **kwargs)
    t["simulation"] = time.perf_counter() - t0
    st, an = cfg.statistics, cfg.analysis
    t0 = time.perf_counter()
    write_run(
        ds,
        cfg.resolved(),
        outdir,
        pf=st.pf,
        resamples=st.resamples,
        acceleration_limit=st.acceleration_limit,
        significance=st.significance,
        seed=an.seed,
    )
    t["statistics, bootstrap, fits, figures, writing"] = time.perf_counter() - t0
    return t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    exe = shutil.which("railbridge") or "railbridge"
    work = Path(tempfile.mkdtemp())
    try:
        print(
            f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"python {platform.python_version()}"
        )
        cache = work / "numba-cache"
        first = timed(
            [exe, "run", "-o", str(work / "first")], env={**os.environ, "NUMBA_CACHE_DIR": str(cache)}
        )
        print(f"first run with an empty numba cache (compiles the kernel): {first:.1f} s")
        runs = [timed([exe, "run", "-o", str(work / f"r{k}")]) for k in range(args.repeats)]
        print(
            f"railbridge run (case study, 150 profiles x 81 speeds), end to end: "
            f"{', '.join(f'{r:.1f}' for r in runs)} s; median {statistics.median(runs):.1f} s"
        )
        cold = [timed([exe, "version"]) for _ in range(3)]
        print(f"cold start (railbridge version): median {statistics.median(cold):.2f} s")
        parts = breakdown(work / "inproc")
        print("in-process breakdown: " + "; ".join(f"{k} {v:.1f} s" for k, v in parts.items()))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
