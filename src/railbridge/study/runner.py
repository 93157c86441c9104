"""Running a study on Dask: one bridge, the Dask task that writes its regions, the run.

:func:`run_study` takes the store's lock, creates or resumes the store and runs every
system not yet done (:func:`pending`) on a Dask cluster. A task (:func:`_write_task`)
computes a fixed group of bridges, each with all its rail qualities in one run
(:func:`run_bridge`), writes each pending system's region, flushes it to disk and only
then sets its ``done`` flag; the systems of a failed task that are not done are flagged
``failed``. ``RAILBRIDGE_FAULT_INJECT`` drives the fault tests.
"""

from __future__ import annotations

import collections
import itertools
import json
import logging
import os
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import xarray as xr

from ..errors import require
from ..simulate import simulate
from ..trains import get_train
from .locks import held_lock
from .spec import StudySpec, System, _count, bridge_profiles, systems
from .store import (
    _PEAK_VARS,
    _REQ_VARS,
    _SPEED_VARS,
    GRID_DIMS,
    NOT_ESTIMABLE,
    WARNING_CHARS,
    create_store,
    open_store,
    store_spec,
)

__all__ = [
    "run_system",
    "run_bridge",
    "pending",
    "run_study",
]


def run_system(spec: StudySpec, system: System, workers: int = 1) -> xr.Dataset:
    """Simulate one system and reduce it to the store's variables (one region).

    The system's bridge is simulated with every rail quality of the study
    (:func:`run_bridge`), as a study run does, so the result is the one the store holds,
    bit for bit (:func:`railbridge.simulate.simulate` uses one BLAS thread whatever the
    caller's; tested in a process with two).
    """
    family = [s for s in systems(spec) if s.index[:4] == system.index[:4]]
    return run_bridge(spec, family, workers)[system.index[4]]


def run_bridge(spec: StudySpec, family: Sequence[System], workers: int = 1) -> list[xr.Dataset]:
    """Simulate one bridge with all rail qualities in one run; one region per quality.

    ``family`` are the systems of one (span, frequency, mass, damping), in quality order.
    Their profiles (:func:`bridge_profiles`) are one set of columns, so the time-stepping
    work that does not depend on the profile (the bridge, the vehicles' condensation,
    the smooth-rail reference) is done once for all qualities: with the paper's 20-150
    profiles that work is most of a run's cost.
    """
    if [s.index[4] for s in family] != list(range(len(spec.qualities))) or any(
        s.index[:4] != family[0].index[:4] for s in family
    ):
        raise ValueError("run_bridge needs the systems of one bridge, one per rail quality, in order")
    n = spec.profiles
    ds = simulate_bridge(spec, family[0], list(spec.speeds), workers)
    return [_region(spec, ds.isel(profile=slice(q * n, (q + 1) * n))) for q in range(len(family))]


def simulate_bridge(spec: StudySpec, system: System, speeds: Sequence[float], workers: int = 1) -> xr.Dataset:
    """Peaks of one system's bridge at ``speeds``, with the study's model and every rail
    quality's profiles as one set of columns (:func:`bridge_profiles`)."""
    return simulate(
        system.bridge(spec.modes),
        get_train(spec.train),
        list(speeds),
        bridge_profiles(spec),
        model=spec.model,
        steps_per_period=spec.steps_per_period,
        approach=spec.approach,
        free_vibration=spec.free_vibration,
        points=spec.points,
        workers=workers,
        integrator=spec.integrator,
    )


def _region(spec: StudySpec, ds: xr.Dataset) -> xr.Dataset:
    """One quality's simulated peaks reduced to the store's variables."""
    # Imported by the worker that needs it: the process that only runs the study (or reads
    # its status) does not import scipy.
    from ..statistics import analyse

    ds = ds.assign_coords(profile=np.arange(ds.sizes["profile"]))
    stats = analyse(ds, pf=spec.pf, resamples=spec.resamples, seed=spec.seed)
    out = {}
    for name in _SPEED_VARS:
        out[name] = ds[name] if name == "time_step" else stats[name]
    for name in _REQ_VARS:
        # NaN (not estimable) cast to int64 would be an arbitrary negative number.
        req = stats[name]
        out[name] = req.fillna(NOT_ESTIMABLE).astype(np.int64)
    if spec.store_peaks:
        for name in _PEAK_VARS:
            out[name] = ds[name]
    note = ds.attrs.get("warnings", "[]")
    note = note if len(note) <= WARNING_CHARS else note[: WARNING_CHARS - 5] + '..."]'
    out["warnings"] = xr.DataArray(np.array(note, dtype=f"<U{WARNING_CHARS}"))
    res = xr.Dataset(out).drop_vars(
        [c for c in ("profile", "speed", "slope_limit") if c in xr.Dataset(out).coords]
    )
    return res.expand_dims({d: 1 for d in GRID_DIMS})


def _write_task(path: str, spec_json: str, indices: list[tuple[int, ...]], threads: int = 1) -> list[tuple]:
    """Dask task: compute some systems, write each region, then flag it done.

    ``threads`` runs a system's speeds in that many threads (the last tasks use every
    core, so a lone final task does not leave the other cores idle); results do not
    depend on it.
    """
    spec = StudySpec.from_json(spec_json)
    table: dict[tuple[int, ...], System] = {s.index: s for s in systems(spec)}
    nq = len(spec.qualities)
    written = []
    # Whole bridges (all qualities) are simulated, so a system's numbers never depend on
    # which of its bridge's qualities were still pending; only the pending are written.
    for bridge_index in dict.fromkeys(tuple(idx[:4]) for idx in indices):
        t0 = time.perf_counter()
        todo = [tuple(i) for i in indices if tuple(i[:4]) == bridge_index]
        family = [table[(*bridge_index, q)] for q in range(nq)]
        results = run_bridge(spec, family, workers=threads)
        seconds = (time.perf_counter() - t0) / nq
        for idx in todo:
            _inject_fault(idx)
            _write_region(path, spec, idx, results[idx[4]], seconds)
            written.append(idx)
    return written


def _write_region(path: str, spec: StudySpec, idx: tuple[int, ...], res: xr.Dataset, seconds: float) -> None:
    """Write one system's region, flush it to disk, then flag it done."""
    region = {d: slice(i, i + 1) for d, i in zip(GRID_DIMS, idx, strict=True)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        res.to_zarr(
            path,
            region={**region, "speed": slice(None), "profile": slice(None), "slope_limit": slice(None)}
            if spec.store_peaks
            else {**region, "speed": slice(None), "slope_limit": slice(None)},
            consolidated=False,
        )
        _fsync_tree(Path(path))
        flags = xr.Dataset(
            {
                "done": (GRID_DIMS, np.ones((1,) * 5, np.int8)),
                "task_seconds": (GRID_DIMS, np.full((1,) * 5, seconds)),
            }
        )
        flags.to_zarr(path, region=region, consolidated=False)


def _inject_fault(idx: tuple[int, ...]) -> None:
    """Fault injection for the fault tests, driven by ``RAILBRIDGE_FAULT_INJECT``.

    ``kill-once:MARKER``: the worker process kills itself (SIGKILL) the first time
    (when MARKER does not exist yet). ``oserror:i,j,k,d,q``: writing that system
    fails with ENOSPC ("No space left on device"). Unset in normal use.
    """
    spec = os.environ.get("RAILBRIDGE_FAULT_INJECT", "")
    if not spec:
        return
    kind, _, arg = spec.partition(":")
    if kind == "kill-once":
        marker = Path(arg)
        if not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), 9)
    elif kind == "oserror" and tuple(int(x) for x in arg.split(",")) == tuple(idx):
        import errno

        raise OSError(errno.ENOSPC, "No space left on device (injected)")


def _fsync_tree(path: Path) -> None:
    """Flush the store's files to disk so a done flag never precedes its data."""
    if os.name != "posix":
        return
    try:
        fd = os.open(path, os.O_RDONLY)
        os.fsync(fd)
        os.close(fd)
    except OSError:
        pass
    os.sync()


def pending(path: str | Path) -> list[tuple[int, ...]]:
    """Grid indices of the systems not yet done."""
    done = open_store(path)["done"].values
    return [tuple(int(i) for i in idx) for idx in np.argwhere(done == 0)]


def run_study(
    spec: StudySpec,
    path: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    task_systems: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Create or resume a study store and run every system not yet done.

    Parameters
    ----------
    spec : StudySpec
    path : str or Path
        The Zarr store. An existing store must hold the same study definition; missing
        parent folders are made.
    workers : int, optional
        LocalCluster worker processes (default: all cores), one thread each.
    scheduler : str, optional
        Address of an existing Dask scheduler instead of a LocalCluster.
    task_systems : int, optional
        Systems per task, an integer >= 1 (default ``spec.task_systems``).
    progress : callable, optional
        ``progress(done, total)`` after every finished task.

    Raises
    ------
    ValueError
        Before any work: ``task_systems`` or ``workers`` not an integer >= 1, fewer than
        :data:`MIN_PROFILES` profiles (an InputError); an existing ``path`` that is not a
        study store of this format or is damaged (a :class:`StoreError`), or that holds
        a different study.
    StoreLockedError
        Another live run holds the store's lock.
    """

    # Bad arguments are refused before the lock, the store or a cluster is touched.
    if not isinstance(spec, StudySpec):
        raise TypeError(f"run_study needs a StudySpec, got {type(spec).__name__}")
    spec.__post_init__()  # again: cheap, and a frozen dataclass can still be bypassed
    if task_systems is not None:
        task_systems = _count(task_systems, "task_systems", 1, " (systems per Dask task)")
    if workers is not None:
        workers = _count(workers, "workers", 1)
    path = Path(path)
    # As every other output: a store in a folder not made yet makes it (the lock file
    # beside the store needs it first).
    path.parent.mkdir(parents=True, exist_ok=True)
    with held_lock(path):
        return _run_locked(spec, path, workers, scheduler, task_systems, progress)


def _run_locked(spec, path, workers, scheduler, task_systems, progress) -> dict:
    require("dask.distributed", "study", "running a study")
    from dask.distributed import Client, LocalCluster, as_completed

    creating = None
    if not path.exists():
        # Written while the cluster starts (the two are independent); no task is
        # submitted before it is done.
        creator = ThreadPoolExecutor(1)
        creating = creator.submit(create_store, spec, path)
        creator.shutdown(wait=False)
    else:
        # A worker killed while writing leaves zarr's temporary ``*.partial`` file; under
        # the lock no write is in flight, so these are leftovers (zarr warns on them).
        for leftover in path.rglob("*.partial"):
            leftover.unlink(missing_ok=True)
        stored = store_spec(path)  # a StoreError if it is not a study store or is damaged
        if stored.to_json() != spec.to_json():
            a, b = json.loads(stored.to_json()), json.loads(spec.to_json())
            keys = ", ".join(f"{k} = {a[k]!r} there, {b[k]!r} here" for k in sorted(a) if a[k] != b.get(k))
            raise ValueError(
                f"{path}: the store holds a different study ('{stored.name}': {keys}); "
                "use another --store or the same study definition"
            )
    table: dict[tuple[int, ...], System] = {s.index: s for s in systems(spec)}
    todo = list(table) if creating is not None else pending(path)
    # Longest first (cost ~ steps ~ first frequency x mode count^2): keeps the workers
    # evenly loaded to the end. Results do not depend on the order.
    todo.sort(key=lambda i: (-table[i].frequency, i))
    total = spec.n_systems
    per = spec.task_systems if task_systems is None else task_systems
    # A task is ``per`` bridges, each with all its pending rail qualities (run together).
    bridges: dict[tuple[int, ...], list[tuple[int, ...]]] = {}
    for idx in todo:
        bridges.setdefault(idx[:4], []).append(idx)
    families = list(bridges.values())
    groups = [list(itertools.chain(*families[k : k + per])) for k in range(0, len(families), per)]
    stats = {"systems": total, "already_done": total - len(todo), "tasks": len(groups)}
    t0 = time.perf_counter()
    if groups:
        cluster = client = None
        try:
            try:
                if scheduler:
                    client = Client(scheduler)
                else:
                    n = workers or os.cpu_count() or 1
                    cluster = LocalCluster(
                        n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
                    )
                    client = Client(cluster)
                    client.run(_prepare_worker)
            finally:
                if creating is not None:
                    creating.result()  # the store's own errors surface here
            stats["cluster_seconds"] = time.perf_counter() - t0
            spec_json = spec.to_json()
            n_run = len(client.nthreads()) or 1
            queue = collections.deque(enumerate(groups))
            running: dict = {}
            finished = as_completed()

            def submit_free() -> None:
                # Tasks go out only as threads free up, in the longest-first order: a task
                # waiting on a busy worker (Dask queues up to ceil(1.1 x threads) per
                # worker) would idle another until work stealing moved it. The count is
                # read each time, so workers that join a running study are used.
                # With nothing running, one task goes out even to a cluster with no
                # workers yet (an external scheduler), so the loop below has one to wait on.
                free = sum(client.nthreads().values()) - len(running)
                for _ in range(min(max(free, 1 if not running else 0), len(queue))):
                    k, g = queue.popleft()
                    # The last n_run tasks end the study, alone: let each use n_run threads.
                    threads = n_run if k >= len(groups) - n_run else 1
                    args = (str(path), spec_json, [list(i) for i in g], threads)
                    fut = client.submit(_write_task, *args, pure=False, retries=2)
                    running[fut] = g
                    finished.add(fut)

            submit_free()
            done = total - len(todo)
            failed: list[tuple[int, ...]] = []
            for fut in finished:
                group = running.pop(fut)
                try:
                    done += len(fut.result())
                except Exception as exc:  # noqa: BLE001 - record and go on with the others
                    # A task writes its systems one by one: those it finished stay done.
                    flags = open_store(path)["done"].values
                    lost = [tuple(i) for i in group if not flags[tuple(i)]]
                    done += len(group) - len(lost)
                    failed += lost
                    _mark_failed(path, lost)
                    stats.setdefault("errors", []).append(f"{type(exc).__name__}: {exc}")
                if progress is not None:
                    progress(done, total)
                submit_free()
            stats["failed"] = len(failed)
        finally:
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
    if creating is not None:
        creating.result()
    stats["seconds"] = time.perf_counter() - t0
    stats["workers"] = (workers or os.cpu_count() or 1) if not scheduler else None
    _mark_complete(path)
    return stats


class _HeartbeatAtCloseFilter(logging.Filter):
    """Drops a worker's "Failed to communicate with scheduler during heartbeat" error.

    When a LocalCluster closes, a worker's heartbeat can meet the connection the scheduler
    has just closed (a race in Dask, dask/distributed#7105): a traceback printed after a
    finished run (seen in 2 of 30 runs here). The study's own scheduler lives in the process
    that runs the study, so a worker cannot lose it while that process runs.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("Failed to communicate with scheduler during heartbeat")


def _prepare_worker() -> None:
    """Set up a worker of the LocalCluster a study starts (run in each worker).

    Closing the cluster waited ~0.5 s for each worker's exit, in the interpreter's garbage
    collections at shutdown (measured): these workers have flushed all they wrote by then,
    so the collections are skipped (``gc.freeze`` at exit). The heartbeat error of Dask's
    close race is not printed (:class:`_HeartbeatAtCloseFilter`). And the modules a task
    needs are imported before the first task.
    """
    import atexit
    import gc
    import importlib

    atexit.register(gc.freeze)
    logging.getLogger("distributed.worker").addFilter(_HeartbeatAtCloseFilter())
    # What a task imports where it is used (the kernel, the statistics), imported here: the
    # first task's recorded seconds (the ETA's) are then its own work, as the others'.
    for module in ("railbridge.kernel", "railbridge.statistics"):
        importlib.import_module(module)


def _mark_failed(path: Path, indices) -> None:
    for idx in indices:
        region = {d: slice(i, i + 1) for d, i in zip(GRID_DIMS, idx, strict=True)}
        flags = xr.Dataset({"failed": (GRID_DIMS, np.ones((1,) * 5, np.int8))})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            flags.to_zarr(path, region=region, consolidated=False)


def _mark_complete(path: Path) -> None:
    import zarr

    ds = open_store(path)
    complete = int(ds["done"].values.all())
    root = zarr.open_group(str(path), mode="r+")
    root.attrs["complete"] = complete
    if complete:
        # A finished store is not written again: consolidated metadata let a plain
        # ``xr.open_zarr(store)`` open it in one read and without a warning.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # zarr v3's note on the v2 format
            zarr.consolidate_metadata(str(path))
