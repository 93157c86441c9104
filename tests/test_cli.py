import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from railbridge.cli import app

runner = CliRunner()

SMALL = textwrap.dedent("""
    [bridge]
    span = 20.0
    mass = 4e5
    frequency = 5.0
    damping = 0.02
    modes = 3
    [train]
    name = "railjet"
    [irregularity]
    quality = 0.5
    harmonics = 200
    [analysis]
    speeds = {start = 60, stop = 80, step = 10}
    profiles = 4
    seed = 3
    """)


def test_run_writes_results(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SMALL)
    out = tmp_path / "out"
    res = runner.invoke(app, ["run", str(cfg), "-o", str(out)])
    assert res.exit_code == 0, res.output
    ds = xr.open_zarr(out / "results.zarr")
    assert ds.peak_deflection.dims == ("speed", "profile")
    assert ds.peak_deflection.attrs["units"] == "m"
    assert ds.peak_acceleration.attrs["units"] == "m/s^2"
    assert ds.speed.attrs["units"] == "m/s"
    np.testing.assert_allclose(ds.speed, [60, 70, 80])
    assert ds.sizes["profile"] == 4
    assert set(ds.data_vars) >= {"reference_peak_deflection", "reference_peak_acceleration"}
    assert json.loads(ds.attrs["config"])["bridge"]["span"] == 20.0
    assert (out / "config.toml").is_file() and (out / "spectra.png").is_file()
    # The resolved config reproduces the run.
    out2 = tmp_path / "out2"
    assert runner.invoke(app, ["run", str(out / "config.toml"), "-o", str(out2)]).exit_code == 0
    ds2 = xr.open_zarr(out2 / "results.zarr")
    np.testing.assert_array_equal(ds.peak_acceleration.values, ds2.peak_acceleration.values)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[bridge]\nspan = -30.0\n", "bridge.span"),
        ('[train]\nname = "orient-express"\n', "unknown train"),
        ('[analysis]\nspeeds = [10, "fast", 1]\n', "analysis.speeds"),
        ('[irregularity]\nprofile_file = "nowhere.csv"\n', "profile_file"),
        ("[bridge\nspan = 3\n", "malformed TOML"),
        ("[bridge]\nspam = 3\n", "did you mean 'span'"),
        ("[irregularity]\nwavelengths = [100.0, 2.0]\n", "wavelengths"),
        ("[analysis]\nprofiles = -5\n", "analysis.profiles"),
        # A table's key at the top level names its table ("did you mean 'span'?" did not).
        ("span = 30.0\n", "span: unknown key here (it belongs in [bridge])"),
        ('[irregularity]\nprofile_file = "."\n', "is a folder, not a profile CSV"),
        ('[train]\nname = ""\n', "train.name"),  # it meant railjet, silently
    ],
)
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, text, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    res = runner.invoke(app, ["run", str(cfg), "-o", str(out)])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, res.output
    assert needle in lines[0]
    assert not out.exists()


def test_profiles_command(tmp_path):
    f = tmp_path / "p.csv"
    res = runner.invoke(
        app, ["profiles", "--quality", "1", "--count", "4", "--length", "200", "--seed", "5", "-o", str(f)]
    )
    assert res.exit_code == 0, res.output
    data = np.genfromtxt(f, delimiter=",", names=True)
    assert data.dtype.names[0] == "x" and len(data.dtype.names) == 5
    assert data["x"][-1] == pytest.approx(200.0)
    std = np.std([data[n] for n in data.dtype.names[1:]], axis=1).mean()
    assert 1.2e-3 < std < 2.5e-3


def test_profiles_make_their_folder_and_refuse_a_folder_as_the_file(tmp_path):
    """Like every other output, a CSV in a folder not made yet makes it (it was an internal
    error); a path that is a folder is a one-line error, not a traceback."""
    f = tmp_path / "new" / "deeper" / "p.csv"
    args = ["profiles", "--count", "2", "--length", "10", "-o"]
    res = runner.invoke(app, [*args, str(f)])
    assert res.exit_code == 0, res.output
    assert np.genfromtxt(f, delimiter=",", names=True).dtype.names == ("x", "r0", "r1")
    res = runner.invoke(app, [*args, str(tmp_path / "new")])
    assert res.exit_code == 2 and "cannot write the profiles" in res.output
    res = runner.invoke(app, ["profiles", "--length", "1", "--step", "5", "-o", str(tmp_path / "q.csv")])
    assert res.exit_code == 2 and "--step: 5 m is longer than --length 1 m" in res.output, res.output
    assert "internal error" not in res.output


def test_trains_list():
    res = runner.invoke(app, ["trains"], terminal_width=200)
    assert res.exit_code == 0
    assert "length [m]" in res.output and "mass [t]" in res.output
    assert "railjet" in res.output and "hslm-a10" in res.output


def test_csv_profile_run(tmp_path):
    x = np.arange(-250.0, 60.0, 0.25)
    np.savetxt(
        tmp_path / "prof.csv",
        np.column_stack([x, 1e-3 * np.sin(x / 4)]),
        delimiter=",",
        header="x,r",
        comments="",
    )
    cfg = tmp_path / "c.toml"
    cfg.write_text('[irregularity]\nprofile_file = "prof.csv"\n[analysis]\nspeeds = [50]\n')
    out = tmp_path / "o"
    res = runner.invoke(app, ["run", str(cfg), "-o", str(out)])
    assert res.exit_code == 0, res.output
    ds = xr.open_zarr(out / "results.zarr")
    assert ds.sizes["profile"] == 1
    # A profile that does not cover the approach + train is rejected.
    np.savetxt(tmp_path / "short.csv", np.column_stack([x[-100:], x[-100:] * 0]), delimiter=",")
    cfg.write_text('[irregularity]\nprofile_file = "short.csv"\n')
    res = runner.invoke(app, ["run", str(cfg), "-o", str(tmp_path / "o2")])
    assert res.exit_code == 2 and "covers" in res.output


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    cfg = d / "c.toml"
    cfg.write_text(
        SMALL.replace("profiles = 4", "profiles = 20").replace("start = 60", "start = 50")
        + "[statistics]\nresamples = 500\n"
    )
    out = d / "out"
    res = runner.invoke(app, ["run", str(cfg), "-o", str(out)])
    assert res.exit_code == 0, res.output
    return out, res.output


def test_run_writes_statistics_outputs(small_run):
    out, text = small_run
    info = json.loads((out / "summary.json").read_text())
    for key in (
        "max_mean_amplification_deflection",
        "max_mean_amplification_acceleration",
        "chi_sls_deflection",
        "chi_sls_acceleration",
        "chi_ec",
        "required_profiles",
        "peak_acceleration_limit_exceeded",
        "chi_sls_acceleration_speed",
        "max_mean_amplification_acceleration_speed",
    ):
        assert key in info, key
    assert set(info["required_profiles"]) == {"0.5%", "1%", "2.5%", "5%"}
    rows = (out / "statistics.csv").read_text().splitlines()
    assert len(rows) == 1 + 4
    assert rows[0].startswith("speed,reference_deflection,mean_deflection,std_deflection")
    ds = xr.open_zarr(out / "results.zarr")
    assert "chi_sls_acceleration" in ds and "mean_amplification_acceleration" in ds
    assert "amplification factors" in text
    # Units in brackets are printed, not read as rich markup tags (and dropped).
    assert "deflection [mm]" in text and "acceleration [m/s²]" in text and "at speed [m/s]" in text
    for f in ("amplification.png", "profiles.png", "spectra.pdf"):
        assert (out / f).is_file()


def test_bootstrap_and_fit_commands(small_run):
    out, _ = small_run
    res = runner.invoke(app, ["bootstrap", str(out), "--resamples", "300"])
    assert res.exit_code == 0, res.output
    assert "required profiles" in res.output
    assert (out / "bootstrap_acceleration.csv").is_file()
    assert (out / "bootstrap_convergence_acceleration.png").is_file()
    assert (out / "bootstrap_histograms_acceleration.png").is_file()
    # A deflection's sigma_f (order 1e-5 m) printed as "0.000 N^-0.450 + -0.000".
    res = runner.invoke(app, ["bootstrap", str(out), "--resamples", "300", "--quantity", "deflection"])
    assert res.exit_code == 0 and "sigma_f = " in res.output, res.output
    assert "sigma_f = 0.000 " not in res.output and "+ -" not in res.output, res.output
    # A speed between the results' is read at the nearest, and the line says so.
    nearest = "v = 70 m/s (the results' speed nearest the asked 72 m/s)"
    for asked, said in (("72", nearest), ("70", "v = 70 m/s:")):
        res = runner.invoke(app, ["bootstrap", str(out), "--resamples", "300", "--speed", asked])
        assert res.exit_code == 0 and said in " ".join(res.output.split()), res.output
    res = runner.invoke(app, ["fit", str(out)])
    assert res.exit_code == 0, res.output
    assert "lognormal" in res.output
    assert (out / "fit_histograms_acceleration.png").is_file()
    res = runner.invoke(app, ["bootstrap", str(out / "nowhere")])
    assert res.exit_code == 2
    # A file given as the folder: one line, not the internal error of mkdir's FileExistsError.
    for command in ("bootstrap", "fit"):
        res = runner.invoke(app, [command, str(out), "-o", str(out / "summary.json")])
        assert res.exit_code == 2 and "is a file, not a folder" in res.output, res.output


def test_the_working_folder_is_refused_as_the_output_folder(tmp_path, monkeypatch):
    """``-o .`` (or a folder holding the working folder) cannot be swapped out as a whole:
    it is refused before any computing (it was an internal error from the lock's path)."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(SMALL)
    here = tmp_path / "empty" / "deeper"
    here.mkdir(parents=True)
    monkeypatch.chdir(here)
    for out in (".", "..", str(here)):
        res = runner.invoke(app, ["run", str(cfg), "-o", out])
        assert res.exit_code == 2 and "is the working folder or holds it" in res.output, res.output
    assert not any(tmp_path.glob("**/.railbridge-*")) and not any(here.iterdir())


def test_adaptive_profiles(tmp_path):
    cfg = tmp_path / "a.toml"
    cfg.write_text(
        SMALL.replace(
            "profiles = 4", 'profiles = "auto"\nbatch_profiles = 8\nmax_profiles = 24\ncriterion = 0.05'
        )
        + "[statistics]\nresamples = 300\n"
    )
    out = tmp_path / "o"
    res = runner.invoke(app, ["run", str(cfg), "-o", str(out)])
    assert res.exit_code == 0, res.output
    info = json.loads((out / "summary.json").read_text())
    ad = info["adaptive"]
    assert 8 <= ad["profiles_run"] <= 24
    assert ad["converged"] == (ad["required"] <= ad["profiles_run"])
    # Profiles of an adaptive run are the first profiles of a fixed run with the same seed.
    fixed = tmp_path / "f.toml"
    fixed.write_text(SMALL.replace("profiles = 4", f"profiles = {ad['profiles_run']}"))
    out2 = tmp_path / "o2"
    assert runner.invoke(app, ["run", str(fixed), "-o", str(out2)]).exit_code == 0
    a = xr.open_zarr(out / "results.zarr").peak_acceleration.values
    b = xr.open_zarr(out2 / "results.zarr").peak_acceleration.values
    np.testing.assert_allclose(a, b, rtol=1e-12)
    # Stopped at max_profiles before the criterion held: said on the terminal and stored.
    cfg.write_text(cfg.read_text().replace("max_profiles = 24", "max_profiles = 8").replace("0.05", "0.005"))
    res = runner.invoke(app, ["run", str(cfg), "-o", str(out), "--overwrite"])
    assert res.exit_code == 0, res.output
    info = json.loads((out / "summary.json").read_text())
    assert info["adaptive"]["profiles_run"] == 8 and not info["adaptive"]["converged"]
    note = "profiles = auto: stopped at max_profiles = 8 before s_r < 0.005 held everywhere"
    assert note in " ".join(res.output.split()) and any(w.startswith(note) for w in info["warnings"])


def test_run_with_time_histories(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SMALL)
    out = tmp_path / "out"
    res = runner.invoke(app, ["run", str(cfg), "-o", str(out), "--history", "70", "--history-profiles", "2"])
    assert res.exit_code == 0, res.output
    th = xr.open_zarr(out / "histories.zarr", group="v70")
    assert th.deflection.dims == ("time", "x", "profile")
    assert th.sizes["profile"] == 3 and th.sizes["x"] == 3
    assert th.deflection.attrs["units"] == "m"
    # The histories' peaks at midspan stay below the run's peaks over the whole span.
    ds = xr.open_zarr(out / "results.zarr")
    peak = float(np.abs(th.deflection.sel(profile=-1)).max())
    assert peak <= float(ds.reference_peak_deflection.sel(speed=70.0)) * (1 + 1e-9)


def test_the_command_skips_the_exit_time_garbage_collection():
    """``main`` freezes the collector at exit (0.26-0.49 s saved on a command that ran a
    study or a simulation); the command's output is complete by then."""
    code = (
        "import atexit, gc, sys\n"
        "from railbridge.cli import main\n"
        "atexit.register(lambda: print('frozen at exit:', gc.get_freeze_count() > 0))\n"
        "sys.argv = ['railbridge', '--help']\n"
        "main()\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "study" in out.stdout and "frozen at exit: True" in out.stdout


def test_commands_that_do_not_simulate_start_without_numba_scipy_stats_or_dask(tmp_path):
    """The kernel (numba), the statistics (scipy.stats) and Dask are imported where they are
    used: ``--help``, ``check`` and a study's bookkeeping (``status``, ``verify``) started in
    0.4-1.0 s instead of 1.0-2.4 s (benchmarks/bench_startup.py). The package's names are
    the same (``rb.simulate`` is still the function)."""
    from railbridge.study import create_store, preset

    store = tmp_path / "q.zarr"
    create_store(preset("quick"), store)
    heavy = ("numba", "scipy.stats", "dask.array", "distributed")
    code = (
        "import sys\n"
        "from railbridge.cli import main\n"
        "sys.argv = ['railbridge', *sys.argv[1:]]\n"
        "try:\n"
        "    main()\n"
        "finally:\n"
        f"    print('heavy:', [m for m in {heavy!r} if m in sys.modules])\n"
    )
    for args in (["--help"], ["study", "status", str(store)], ["study", "verify", str(store)]):
        out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        assert "heavy: []" in out.stdout, (args, out.stdout[-300:])
    code = "import railbridge as rb, railbridge.simulate; print(callable(rb.simulate))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.strip() == "True", out.stderr


def test_an_output_folder_gets_the_permissions_of_a_folder_the_user_makes(tmp_path):
    """Written in a private scratch folder (mkdtemp: 0700) and swapped in: it kept 0700, so
    colleagues on a shared machine could not read the results. A new folder now gets the
    umask's mode; an existing (empty) folder keeps its own."""
    import os

    cfg = tmp_path / "c.toml"
    cfg.write_text(SMALL)
    mine = tmp_path / "mine"
    mine.mkdir()
    mine.chmod(0o750)
    old = os.umask(0o022)
    try:
        for out in (tmp_path / "new", mine):
            res = runner.invoke(app, ["run", str(cfg), "-o", str(out)])
            assert res.exit_code == 0, res.output
    finally:
        os.umask(old)
    assert (tmp_path / "new").stat().st_mode & 0o777 == 0o755
    assert mine.stat().st_mode & 0o777 == 0o750
    assert not list((tmp_path / "new").glob(".mode-probe"))


def test_overwrite_through_a_link_replaces_the_folder_it_names(tmp_path):
    """``-o link --overwrite``, the link naming an earlier run's folder: that folder gets the
    new run and the link stays. The link itself used to be swapped out, leaving the old
    results behind it and a stray link to them."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(SMALL)
    target = tmp_path / "target"
    assert runner.invoke(app, ["run", str(cfg), "-o", str(target)]).exit_code == 0
    first = json.loads((target / "summary.json").read_text())["run_id"]
    (tmp_path / "sl").mkdir()
    link = tmp_path / "sl" / "link"
    link.symlink_to(target)
    res = runner.invoke(app, ["run", str(cfg), "-o", str(link), "--overwrite"])
    assert res.exit_code == 0, res.output
    assert link.is_symlink() and link.resolve() == target.resolve()
    assert json.loads((target / "summary.json").read_text())["run_id"] != first
    assert [p.name for p in (tmp_path / "sl").iterdir()] == ["link"]
    assert not list(tmp_path.glob(".railbridge-*"))


def test_spellings_a_user_writes(tmp_path):
    """``trains show`` takes a train file whatever the case of its ``.toml`` (it answered
    "unknown train"), and ``profiles --psd FRA`` as the track classes are written."""
    from importlib import resources

    mine = tmp_path / "Mine.TOML"
    mine.write_text(resources.files("railbridge.data").joinpath("trains", "railjet.toml").read_text())
    res = runner.invoke(app, ["trains", "show", str(mine)])
    assert res.exit_code == 0 and "axles" in res.output, res.output
    f = tmp_path / "p.csv"
    res = runner.invoke(app, ["profiles", "--psd", "FRA", "--quality", "5", "--length", "10", "-o", str(f)])
    assert res.exit_code == 0 and f.is_file(), res.output


def test_two_history_speeds_that_name_one_group_are_refused(tmp_path):
    """``--history 60 --history 60.0000001`` wrote one group v60, the second over the first."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(SMALL)
    res = runner.invoke(
        app, ["run", str(cfg), "-o", str(tmp_path / "o"), "--history", "60", "--history", "60.0000001"]
    )
    assert res.exit_code == 2 and "both name the group v60" in res.output, res.output
    assert not (tmp_path / "o").exists()


def test_the_run_header_counts_in_words():
    from railbridge.bridge import Bridge
    from railbridge.cli import _run_header
    from railbridge.trains import Train
    from railbridge.vehicles import MovingForce

    one = Train("one", (MovingForce(20.0, (2.0, 18.0), (1e5, 1e5)),))
    cost = {"time_steps": 10.0, "seconds": 1.0, "memory_bytes": 1.0}
    text = _run_header(Bridge(30.0, 9.47e5, 3.15, 0.01, 5), one, None, [60.0], {"model": "interaction"}, cost)
    assert "(1 vehicle, interaction), 1 speed x 0 profiles + reference" in text
