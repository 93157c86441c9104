"""Study store reliability: fill values, verify of every variable, tampered stores, bad inputs.

One small study (2 systems, 1 speed, the minimum profile count) is run once on a real
LocalCluster; every test tampers with its own copy on disk.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr
from typer.testing import CliRunner

from railbridge import statistics, study
from railbridge.cli import app
from railbridge.config import load_study
from railbridge.study import (
    INT_FILL,
    MIN_PROFILES,
    NOT_ESTIMABLE,
    STORE_FORMAT,
    StoreError,
    StudySpec,
    check_store,
    create_store,
    run_study,
    store_spec,
    study_status,
    verify_store,
)

SPEC = StudySpec(
    name="reliability",
    spans=(20.0,),
    n_frequencies=1,
    n_masses=1,
    damping=("steel",),
    qualities=(0.5, 1.0),
    speeds=(60.0,),
    profiles=MIN_PROFILES,
    harmonics=50,
    resamples=50,
    task_systems=2,
)
#: The second system's chunk key of a per-system variable (grid dims only).
SYS1 = "0.0.0.0.1"
GRID_VARS = [*study._SPEED_VARS, *study._REQ_VARS, *study._PEAK_VARS, "warnings", "task_seconds"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("finished") / "s.zarr"
    stats = run_study(SPEC, path, workers=1)
    assert stats["failed"] == 0
    return path


@pytest.fixture
def store(finished, tmp_path) -> Path:
    """A private copy of the finished store."""
    path = tmp_path / "s.zarr"
    shutil.copytree(finished, path)
    return path


def _chunk(path: Path, name: str, system: str = SYS1) -> Path:
    """The chunk file of one system of a variable (extra dimensions are one chunk)."""
    extra = len(xr.open_zarr(path, consolidated=False)[name].dims) - 5
    return path / name / ".".join([system, *["0"] * extra])


def _set_attrs(path: Path, **changes) -> None:
    attrs = json.loads((path / ".zattrs").read_text())
    for key, value in changes.items():
        if value is None:
            attrs.pop(key, None)
        else:
            attrs[key] = value
    (path / ".zattrs").write_text(json.dumps(attrs))


def _study_attr(path: Path, **changes) -> str:
    data = json.loads(json.loads((path / ".zattrs").read_text())["study"])
    return json.dumps({**data, **changes})


# --------------------------------------------------------------------------------------
# 1. Fill values and verify


def test_finished_store_verifies_clean(finished):
    res = verify_store(finished)
    assert res == {"checked": 2, "total": 2, "problems": []}
    assert study_status(finished)["complete"]
    req = check_store(finished, load=True)["required_profiles_mean_acceleration"].values
    assert req.dtype.kind == "i" and (req > 0).all()  # MIN_PROFILES is enough for the fit


def test_fill_values_are_in_the_zarr_metadata(tmp_path):
    path = tmp_path / "new.zarr"
    create_store(SPEC, path)
    for name in study._REQ_VARS:
        assert json.loads((path / name / ".zarray").read_text())["fill_value"] == INT_FILL
    for name in [*study._SPEED_VARS, *study._PEAK_VARS, "task_seconds"]:
        assert json.loads((path / name / ".zarray").read_text())["fill_value"] == "NaN", name
    # Nothing is written yet: every result reads back as its fill value, the flags as 0.
    ds = check_store(path, load=True)
    assert (ds["required_profiles_std_deflection"].values == INT_FILL).all()
    assert ds["required_profiles_std_deflection"].dtype == np.int64
    assert np.isnan(ds["chi_sls_acceleration"].values).all()
    assert np.isnan(ds["peak_acceleration"].values).all()
    assert (ds["done"].values == 0).all() and (ds["failed"].values == 0).all()


@pytest.mark.parametrize("name", GRID_VARS)
def test_verify_names_every_variable_with_a_lost_chunk(store, name):
    _chunk(store, name).unlink()
    problems = verify_store(store)["problems"]
    assert len(problems) == 1, problems
    assert problems[0].startswith("system (0, 0, 0, 0, 1) (span 20 m")
    assert f": {name} " in problems[0]


def test_lost_integer_chunk_reads_as_fill_value(store):
    _chunk(store, "required_profiles_mean_acceleration").unlink()
    values = study.open_store(store)["required_profiles_mean_acceleration"].values
    assert (values[0, 0, 0, 0, 1] == INT_FILL).all() and (values[0, 0, 0, 0, 0] >= 0).all()
    (problem,) = verify_store(store)["problems"]
    assert "missing" in problem and f"fill value {INT_FILL}" in problem


def test_not_estimable_is_data_but_other_negatives_are_not(store):
    arr = zarr.open_group(str(store), mode="r+")["required_profiles_std_acceleration"]
    arr[0, 0, 0, 0, 0, 0, 0] = NOT_ESTIMABLE
    assert verify_store(store)["problems"] == []
    arr[0, 0, 0, 0, 0, 0, 1] = -7
    (problem,) = verify_store(store)["problems"]
    assert "system (0, 0, 0, 0, 0)" in problem and "1 negative values" in problem


def test_run_system_stores_nan_sample_sizes_as_not_estimable(monkeypatch):
    from railbridge import statistics  # run_system imports analyse from there when it runs

    real = statistics.analyse

    def nan_fit(*args, **kwargs):
        out = real(*args, **kwargs)
        for name in study._REQ_VARS:
            out[name] = out[name].astype(float) * np.nan
        return out

    monkeypatch.setattr(statistics, "analyse", nan_fit)
    res = study.run_system(SPEC, study.systems(SPEC)[0])
    for name in study._REQ_VARS:
        assert res[name].dtype == np.int64 and (res[name].values == NOT_ESTIMABLE).all()


def test_damaged_chunk_is_a_problem_and_check_store_load_names_it(store):
    chunk = _chunk(store, "peak_acceleration", "0.0.0.0.0")
    chunk.write_bytes(np.random.default_rng(7).bytes(chunk.stat().st_size))
    (problem,) = verify_store(store)["problems"]
    assert problem.startswith("system (0, 0, 0, 0, 0)")
    assert "peak_acceleration cannot be read" in problem
    with pytest.raises(StoreError, match=r"variable 'peak_acceleration' cannot be read"):
        check_store(store, load=True)
    check_store(store)  # structure intact: the lazy open works


def test_lost_done_flag_means_not_done_and_resume_recomputes(store, finished):
    (store / "done" / SYS1).unlink()
    st = study_status(store)
    assert st["done"] == 1 and st["remaining"] == 1 and not st["complete"]
    assert verify_store(store)["checked"] == 1
    stats = run_study(SPEC, store, workers=1)
    assert stats["already_done"] == 1 and stats["failed"] == 0
    a, b = study.open_store(store).load(), study.open_store(finished).load()
    for name in GRID_VARS:
        if name != "task_seconds":
            np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    assert verify_store(store)["problems"] == []


def test_resume_removes_the_partial_files_of_a_killed_write(store, finished):
    # A SIGKILL during a write leaves zarr's temporary file; zarr warns on it when the
    # store is listed. A resumed run deletes such leftovers (it holds the lock).
    (store / ".zgroup.deadbeef.partial").write_text("{")
    (store / "done" / f"{SYS1}.cafe.partial").write_bytes(b"\0")
    stats = run_study(SPEC, store, workers=1)
    assert stats["already_done"] == SPEC.n_systems
    assert not list(store.rglob("*.partial"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert study_status(store)["complete"]
    assert verify_store(store)["problems"] == []


# --------------------------------------------------------------------------------------
# 2. Tampered stores and paths that are no study store


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _results_zarr(path: Path) -> None:
    """Replace ``path`` by a results.zarr as ``railbridge run`` writes it (``to_zarr(mode="w")``)."""
    from railbridge.bridge import Bridge
    from railbridge.irregularity import german_spectrum, harmonic_profiles
    from railbridge.simulate import RailbridgeWarning, simulate
    from railbridge.trains import get_train

    prof = harmonic_profiles(german_spectrum(0.5), 2, 50, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RailbridgeWarning)  # 2 modes: small and fast on purpose
        ds = simulate(Bridge(20.0, 4e5, 5.0, 0.02, 2), get_train("railjet"), [60.0], prof)
    shutil.rmtree(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # zarr v3 consolidated-metadata note
        ds.to_zarr(path, mode="w")


TAMPER: dict[str, tuple[Callable[[Path], None], str]] = {
    "attributes deleted": (
        lambda p: (p / ".zattrs").unlink(),
        "not a railbridge study store: it has no 'study'",
    ),
    "attributes garbage": (lambda p: (p / ".zattrs").write_text("garbage"), "cannot open it as Zarr"),
    "study not JSON": (
        lambda p: _set_attrs(p, study="{not json"),
        "store attribute 'study' is not valid JSON",
    ),
    "study not a string": (lambda p: _set_attrs(p, study=3), "store attribute 'study' is not a string"),
    "study not an object": (
        lambda p: _set_attrs(p, study="[1, 2]"),
        "store attribute 'study' is not a JSON object",
    ),
    "study wrong types": (
        lambda p: _set_attrs(p, study=_study_attr(p, spans=["a"])),
        "store attribute 'study' is not a valid study definition",
    ),
    "study key missing": (
        lambda p: _set_attrs(p, study=json.dumps({"name": "x"})),
        "store attribute 'study' is not a valid study definition",
    ),
    "study of another grid": (
        lambda p: _set_attrs(p, study=_study_attr(p, profiles=30)),
        "coordinate 'profile' does not match",
    ),
    "study deleted": (lambda p: _set_attrs(p, study=None), "store attribute 'study' is missing"),
    "format not an integer": (
        lambda p: _set_attrs(p, store_format="three"),
        "store attribute 'store_format' is not an integer",
    ),
    "format deleted": (
        lambda p: _set_attrs(p, store_format=None),
        "store attribute 'store_format' is missing",
    ),
    "old format": (
        lambda p: _set_attrs(p, store_format=STORE_FORMAT - 1),
        f"store format {STORE_FORMAT - 1} .*re-run the study",
    ),
    "variable deleted": (
        lambda p: shutil.rmtree(p / "peak_deflection"),
        "variable 'peak_deflection' is missing",
    ),
    "array metadata deleted": (
        lambda p: (p / "mean_deflection" / ".zarray").unlink(),
        "variable 'mean_deflection' is missing",
    ),
    "array metadata garbage": (
        lambda p: (p / "mean_deflection" / ".zarray").write_text("{"),
        "cannot open it as Zarr",
    ),
    "array attributes deleted": (
        lambda p: (p / "mean_deflection" / ".zattrs").unlink(),
        "cannot open it as Zarr",
    ),
    "coordinate deleted": (lambda p: shutil.rmtree(p / "speed"), "coordinate 'speed' is missing"),
    "coordinate chunk random": (
        lambda p: (p / "span" / "0").write_bytes(b"\x07" * 40),
        "cannot open it as Zarr",
    ),
    "done chunk truncated": (
        lambda p: _truncate(p / "done" / SYS1),
        "variable 'done' cannot be read, a chunk is damaged",
    ),
    "failed chunk random": (
        lambda p: (p / "failed" / SYS1).write_bytes(np.random.default_rng(3).bytes(64)),
        "variable 'failed' cannot be read",
    ),
    "done flag garbage": (
        lambda p: zarr.open_group(str(p), mode="r+")["done"].__setitem__((0, 0, 0, 0, 1), 7),
        "variable 'done' holds values other than 0 and 1",
    ),
    "group metadata deleted": (
        lambda p: (p / ".zgroup").unlink(),
        "not a railbridge study store: a folder without Zarr group",
    ),
    "empty folder": (
        lambda p: (shutil.rmtree(p), p.mkdir()),
        "not a railbridge study store: an empty folder",
    ),
    "plain file": (
        lambda p: (shutil.rmtree(p), p.write_text("hello")),
        "not a railbridge study store: a file",
    ),
    "results.zarr of a run": (_results_zarr, "not a railbridge study store: .*single `railbridge run`"),
}


def _assert_one_line(exc: pytest.ExceptionInfo, path: Path, needle: str) -> None:
    import re

    msg = str(exc.value)
    assert isinstance(exc.value, ValueError)
    assert "\n" not in msg and msg.startswith(f"{path}: "), msg
    assert re.search(needle, msg), msg


@pytest.mark.parametrize("case", list(TAMPER))
def test_tampered_store_is_a_one_line_value_error_everywhere(store, case):
    tamper, needle = TAMPER[case]
    tamper(store)
    for fn in (
        study_status,
        verify_store,
        store_spec,
        check_store,
        lambda p: check_store(p, load=True),
        lambda p: run_study(SPEC, p, workers=1),
    ):
        with pytest.raises(ValueError) as exc:  # noqa: PT011 - the message is checked below
            fn(store)
        _assert_one_line(exc, store, needle)
    assert not study._lock_path(store).exists()  # the refused run left no lock


def test_missing_store_is_a_value_error(tmp_path):
    for fn in (study_status, verify_store, store_spec, check_store):
        with pytest.raises(StoreError, match="no such store"):
            fn(tmp_path / "nowhere.zarr")


def test_cli_status_and_verify_of_a_tampered_store_exit_without_traceback(store):
    _set_attrs(store, study="{not json")
    for cmd in ("status", "verify"):
        res = CliRunner().invoke(app, ["study", cmd, str(store)])
        assert res.exit_code == 2 and isinstance(res.exception, SystemExit), res.output
        assert "is not valid JSON" in " ".join(res.output.split())
        assert res.output.count(str(store)) == 1, res.output  # verify named it twice


# --------------------------------------------------------------------------------------
# 3. Resuming with another study definition


@pytest.mark.parametrize(
    "change",
    [
        {"seed": 1},
        {"resamples": 60},
        {"qualities": (0.5,)},
        {"profiles": MIN_PROFILES + 2},
        {"shared_phases": False},
    ],
)
def test_resume_with_a_different_spec_is_refused(store, change):
    before = (store / ".zattrs").read_text()
    with pytest.raises(ValueError, match="the store holds a different study") as exc:
        run_study(dataclasses.replace(SPEC, **change), store, workers=1)
    assert str(store) in str(exc.value) and "\n" not in str(exc.value)
    assert f"{next(iter(change))} = " in str(exc.value)  # names what differs
    assert (store / ".zattrs").read_text() == before
    assert study_status(store)["complete"]
    assert not study._lock_path(store).exists()


def test_a_store_resumes_under_a_reworded_description(store):
    # The description is words about the study, not the study: a study file that changes
    # a preset describes the change, and stores written before it still resume.
    stats = run_study(dataclasses.replace(SPEC, description="reworded"), store, workers=1)
    assert stats["already_done"] == stats["systems"]
    assert store_spec(store).description == SPEC.description  # the store keeps its own


# --------------------------------------------------------------------------------------
# 4. task_systems and profiles


@pytest.mark.parametrize("value", [0, -1, 1.5, "2", True])
def test_bad_task_systems_refused_before_any_work(tmp_path, value):
    path = tmp_path / "s.zarr"
    with pytest.raises(ValueError, match=r"task_systems: must be an integer >= 1"):
        run_study(SPEC, path, workers=1, task_systems=value)
    assert not path.exists() and not study._lock_path(path).exists()
    with pytest.raises(ValueError, match=r"task_systems: must be an integer >= 1"):
        dataclasses.replace(SPEC, task_systems=value)


@pytest.mark.parametrize("value", [0, 1, 4, MIN_PROFILES - 1, float(MIN_PROFILES), "40"])
def test_too_few_profiles_refused_naming_the_minimum(tmp_path, value):
    assert MIN_PROFILES == statistics.MIN_BOOTSTRAP_PROFILES
    with pytest.raises(ValueError, match=rf"profiles: must be an integer >= {MIN_PROFILES}"):
        dataclasses.replace(SPEC, profiles=value)
    # A spec that slipped past __post_init__ (tampered with on purpose: replace() would
    # refuse it) is refused by run_study before any work.
    bad = dataclasses.replace(SPEC)
    object.__setattr__(bad, "profiles", value)
    path = tmp_path / "s.zarr"
    with pytest.raises(ValueError, match=rf">= {MIN_PROFILES}"):
        run_study(bad, path, workers=1)
    assert not path.exists() and not study._lock_path(path).exists()


def test_study_file_with_too_few_profiles_or_bad_task_systems(tmp_path):
    base = (
        'name = "t"\n[grid]\nspans = [20.0]\nfrequencies = 1\nmasses = 1\n'
        'damping = ["steel"]\nqualities = [1.0]\n'
    )
    few = tmp_path / "few.toml"
    few.write_text(base + "[analysis]\nprofiles = 6\n")
    with pytest.raises(
        ValueError,
        match=rf"few.toml: analysis.profiles: must be an integer >= "
        rf"{MIN_PROFILES}",
    ):
        load_study(few)
    zero = tmp_path / "zero.toml"
    zero.write_text(base + f"[analysis]\nprofiles = {MIN_PROFILES}\n[execution]\ntask_systems = 0\n")
    with pytest.raises(ValueError, match=r"zero.toml: execution.task_systems: must be an integer >= 1"):
        load_study(zero)
    res = CliRunner().invoke(app, ["study", "run", str(few), "--store", str(tmp_path / "x")])
    assert res.exit_code == 2 and isinstance(res.exception, SystemExit), res.output
    assert f">= {MIN_PROFILES}" in " ".join(res.output.split())
    assert not (tmp_path / "x").exists()
