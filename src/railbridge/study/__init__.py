"""Parametric studies: the bridge grid, Dask execution and a resumable Zarr store.

A study is a grid of bridge-train systems (span x frequency x mass x damping x
rail quality), each run over the same speeds with the same profiles. One store
holds everything, with dimensions (span, frequency, mass, damping, quality,
speed[, profile]); ``frequency`` and ``mass`` are indices whose values depend
on the span (``frequency_value(span, frequency)`` [Hz], ``mass_value`` [kg]).

Execution is a Dask distributed cluster (a LocalCluster by default). A task is
a fixed group of systems; it computes them and writes its own region of the
store, then sets the systems' ``done`` flags. A region is marked done only
after its data are written, so a killed run leaves at worst regions without a
flag, which a resumed run recomputes. A chunk lost from disk reads back as its
fill value (NaN, or INT_FILL for the integer sample sizes), which ``verify_store``
reports; ``check_store`` refuses, in one line, anything that is not an intact study
store of this format. Each profile's random stream depends on (study seed, quality,
profile index) only: results do not depend on worker count, task order or task size,
and every system sees the same profiles (common random numbers).

Modules:

- :mod:`~railbridge.study.spec`: the study definition and its grid of systems;
- :mod:`~railbridge.study.presets`: the built-in presets;
- :mod:`~railbridge.study.store`: the Zarr schema, creating, opening and checking a store;
- :mod:`~railbridge.study.locks`: the store's lock file and its heartbeat;
- :mod:`~railbridge.study.runner`: running systems and whole studies on Dask;
- :mod:`~railbridge.study.verify`: checking the results and the progress of a store;
- :mod:`~railbridge.study.planning`: step counts and wall-time projections.

Every name is also importable from ``railbridge.study`` itself. A test that replaces a
name a function looks up (``simulate``, ``analyse``, ...) must patch the module that
holds the function (e.g. ``railbridge.study.runner``), not this package.
"""

# The names of __all__, and (``X as X``, an explicit re-export) those the CLI, the
# configuration, the outputs, the tests and the benchmarks import from ``railbridge.study``.
from .locks import HEARTBEAT_SECONDS as HEARTBEAT_SECONDS
from .locks import STALE_LOCK_SECONDS as STALE_LOCK_SECONDS
from .locks import StoreLockedError
from .locks import _lock_path as _lock_path
from .locks import acquire_lock as acquire_lock
from .locks import held_lock as held_lock
from .planning import format_seconds as format_seconds
from .planning import plan
from .planning import system_steps as system_steps
from .presets import PRESETS, preset
from .runner import WORKER_CONFIG, run_study, run_system
from .runner import _write_task as _write_task
from .runner import pending as pending
from .spec import MIN_PROFILES, StudySpec, System, systems
from .spec import damping_value as damping_value
from .spec import frequency_values as frequency_values
from .spec import mass_values as mass_values
from .store import _PEAK_VARS as _PEAK_VARS
from .store import _REQ_VARS as _REQ_VARS
from .store import _SPEED_VARS as _SPEED_VARS
from .store import GRID_DIMS as GRID_DIMS
from .store import INT_FILL, NOT_ESTIMABLE, STORE_FORMAT, StoreError, check_store, create_store
from .store import WARNING_CHARS as WARNING_CHARS
from .store import open_store as open_store
from .store import store_spec as store_spec
from .verify import study_status, verify_store

__all__ = [
    "StudySpec",
    "System",
    "PRESETS",
    "preset",
    "systems",
    "create_store",
    "run_system",
    "run_study",
    "WORKER_CONFIG",
    "study_status",
    "plan",
    "STORE_FORMAT",
    "MIN_PROFILES",
    "INT_FILL",
    "NOT_ESTIMABLE",
    "StoreError",
    "StoreLockedError",
    "check_store",
    "verify_store",
]
