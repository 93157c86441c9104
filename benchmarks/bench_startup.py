"""Start-up of the command: wall time of quick ``railbridge`` commands, end to end.

Each command runs through the installed entry point in a fresh process, as a user runs it
(``--repeats`` times, median printed with the range), so the figure is mostly the imports a
command pays before and after its own small piece of work. ``study status`` and
``study verify`` read a ``quick`` study store that has been created but not run (made
here, in a temporary folder). With ``--compare REV``, the same commands run from a git
worktree of that revision too, interleaved with this checkout's, for a same-hour ratio.

Usage: python benchmarks/bench_startup.py [--repeats N] [--compare REV]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from railbridge.study import create_store, preset

ROOT = Path(__file__).resolve().parents[1]


def commands(store: Path) -> list[list[str]]:
    return [
        ["--help"],
        ["version"],
        ["trains"],
        ["eurocode", "--span", "30", "--frequency", "3.15"],
        ["check", str(ROOT / "examples" / "case_study_1000.toml")],
        ["study", "status", str(store)],
        ["study", "verify", str(store)],
    ]


def imported_from(src: Path) -> Path:
    """Where a fresh interpreter with ``src`` first on its path imports the package from."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    code = "import railbridge; print(railbridge.__file__)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return Path(out.stdout.strip()).parent.parent


def wall(src: Path, args: list[str]) -> float:
    """One command in a fresh interpreter that imports the package from ``src``; seconds."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    code = "import sys; from railbridge.cli import main; sys.argv[0] = 'railbridge'; main()"
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"railbridge {' '.join(args)} failed: {res.stderr.strip()[-300:]}")
    return seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--compare", help="a git revision to time in the same runs, interleaved")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    try:
        store = tmp / "quick.zarr"
        create_store(preset("quick"), store)
        trees = {"this checkout": ROOT / "src"}
        if args.compare:
            other = tmp / "other"
            add = ["worktree", "add", "-q", "--detach", str(other), args.compare]
            subprocess.run(["git", "-C", str(ROOT), *add], check=True)
            trees[args.compare] = other / "src"
        for src in trees.values():
            if imported_from(src) != src:
                raise SystemExit(f"{src}: the package is imported from {imported_from(src)} instead")
        try:
            for cmd in commands(store):
                times: dict[str, list[float]] = {name: [] for name in trees}
                for src in trees.values():
                    wall(src, cmd)  # untimed: the files are in the page cache
                for _ in range(args.repeats):
                    for name, src in trees.items():
                        times[name].append(wall(src, cmd))
                cells = [
                    f"{k}: {statistics.median(t):.2f} s ({min(t):.2f}-{max(t):.2f})" for k, t in times.items()
                ]
                if args.compare:
                    mine, theirs = (statistics.median(t) for t in times.values())
                    cells.append(f"ratio {theirs / mine:.2f}x")
                label = " ".join(cmd[:2]) if cmd[0] == "study" else cmd[0]
                print(f"railbridge {label:14s} " + "; ".join(cells))
        finally:
            if args.compare:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(other)])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
