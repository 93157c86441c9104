"""Injected faults on a real LocalCluster: worker kill, disk error (client kill: test_study.py)."""

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from railbridge.cli import app
from railbridge.study import StudySpec, run_study, study_status, verify_store

SPEC = StudySpec(
    name="faults",
    spans=(15.0, 25.0),
    n_frequencies=1,
    n_masses=1,
    damping=("prestressed",),
    qualities=(0.5, 1.0),
    speeds=(60.0, 85.0),
    profiles=20,
    harmonics=100,
    resamples=100,
)


def _load(path):
    return xr.open_zarr(path, consolidated=False).load()


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    path = tmp_path_factory.mktemp("clean") / "clean.zarr"
    run_study(SPEC, path, workers=2)
    return _load(path)


def _same(a, b, where=None):
    for name in (
        "peak_acceleration",
        "peak_deflection",
        "chi_sls_acceleration",
        "required_profiles_mean_acceleration",
        "done",
    ):
        x, y = a[name], b[name]
        if where is not None:
            x, y = x.where(where), y.where(where)
        np.testing.assert_array_equal(x.values, y.values, err_msg=name)


def test_worker_killed_mid_task_is_retried_with_identical_result(tmp_path, monkeypatch, clean):
    marker = tmp_path / "killed-once"
    monkeypatch.setenv("RAILBRIDGE_FAULT_INJECT", f"kill-once:{marker}")
    stats = run_study(SPEC, tmp_path / "s.zarr", workers=2)
    assert marker.exists()  # a worker really died
    assert stats["failed"] == 0
    _same(_load(tmp_path / "s.zarr"), clean)
    assert verify_store(tmp_path / "s.zarr")["problems"] == []


def test_disk_error_is_reported_and_earlier_regions_survive(tmp_path, monkeypatch, clean):
    store = tmp_path / "s.zarr"
    monkeypatch.setenv("RAILBRIDGE_FAULT_INJECT", "oserror:0,0,0,0,1")
    stats = run_study(SPEC, store, workers=2)
    assert stats["failed"] == 1
    assert "No space left on device" in stats["errors"][0]
    st = study_status(store)
    assert st["done"] == SPEC.n_systems - 1 and st["failed"] == 1 and not st["complete"]
    partial = _load(store)
    done = partial.done.astype(bool)
    _same(partial, clean, where=done)  # every finished region is intact and correct
    assert verify_store(store)["problems"] == []
    # The CLI says so in one line and exits 1; the region is still missing.
    cfg = tmp_path / "faults.toml"
    cfg.write_text(
        'name = "faults"\n[grid]\nspans = [15.0, 25.0]\nfrequencies = 1\nmasses = 1\n'
        'damping = ["prestressed"]\nqualities = [0.5, 1.0]\n[analysis]\n'
        "speeds = [60.0, 85.0]\nprofiles = 20\n[irregularity]\nharmonics = 100\n"
        "[statistics]\nresamples = 100\n"
    )
    cli_store = tmp_path / "cli.zarr"
    out = CliRunner().invoke(app, ["study", "run", str(cfg), "--store", str(cli_store), "--workers", "1"])
    assert out.exit_code == 1
    assert "failed" in out.output and "No space left on device" in out.output
    # Fixed: resuming completes the store and matches the clean run.
    monkeypatch.delenv("RAILBRIDGE_FAULT_INJECT")
    stats = run_study(SPEC, store, workers=2)
    assert stats["already_done"] == SPEC.n_systems - 1 and stats["failed"] == 0
    _same(_load(store), clean)
    assert study_status(store)["complete"]


def test_a_failed_part_of_a_split_bridge_flags_its_systems_and_resume_completes(tmp_path, monkeypatch, clean):
    """On two workers the last two bridges (here both) are split by speed into two parts
    each; a part that fails for good flags its bridge's systems failed (both qualities), the
    other bridge is written, and a resume on one worker (no split) completes the store
    with the same numbers."""
    store = tmp_path / "s.zarr"
    monkeypatch.setenv("RAILBRIDGE_FAULT_INJECT", "part-error:1,0,0,0")
    stats = run_study(SPEC, store, workers=2)
    assert stats["failed"] == 2 and "a part of a bridge's speeds failed" in stats["errors"][0]
    partial = _load(store)
    assert partial.done.values[0].all() and not partial.done.values[1].any()
    assert partial.failed.values[1].all() and not partial.failed.values[0].any()
    _same(partial, clean, where=partial.done.astype(bool))
    monkeypatch.delenv("RAILBRIDGE_FAULT_INJECT")
    stats = run_study(SPEC, store, workers=1)
    assert stats["already_done"] == 2 and stats["failed"] == 0
    _same(_load(store), clean)


def test_verify_finds_damaged_region(tmp_path, clean):
    import zarr

    store = tmp_path / "s.zarr"
    run_study(SPEC, store, workers=1)
    root = zarr.open_group(str(store), mode="r+")
    arr = root["peak_acceleration"]
    arr[0, 0, 0, 0, 0, 0, 0] = np.nan
    res = verify_store(store)
    assert len(res["problems"]) == 1 and "peak_acceleration" in res["problems"][0]
    out = CliRunner().invoke(app, ["study", "verify", str(store)])
    assert out.exit_code == 1
