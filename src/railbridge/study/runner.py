"""Running a study on Dask: one bridge, the Dask tasks that write its regions, the run.

:func:`run_study` takes the store's lock, creates or resumes the store and runs every
system not yet done (:func:`pending`) on a Dask cluster. A task (:func:`_write_task`)
computes a fixed group of bridges, each with all its rail qualities in one run
(:func:`run_bridge`), writes each pending system's region, flushes it to disk and only
then sets its ``done`` flag; the systems of a failed task that are not done are flagged
``failed``. The last bridges of a run on several workers are split by speed
(:func:`_jobs`): their parts (:func:`_speeds_task`) run in parallel and each system is
then assembled and written by a task of its own, bit for bit what the whole run gives.
``RAILBRIDGE_FAULT_INJECT`` drives the fault tests."""

from __future__ import annotations

import collections
import itertools
import json
import logging
import os
import shutil
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import xarray as xr

from ..errors import require
from ..simulate import (
    Simulation,
    estimate_cost,
    integrate_speeds,
    peaks_dataset,
    prepare_simulation,
    simulate,
)
from ..trains import Train, get_train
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
    creating_path,
    open_store,
    store_spec,
)

__all__ = [
    "WORKER_CONFIG",
    "run_system",
    "run_bridge",
    "pending",
    "run_study",
]

#: Dask settings of the LocalCluster a study starts; for a cluster of your own, start it
#: under ``dask.config.set(WORKER_CONFIG)`` (a study does not change an external one's).
#:
#: - No statistical profiler: it samples the task thread's stack every 10 ms for a
#:   dashboard this cluster does not have (a running cluster scaled 1.78x with it and
#:   1.84x without in one noisy hour, 1.82x and 1.83x in a quiet one; medians of 6 pairs).
#: - No ``MALLOC_TRIM_THRESHOLD_=65536``, which Dask's nanny gives its workers: set, it
#:   turns off glibc's adaptive mmap threshold, so every NumPy temporary above 128 kB (the
#:   profiles' chirp-z synthesis, the bootstrap's counts) is a fresh mapping whose pages
#:   fault in on first touch. The quick preset's six bridges at 160 profiles computed in
#:   16.3 s with glibc's default and 18.0 s with it (one process; one bridge: 5 000 and
#:   140 000 page faults), and a one-worker study took 19.7 s against 21.2 s.
WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}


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
    _check_family(spec, family)
    ds = simulate_bridge(spec, family[0], list(spec.speeds), workers)
    return [_region(spec, _quality(spec, ds, q)) for q in range(len(family))]


def _check_family(spec: StudySpec, family: Sequence[System]) -> None:
    if [s.index[4] for s in family] != list(range(len(spec.qualities))) or any(
        s.index[:4] != family[0].index[:4] for s in family
    ):
        raise ValueError("run_bridge needs the systems of one bridge, one per rail quality, in order")


def _quality(spec: StudySpec, ds: xr.Dataset, q: int) -> xr.Dataset:
    """Quality q's columns of a bridge's stacked profiles (:func:`bridge_profiles`)."""
    n = spec.profiles
    return ds.isel(profile=slice(q * n, (q + 1) * n))


def simulate_bridge(spec: StudySpec, system: System, speeds: Sequence[float], workers: int = 1) -> xr.Dataset:
    """Peaks of one system's bridge at ``speeds``, with the study's model and every rail
    quality's profiles as one set of columns (:func:`bridge_profiles`)."""
    return simulate(
        system.bridge(spec.modes),
        get_train(spec.train),
        list(speeds),
        bridge_profiles(spec),
        **_simulation_options(spec),
        workers=workers,
    )


def _simulation_options(spec: StudySpec) -> dict:
    return {
        "model": spec.model,
        "steps_per_period": spec.steps_per_period,
        "approach": spec.approach,
        "free_vibration": spec.free_vibration,
        "points": spec.points,
        "integrator": spec.integrator,
    }


def _bridge_simulation(spec: StudySpec, system: System, warn: bool = True) -> Simulation:
    """What :func:`simulate_bridge` at all the study's speeds settles before integrating."""
    return prepare_simulation(
        system.bridge(spec.modes),
        get_train(spec.train),
        list(spec.speeds),
        bridge_profiles(spec),
        **_simulation_options(spec),
        warn=warn,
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


def _write_task(
    path: str, spec_json: str, indices: list[tuple[int, ...]], parts: list[tuple[dict, float]] | None = None
) -> list[tuple]:
    """Dask task: compute some systems, write each region, then flag it done.

    ``parts`` are the results of :func:`_speeds_task` for every speed of the one bridge of
    ``indices``, when its speeds were integrated as several tasks: the systems are then
    assembled from them (:func:`railbridge.simulate.peaks_dataset`), bit for bit what the
    bridge's whole run gives.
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
        if parts is None:
            results = dict(enumerate(run_bridge(spec, family, workers=1)))
            seconds = (time.perf_counter() - t0) / nq
        else:
            peaks: dict[int, list] = {}
            for part, _ in parts:
                peaks.update(part)
            ds = peaks_dataset(_bridge_simulation(spec, family[0]), peaks)
            results = {i[4]: _region(spec, _quality(spec, ds, i[4])) for i in todo}
            # The bridge's integration is shared by its qualities; each writes its own statistics.
            seconds = sum(s for _, s in parts) / nq + (time.perf_counter() - t0) / len(todo)
        _wait_for_store(path)
        for idx in todo:
            _inject_fault(idx)
            _write_region(path, spec, idx, results[idx[4]], seconds)
            written.append(idx)
    return written


def _speeds_task(spec_json: str, bridge_index: tuple[int, ...], speeds: list[int]) -> tuple[dict, float]:
    """Dask task: integrate some of one bridge's speeds (indices into ``spec.speeds``), for
    :func:`_write_task` to assemble; returns the peaks by speed index and the seconds taken."""
    t0 = time.perf_counter()
    spec = StudySpec.from_json(spec_json)
    system = next(s for s in systems(spec) if s.index == (*bridge_index, 0))
    _inject_fault(bridge_index, part=True)
    # Its warnings are the whole speed set's, issued once by the task that assembles them.
    peaks = integrate_speeds(_bridge_simulation(spec, system, warn=False), speeds, workers=1)
    return peaks, time.perf_counter() - t0


def _wait_for_store(path: str, timeout: float = 600.0) -> None:
    """Wait until the store exists: a run's first tasks start while it is being created
    (:func:`railbridge.study.store.create_store` writes it beside ``path`` and moves it
    into place whole). Gives up when neither the store nor one being created has been
    there for 5 s (its creation failed and the run stopped) or after ``timeout`` [s]."""
    store = Path(path)
    pattern = creating_path(store, "*").name
    start = missing = time.monotonic()
    while not store.is_dir():
        now = time.monotonic()
        if any(store.parent.glob(pattern)):
            missing = now
        elif now - missing > 5.0:
            raise RuntimeError(f"{path}: the study store was not created (its run stopped)")
        if now - start > timeout:
            raise TimeoutError(f"{path}: the study store did not appear within {timeout:g} s")
        time.sleep(0.05)


def _write_region(path: str, spec: StudySpec, idx: tuple[int, ...], res: xr.Dataset, seconds: float) -> None:
    """Write one system's region, flushed to disk (:class:`~.synced.SyncedStore`), then flag
    it done."""
    from .synced import SyncedStore

    region = {d: slice(i, i + 1) for d, i in zip(GRID_DIMS, idx, strict=True)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        res.to_zarr(
            SyncedStore(path),
            region={**region, "speed": slice(None), "profile": slice(None), "slope_limit": slice(None)}
            if spec.store_peaks
            else {**region, "speed": slice(None), "slope_limit": slice(None)},
            consolidated=False,
        )
        flags = xr.Dataset(
            {
                "done": (GRID_DIMS, np.ones((1,) * 5, np.int8)),
                "task_seconds": (GRID_DIMS, np.full((1,) * 5, seconds)),
            }
        )
        flags.to_zarr(path, region=region, consolidated=False)


def _inject_fault(idx: tuple[int, ...], part: bool = False) -> None:
    """Fault injection for the fault tests, driven by ``RAILBRIDGE_FAULT_INJECT``.

    ``kill-once:MARKER``: the worker process kills itself (SIGKILL) the first time it is
    about to write a system (when MARKER does not exist yet). ``oserror:i,j,k,d,q``:
    writing that system fails with ENOSPC ("No space left on device").
    ``part-error:i,j,k,d``: every part of that bridge's speeds (a split bridge, at the end
    of a run on several workers) fails. Unset in normal use.
    """
    spec = os.environ.get("RAILBRIDGE_FAULT_INJECT", "")
    if not spec:
        return
    kind, _, arg = spec.partition(":")
    if kind == "kill-once" and not part:
        marker = Path(arg)
        if not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), 9)
    elif kind == "oserror" and not part and tuple(int(x) for x in arg.split(",")) == tuple(idx):
        import errno

        raise OSError(errno.ENOSPC, "No space left on device (injected)")
    elif kind == "part-error" and part and tuple(int(x) for x in arg.split(",")) == tuple(idx):
        raise RuntimeError("a part of a bridge's speeds failed (injected)")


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

    Returns
    -------
    dict
        ``systems``, ``already_done``, ``tasks``, ``failed`` (systems not done, with
        ``errors``), ``seconds`` and ``cluster_seconds`` [s], ``workers``; ``notes``, when
        there are any, about the cluster (its workers run with Dask's
        ``MALLOC_TRIM_THRESHOLD_``: an external cluster's, or inherited from this process).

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
    import dask.config
    from dask.distributed import Client, LocalCluster, as_completed

    creating = None
    # A store being created when its run was killed; under the lock none is in flight.
    for leftover in path.parent.glob(creating_path(path, "*").name):
        shutil.rmtree(leftover, ignore_errors=True)
    if not path.exists():
        # Written while the cluster starts and the first tasks compute: it appears whole
        # (create_store), and a task waits for it before it writes (_wait_for_store).
        creator = ThreadPoolExecutor(1)
        creating = creator.submit(create_store, spec, path)
        creator.shutdown(wait=False)
    else:
        # A worker killed while writing leaves zarr's temporary ``*.partial`` file; under
        # the lock no write is in flight, so these are leftovers (zarr warns on them).
        for leftover in path.rglob("*.partial"):
            leftover.unlink(missing_ok=True)
        stored = store_spec(path)  # a StoreError if it is not a study store or is damaged
        # The description is words, not the study: a store resumes under a reworded one
        # (a study file's description of what it changes from its preset).
        a, b = json.loads(stored.to_json()), json.loads(spec.to_json())
        for d in (a, b):
            d.pop("description", None)
        if a != b:
            keys = ", ".join(f"{k} = {a[k]!r} there, {b[k]!r} here" for k in sorted(a) if a[k] != b.get(k))
            raise ValueError(
                f"{path}: the store holds a different study ('{stored.name}': {keys}); "
                "use another --store or the same study definition"
            )
    table: dict[tuple[int, ...], System] = {s.index: s for s in systems(spec)}
    todo = list(table) if creating is not None else pending(path)
    # Longest first (by the time model of estimate_cost): keeps the workers evenly loaded
    # to the end. Results do not depend on the order.
    train = get_train(spec.train)
    cost = {b: _bridge_seconds(spec, table[(*b, 0)], train) for b in {i[:4] for i in todo}}
    todo.sort(key=lambda i: (-cost[i[:4]], i))
    total = spec.n_systems
    per = spec.task_systems if task_systems is None else task_systems
    # A task is ``per`` bridges, each with all its pending rail qualities (run together).
    bridges: dict[tuple[int, ...], list[tuple[int, ...]]] = {}
    for idx in todo:
        bridges.setdefault(idx[:4], []).append(idx)
    families = list(bridges.values())
    groups = [list(itertools.chain(*families[k : k + per])) for k in range(0, len(families), per)]
    stats = {"systems": total, "already_done": total - len(todo), "tasks": 0}
    t0 = time.perf_counter()
    if groups:
        cluster = client = None
        try:
            try:
                if scheduler:
                    client = Client(scheduler)
                    if note := _malloc_note(client):
                        stats["notes"] = [note]
                else:
                    n = workers or os.cpu_count() or 1
                    if note := _inherited_malloc_note():
                        stats["notes"] = [note]
                    with dask.config.set(WORKER_CONFIG):
                        cluster = LocalCluster(
                            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
                        )
                    client = Client(cluster)
                    from .workers import PrepareWorker

                    client.register_plugin(PrepareWorker())
            except BaseException:
                if creating is not None:
                    creating.result()  # the store's own errors first
                raise
            stats["cluster_seconds"] = time.perf_counter() - t0
            spec_json = spec.to_json()
            jobs = _jobs(groups, len(client.nthreads()) or 1, spec.speeds)
            running: dict = {}
            split: dict[tuple[int, ...], dict] = {}  # a split bridge's pending systems and parts
            given_up: set[tuple[int, ...]] = set()  # split bridges with a failed part
            finished = as_completed()

            def submit_free() -> None:
                # Tasks go out only as threads free up, in the longest-first order: a task
                # waiting on a busy worker (Dask queues up to ceil(1.1 x threads) per
                # worker) would idle another until work stealing moved it. The count is
                # read each time, so workers that join a running study are used.
                # With nothing running, one task goes out even to a cluster with no
                # workers yet (an external scheduler), so the loop below has one to wait on.
                free = sum(client.nthreads().values()) - len(running)
                wanted = max(free, 1 if not running else 0)
                while jobs and wanted > 0:
                    job = jobs.popleft()
                    if job.speeds is not None and job.systems[0][:4] in given_up:
                        continue  # a part of a bridge with a failed part: not run
                    wanted -= 1
                    fut: Any  # a Dask Future of either task
                    if job.speeds is None:
                        systems_ = [list(i) for i in job.systems]
                        fut = client.submit(
                            _write_task, str(path), spec_json, systems_, job.parts, pure=False, retries=2
                        )
                    else:
                        bridge = job.systems[0][:4]
                        split.setdefault(bridge, {"systems": job.systems, "parts": {}})
                        part = (spec_json, bridge, job.speeds)
                        fut = client.submit(_speeds_task, *part, pure=False, retries=2)
                    running[fut] = job
                    finished.add(fut)
                    stats["tasks"] += 1

            submit_free()
            if creating is not None:
                # The store's own errors surface here; the tasks out are cancelled with
                # the cluster (or left to their wait's timeout on an external one).
                creating.result()
            done = total - len(todo)
            failed: list[tuple[int, ...]] = []
            for fut in finished:
                job = running.pop(fut)
                bridge = job.systems[0][:4]
                # A write ends its systems; a part of a split bridge whose other part failed
                # has nothing left to do (the bridge's systems are flagged failed already).
                settled = job.speeds is None
                try:
                    if job.speeds is None:
                        done += len(fut.result())
                    elif bridge in split:
                        fut.result()
                        parts = split[bridge]["parts"]
                        parts[job.speeds[0]] = fut
                        if len(parts) == job.of:
                            # All its speeds are in: each system is assembled and written on its
                            # own, ahead of the queue (they end the study, in parallel).
                            whole = split.pop(bridge)
                            for idx in reversed(whole["systems"]):
                                jobs.appendleft(_Job((idx,), None, list(whole["parts"].values()), 0))
                except Exception as exc:  # noqa: BLE001 - record and go on with the others
                    # A task writes its systems one by one: those it finished stay done.
                    if job.speeds is not None:
                        group = split.pop(bridge)["systems"]
                        given_up.add(bridge)
                    else:
                        group = job.systems
                    flags = open_store(path)["done"].values
                    lost = [tuple(i) for i in group if not flags[tuple(i)]]
                    done += len(group) - len(lost)
                    failed += lost
                    _mark_failed(path, lost)
                    stats.setdefault("errors", []).append(f"{type(exc).__name__}: {exc}")
                    settled = True
                if progress is not None and settled:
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


class _Job(NamedTuple):
    """One Dask task of a run: a write (:func:`_write_task`) or a part of a split bridge's
    speeds (:func:`_speeds_task`)."""

    #: the systems the task writes; for a part, its bridge's pending systems
    systems: tuple[tuple[int, ...], ...]
    #: a part's speeds (indices into ``spec.speeds``); None for a write
    speeds: list[int] | None
    #: a split bridge's write: the futures of all its parts
    parts: list | None
    #: a part: the number of parts of its bridge
    of: int


def _jobs(
    groups: list[list[tuple[int, ...]]], n_run: int, speeds: Sequence[float]
) -> collections.deque[_Job]:
    """A run's tasks in the order they go out.

    Each group of bridges (longest first) is one write task, except the last ``n_run``
    groups, which end the study with fewer tasks than threads: each of their bridges is
    split into ``n_run`` parts by speed, integrated in parallel, and its systems written
    when all its parts are in. A part holds every ``n_run``-th speed in speed order, so the
    parts of a bridge cost about the same.
    """
    jobs: collections.deque[_Job] = collections.deque()
    parts = min(n_run, len(speeds))
    by_speed = sorted(range(len(speeds)), key=lambda k: speeds[k])
    for k, group in enumerate(groups):
        if parts < 2 or k < len(groups) - n_run:
            jobs.append(_Job(tuple(group), None, None, 0))
            continue
        for bridge in dict.fromkeys(i[:4] for i in group):
            members = tuple(i for i in group if i[:4] == bridge)
            for j in range(parts):
                jobs.append(_Job(members, sorted(by_speed[j::parts]), None, parts))
    return jobs


def _bridge_seconds(spec: StudySpec, system: System, train: Train) -> float:
    """Estimated seconds of one bridge's run (:func:`railbridge.simulate.estimate_cost`) with
    the study's train: the order of a run's tasks."""
    return estimate_cost(
        system.bridge(spec.modes),
        train,
        spec.speeds,
        spec.profiles * len(spec.qualities),
        harmonics=spec.harmonics,
        shortest_wavelength=spec.wavelengths[0],
        steps_per_period=spec.steps_per_period,
        integrator=spec.integrator,
        model=spec.model,
        approach=spec.approach,
        free_vibration=spec.free_vibration,
        workers=1,
    )["seconds"]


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
    """Set up a worker of the LocalCluster a study starts (run in each worker as it starts,
    one the nanny restarts included, by :class:`railbridge.study.workers.PrepareWorker`).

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


#: What the variable cost, measured (see :data:`WORKER_CONFIG`), for the notes about it.
_MALLOC_COST = "which made a study's bridges 7-10 % slower here"


def _malloc_trim_setting() -> str | None:
    """A worker's ``MALLOC_TRIM_THRESHOLD_`` (run on each worker of an external cluster)."""
    return os.environ.get("MALLOC_TRIM_THRESHOLD_")


def _malloc_note(client) -> str | None:
    """A note when an external cluster's workers run with ``MALLOC_TRIM_THRESHOLD_`` (see
    :data:`WORKER_CONFIG`). A worker that cannot answer (railbridge missing there) fails
    its tasks with their own error; here it is skipped."""
    answers = client.run(_malloc_trim_setting, on_error="ignore").values()
    trims = sorted({v for v in answers if isinstance(v, str)})
    if not trims:
        return None
    return (
        f"the cluster's workers run with MALLOC_TRIM_THRESHOLD_={', '.join(trims)} (Dask's nanny "
        f"sets 65536), {_MALLOC_COST}; the README's Execution section gives the Dask setting "
        "that leaves glibc's default"
    )


def _inherited_malloc_note() -> str | None:
    """A note when this process's environment holds ``MALLOC_TRIM_THRESHOLD_``, which the
    workers of the study's own LocalCluster inherit whatever :data:`WORKER_CONFIG` says:
    Dask's nanny writes it into its parent's environment, so any LocalCluster started
    earlier in this process with Dask's defaults leaves it there. It may also be the user's
    own, so it is reported, not removed."""
    trim = _malloc_trim_setting()
    if trim is None:
        return None
    return (
        f"this process's environment has MALLOC_TRIM_THRESHOLD_={trim}, which the study's "
        "workers inherit (a Dask cluster started earlier in this process with Dask's defaults "
        f"leaves it there), {_MALLOC_COST}. Unset it before the study (in Python, "
        "os.environ.pop) for glibc's default"
    )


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
