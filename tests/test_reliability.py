"""Reliability of ``railbridge run`` as a user meets it (issue "Reliability II").

Every test here runs the real pipeline (``main()`` in-process or the installed entry
point in a subprocess) on small systems, not only ``check``.
"""

import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from railbridge import cli, outputs
from railbridge.config import load_config

SMALL = textwrap.dedent("""
    [bridge]
    span = 15.0
    mass = 2.5e5
    frequency = 8.0
    damping = 0.02
    modes = 4
    [train]
    name = "railjet"
    [irregularity]
    quality = 0.5
    harmonics = 150
    [analysis]
    speeds = [70, 50, 60, 60]
    profiles = 20
    seed = 5
    [statistics]
    resamples = 200
    """)


def main(*args, cwd=None):
    """``railbridge ARGS`` through ``main()`` in this process: (exit code, stdout + stderr)."""
    import io
    from contextlib import redirect_stderr, redirect_stdout

    buf = io.StringIO()
    old_argv, old_cwd = sys.argv, os.getcwd()
    sys.argv = ["railbridge", *map(str, args)]
    try:
        if cwd is not None:
            os.chdir(cwd)
        with redirect_stdout(buf), redirect_stderr(buf):
            try:
                cli.main()
                code = 0
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 1
    finally:
        sys.argv = old_argv
        os.chdir(old_cwd)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    return code, buf.getvalue()


def one_error_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, text
    assert lines[0].startswith("error:"), text
    return lines[0]


def strict_json(path):
    """Parse JSON refusing NaN and Infinity (what other JSON readers do)."""

    def bad(token):
        raise ValueError(f"not JSON: {token}")

    return json.loads(path.read_text(), parse_constant=bad)


@pytest.fixture(scope="module")
def unsorted_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("rel")
    (d / "c.toml").write_text(SMALL)
    code, text = main("run", d / "c.toml", "-o", d / "out")
    assert code == 0, text
    return d, text


# --- Wrong results ---------------------------------------------------------------------


def test_three_speeds_are_three_speeds(tmp_path):
    (tmp_path / "c.toml").write_text("[analysis]\nspeeds = [50, 60, 70]\n")
    assert load_config(tmp_path / "c.toml").analysis.speed_values() == [50.0, 60.0, 70.0]
    (tmp_path / "r.toml").write_text("[analysis]\nspeeds = {start = 50, stop = 70, step = 5}\n")
    assert load_config(tmp_path / "r.toml").analysis.speed_values() == [50, 55, 60, 65, 70]


def test_old_range_list_is_read_as_speeds_with_a_hint(tmp_path):
    (tmp_path / "c.toml").write_text("[analysis]\nspeeds = [10, 90, 1]\n")
    with pytest.warns(UserWarning, match=r"for a range write speeds = \{start = 10"):
        cfg = load_config(tmp_path / "c.toml")
    assert cfg.analysis.speed_values() == [1.0, 10.0, 90.0]


def test_unsorted_duplicate_speeds_are_sorted_warned_and_analysable(unsorted_run):
    d, text = unsorted_run
    assert "sorted and duplicates dropped" in text
    ds = xr.open_zarr(d / "out" / "results.zarr")
    assert ds.speed.values.tolist() == [50.0, 60.0, 70.0]
    info = strict_json(d / "out" / "summary.json")
    assert any("sorted" in w for w in info["warnings"])
    assert any("sorted" in w for w in json.loads(ds.attrs["warnings"]))
    code, text = main("bootstrap", d / "out")
    assert code == 0, text
    code, text = main("fit", d / "out", "--speed", 60)
    assert code == 0, text
    assert strict_json(d / "out" / "fits.json")["run_id"] == info["run_id"]


def test_one_number_for_the_required_profiles(unsorted_run):
    # summary.json, the store and the bootstrap command report the same number.
    d, _ = unsorted_run
    info = strict_json(d / "out" / "summary.json")
    ds = xr.open_zarr(d / "out" / "results.zarr").load()
    store = max(
        float(ds[f"required_profiles_{s}_{q}"].sel(slope_limit=0.01).max())
        for s in ("mean", "std")
        for q in ("deflection", "acceleration")
    )
    assert info["required_profiles"]["1%"] == store
    boot = []
    for q in ("deflection", "acceleration"):
        code, text = main("bootstrap", d / "out", "--quantity", q)
        assert code == 0, text
        meta = strict_json(d / "out" / f"bootstrap_{q}.json")
        assert meta["run_id"] == info["run_id"]
        boot.append(meta["required_profiles"]["1%"])
    assert max(boot) == info["required_profiles"]["1%"]
    assert "largest required resample size" in info["required_profiles_definition"]


@pytest.mark.parametrize(
    "extra, reason",
    [
        ('[train]\nmodel = "moving-force"\n', "no spread"),
        ("[irregularity]\namplitude = 0.0\n", "no spread"),
        ("[analysis]\nprofiles = 1\n", "1 profile"),
        ("[analysis]\nprofiles = 10\n", "needs at least 20"),
    ],
)
def test_statistics_that_cannot_be_estimated_say_so(tmp_path, extra, reason):
    base = SMALL.replace("speeds = [70, 50, 60, 60]", "speeds = [60, 70]")
    for section in ("[train]", "[irregularity]", "[analysis]"):
        if extra.startswith(section):
            key = extra.splitlines()[1].split("=")[0].strip()
            lines = [ln for ln in base.splitlines() if not ln.startswith(key + " ")]
            base = "\n".join(lines).replace(section, extra.strip(), 1)
    (tmp_path / "c.toml").write_text(base)
    code, text = main("run", tmp_path / "c.toml", "-o", tmp_path / "out")
    assert code == 0, text
    info = strict_json(tmp_path / "out" / "summary.json")
    assert all(v is None for v in info["required_profiles"].values()), info["required_profiles"]
    assert any(reason in r for r in info["not_estimable"].values()), info["not_estimable"]
    # 172 profiles was the former default exponent's answer; the output also names the
    # numbered pytest folder (pytest-172 one day), so that is taken out first.
    assert "not estimable" in text and "172" not in re.sub(r"pytest-\d+", "", text)
    ds = xr.open_zarr(tmp_path / "out" / "results.zarr")
    assert np.isnan(ds["required_profiles_mean_acceleration"].values).all()
    assert reason.split()[0] in ds["required_profiles_mean_acceleration"].attrs["not_estimable"]
    if "1 profile" in reason:
        assert info["chi_sls_acceleration"] is None
        assert info["peak_acceleration_limit_exceeded"] is None
        assert "not assessed" in text
    code, text = main("bootstrap", tmp_path / "out")
    assert code in (0, 2), text
    if code == 0:
        assert "not estimable" in text


def test_points_must_include_midspan(tmp_path):
    (tmp_path / "c.toml").write_text("[analysis]\npoints = 2\n")
    for cmd in ("check", "run"):
        code, text = (
            main(cmd, tmp_path / "c.toml", "-o", tmp_path / "o")
            if cmd == "run"
            else main(cmd, tmp_path / "c.toml")
        )
        assert code == 2
        assert "points" in one_error_line(text)
    assert not (tmp_path / "o").exists()


# --- Lost or mixed output --------------------------------------------------------------


def test_output_folder_is_one_unit(unsorted_run, tmp_path):
    d, _ = unsorted_run
    cfg = d / "c.toml"
    out = tmp_path / "o"
    code, text = main("run", cfg, "-o", out, "--history", 60)
    assert code == 0, text
    first = strict_json(out / "summary.json")["run_id"]
    assert (out / "histories.zarr").is_dir()
    (out / "bootstrap_acceleration.csv").write_text("stale")
    code, text = main("run", cfg, "-o", out)
    assert code == 2 and "--overwrite" in one_error_line(text)
    assert strict_json(out / "summary.json")["run_id"] == first  # untouched
    code, text = main("run", cfg, "-o", out, "--overwrite")
    assert code == 0, text
    assert strict_json(out / "summary.json")["run_id"] != first
    assert not (out / "bootstrap_acceleration.csv").exists()  # nothing of the old run stays
    assert not (out / "histories.zarr").exists()
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".railbridge-")]
    assert leftovers == [] and not (tmp_path / "o.lock").exists()


def test_overwrite_never_replaces_a_foreign_folder(tmp_path):
    (tmp_path / "precious.txt").write_text("keep")
    code, text = main("run", "-o", tmp_path, "--overwrite")
    assert code == 2 and "not the output folder of a railbridge run" in one_error_line(text)
    assert (tmp_path / "precious.txt").read_text() == "keep"


def test_concurrent_run_into_one_folder_is_refused(tmp_path):
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        import socket

        (tmp_path / "o.lock").write_text(
            json.dumps({"pid": sleeper.pid, "host": socket.gethostname(), "heartbeat": 4e9})
        )
        (tmp_path / "c.toml").write_text("[analysis]\nspeeds = [60]\nprofiles = 2\n")
        code, text = main("run", tmp_path / "c.toml", "-o", tmp_path / "o")
        assert code == 2 and "another railbridge run" in one_error_line(text)
    finally:
        sleeper.kill()
    # The holder is gone: its lock is stale and the run goes ahead.
    sleeper.wait()
    code, text = main("run", tmp_path / "c.toml", "-o", tmp_path / "o")
    assert code == 0, text


def test_saved_config_reproduces_the_run_from_anywhere(tmp_path):
    (tmp_path / "cfg").mkdir()
    (tmp_path / "cfg" / "train.toml").write_text(
        textwrap.dedent("""
        name = "two cars"
        [[vehicles]]
        kind = "moving-force"
        length = 20.0
        axles = [2.0, 18.0]
        loads = [1.5e5, 1.5e5]
        count = 2
        """)
    )
    (tmp_path / "cfg" / "c.toml").write_text(
        textwrap.dedent("""
        [train]
        file = "train.toml"
        model = "moving-force"
        [analysis]
        speeds = [40, 60]
        profiles = 0
        """)
    )
    code, text = main("run", "cfg/c.toml", "-o", "out", cwd=tmp_path)
    assert code == 0, text
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    code, text = main("run", tmp_path / "out" / "config.toml", "-o", "again", cwd=elsewhere)
    assert code == 0, text
    a = xr.open_zarr(tmp_path / "out" / "results.zarr").reference_peak_deflection.values
    b = xr.open_zarr(elsewhere / "again" / "results.zarr").reference_peak_deflection.values
    np.testing.assert_array_equal(a, b)


def test_sigterm_while_writing_leaves_no_scratch(tmp_path):
    # Deliver SIGTERM at the worst moment: the scratch folder is written, not yet swapped in.
    script = textwrap.dedent(f"""
        import os, signal, sys
        from railbridge import cli, outputs
        def replace(tmp, outdir):
            assert tmp.is_dir()
            os.kill(os.getpid(), signal.SIGTERM)
        outputs._replace = replace
        sys.argv = ["railbridge", "run", {str(tmp_path / "c.toml")!r}, "-o", {str(tmp_path / "o")!r}]
        cli.main()
        """)
    (tmp_path / "c.toml").write_text("[analysis]\nspeeds = [60]\nprofiles = 2\n")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert res.returncode == 143, res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


# --- Crashes, and one-line errors ------------------------------------------------------


def test_entry_point_in_a_subprocess(tmp_path):
    exe = os.path.join(os.path.dirname(sys.executable), "railbridge")
    res = subprocess.run([exe, "run", "--history", "abc"], capture_output=True, text=True)
    assert res.returncode == 2 and one_error_line(res.stderr)
    res = subprocess.run([exe, "check", str(tmp_path)], capture_output=True, text=True)
    assert res.returncode == 2 and "is a directory" in one_error_line(res.stderr)
    res = subprocess.run([exe, "version"], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip()


def test_unexpected_error_is_one_line_and_a_log(tmp_path):
    script = textwrap.dedent("""
        from railbridge import cli, config
        def boom(*a, **k):
            raise ZeroDivisionError("a bug")
        config.load_config = boom
        import sys
        sys.argv = ["railbridge", "run"]
        cli.main()
        """)
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert res.returncode == 1
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "internal error" in lines[0] and "Traceback" not in res.stderr
    log = lines[0].split("the traceback is in ")[1].split(";")[0]
    assert "ZeroDivisionError" in Path(log).read_text()
    os.unlink(log)


@pytest.mark.parametrize(
    "config",
    [
        '[irregularity]\npsd = "none"\n[analysis]\nspeeds = [60, 70]\n',
        "[analysis]\nspeeds = [60, 70]\nprofiles = 0\n",
    ],
)
def test_documented_perfect_rail_runs_complete(tmp_path, config):
    (tmp_path / "c.toml").write_text(config)
    code, text = main("check", tmp_path / "c.toml")
    assert code == 0, text
    code, text = main("run", tmp_path / "c.toml", "-o", tmp_path / "o")
    assert code == 0, text
    info = strict_json(tmp_path / "o" / "summary.json")
    assert info["profiles"] == 0 and info["chi_sls_acceleration"] is None
    assert "no random profiles" in info["not_estimable"]["chi_sls_acceleration"]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--history", "1000"], "--history"),
        (["--history", "60", "--history-profiles", "500"], "--history-profiles"),
        (["--workers", "0"], "workers"),
    ],
)
def test_options_are_checked_before_computing(tmp_path, args, needle):
    code, text = main("run", "-o", tmp_path / "o", *args)
    assert code == 2 and needle in one_error_line(text)
    assert not (tmp_path / "o").exists()


def test_outdir_that_is_a_file(tmp_path):
    (tmp_path / "f").write_text("x")
    code, text = main("run", "-o", tmp_path / "f")
    assert code == 2 and "is a file" in one_error_line(text)


@pytest.mark.parametrize("content", [b"\x00\x01binary", b"\xff\xfe not utf-8 = 1", b""])
def test_config_files_that_are_not_text(tmp_path, content):
    (tmp_path / "c.toml").write_bytes(content)
    for cmd in ("check", "run"):
        code, text = main(cmd, tmp_path / "c.toml")
        assert code == 2, text
        one_error_line(text)


# --- Cost guards -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "config, needle",
    [
        ("[irregularity]\nharmonics = 100000\n[analysis]\nprofiles = 1000000\n", "GiB"),
        ("[analysis]\ntime_step = 1e-310\n", "time steps per speed"),
    ],
)
def test_runs_that_cannot_fit_are_refused_up_front(tmp_path, config, needle):
    import time

    (tmp_path / "c.toml").write_text(config)
    for cmd in ("check", "run"):
        t0 = time.perf_counter()
        code, text = main(cmd, tmp_path / "c.toml", *(["-o", tmp_path / "o"] if cmd == "run" else []))
        assert code == 2 and needle in one_error_line(text)
        assert time.perf_counter() - t0 < 30  # refused before allocating or stepping


def test_check_reports_the_estimate():
    code, text = main("check")
    assert code == 0 and "estimated" in text and "MiB" in text


# --- Plausibility warnings -------------------------------------------------------------


@pytest.mark.parametrize(
    "config, needle",
    [
        ("[analysis]\nspeeds = [200, 250]\n", "km/h"),
        ("[bridge]\nmass = 3.1e4\n", "mass per length"),
        ("[bridge]\ndamping = 0.2\n", "damping ratio"),
        ("[bridge]\nfrequency = 40.0\n", "Figure 6.10"),
        ("[bridge]\nmodes = 2\n", "EN 1991-2 §6.4.6.3.3(3)"),
    ],
)
def test_plausibility_warnings(tmp_path, config, needle):
    (tmp_path / "c.toml").write_text(config)
    code, text = main("check", tmp_path / "c.toml")
    assert code == 0 and needle in text, text


def test_check_prints_its_warnings_to_standard_error_as_run_does(tmp_path):
    # Through the entry point: the verdict alone on standard output, the warnings (with
    # their brackets and units intact) on standard error, for check and run alike.
    (tmp_path / "c.toml").write_text("[bridge]\ndamping = 0.2\n[analysis]\nspeeds = [50, 60]\nprofiles = 2\n")
    exe = os.path.join(os.path.dirname(sys.executable), "railbridge")
    for cmd in ("check", "run"):
        args = [exe, cmd, str(tmp_path / "c.toml"), *(["-o", str(tmp_path / "o")] if cmd == "run" else [])]
        out = subprocess.run(args, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        assert "damping ratio" in out.stderr and "warning:" not in out.stdout, cmd
    assert out.stdout.strip()  # run's table and where it wrote


def test_plausibility_warnings_are_stored_with_the_results(tmp_path):
    (tmp_path / "c.toml").write_text(
        "[bridge]\ndamping = 0.15\n[analysis]\nspeeds = [50, 60]\nprofiles = 2\n"
    )
    code, text = main("run", tmp_path / "c.toml", "-o", tmp_path / "o")
    assert code == 0, text
    info = strict_json(tmp_path / "o" / "summary.json")
    assert any("damping ratio" in w for w in info["warnings"])
    assert any("last speed" in w for w in info["warnings"])


# --- A small fuzzer of run: whatever check accepts, run finishes -----------------------


def _random_config(rng):
    span = float(rng.choice([5.0, 12.0, 20.0]))
    speeds = sorted({float(v) for v in rng.uniform(20, 110, rng.integers(1, 3)).round(1)})
    doc = textwrap.dedent(f"""
        [bridge]
        span = {span}
        mass = {float(rng.uniform(1e4, 1e6)):.6g}
        frequency = {float(rng.uniform(2, 30)):.4g}
        damping = {float(rng.uniform(0, 0.2)):.3g}
        modes = {int(rng.integers(1, 6))}
        [train]
        name = "{rng.choice(["railjet", "hslm-a1"])}"
        model = "{rng.choice(["interaction", "moving-force"])}"
        [irregularity]
        psd = "{rng.choice(["german", "fra", "none"])}"
        harmonics = {int(rng.integers(1, 60))}
        [analysis]
        speeds = {speeds}
        profiles = {int(rng.choice([0, 1, 2, 9]))}
        points = {int(rng.integers(3, 12))}
        approach = {float(rng.uniform(0, 5)):.3g}
        free_vibration = {float(rng.uniform(0, 0.3)):.3g}
        [statistics]
        resamples = 20
        """)
    return doc


@pytest.mark.parametrize("seed", range(8))
def test_fuzz_run_finishes_whatever_check_accepts(tmp_path, seed):
    rng = np.random.default_rng(seed)
    (tmp_path / "c.toml").write_text(_random_config(rng))
    code, text = main("check", tmp_path / "c.toml")
    if code == 2:
        one_error_line(text)
        return
    assert code == 0, text
    code, text = main("run", tmp_path / "c.toml", "-o", tmp_path / "o")
    assert code == 0, text
    info = strict_json(tmp_path / "o" / "summary.json")
    for key in ("chi_sls_deflection", "chi_sls_acceleration"):
        assert info.get(key) is None or math.isfinite(info[key])
        if info.get(key) is None:
            assert key in info["not_estimable"]


def test_outputs_marker_names_the_run(unsorted_run):
    d, _ = unsorted_run
    marker = json.loads((d / "out" / outputs.MARKER).read_text())
    assert marker["run_id"] == strict_json(d / "out" / "summary.json")["run_id"]


def test_bootstrap_fit_and_figures_on_the_wrong_folder(unsorted_run, tmp_path):
    d, _ = unsorted_run
    for args in (
        ["bootstrap", tmp_path],
        ["fit", tmp_path],
        ["study", "figures", tmp_path],
        ["study", "figures", d / "out" / "results.zarr"],
        ["study", "status", d / "out" / "results.zarr"],
        ["bootstrap", d / "out", "--speed", 300],
        ["fit", d / "out", "--speed", 10],
    ):
        code, text = main(*args)
        assert code == 2, (args, text)
        one_error_line(text)


def test_diverging_run_names_the_implausible_input(tmp_path):
    (tmp_path / "c.toml").write_text(
        "[irregularity]\namplitude = 1e6\n[analysis]\nspeeds = [60]\nprofiles = 2\n"
    )
    code, text = main("run", tmp_path / "c.toml", "-o", tmp_path / "o")
    assert code == 2
    assert "diverged" in text and "implausible input: irregularity.amplitude" in text
    assert not (tmp_path / "o").exists()


def test_importing_plots_keeps_the_users_backend():
    code = "import matplotlib; import railbridge.plots; print(matplotlib.get_backend())"
    res = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, "MPLBACKEND": "svg"},
        timeout=120,
    )
    assert res.returncode == 0 and res.stdout.strip().lower() == "svg", res.stderr


def test_units_in_messages_come_from_the_field(tmp_path):
    # One key name, two units: the bridge's damping is a ratio, a sprung mass's N s/m.
    (tmp_path / "c.toml").write_text("[bridge]\ndamping = 2.0\n")
    code, text = main("check", tmp_path / "c.toml")
    assert code == 2 and one_error_line(text).endswith("[ratio, 0.01 = 1 %]")
    (tmp_path / "t.toml").write_text(
        'name = "t"\n[[vehicles]]\nkind = "sprung-mass"\n'
        "length = 5.0\naxles = [2.0]\nmass = 5750.0\n"
        "stiffness = 1.6e6\ndamping = -3.0\n"
    )
    code, text = main("trains", "show", tmp_path / "t.toml")
    assert code == 2 and one_error_line(text).endswith("[N s/m]")


def test_two_real_runs_into_one_folder(tmp_path):
    # A real second process, not a planted lock file: the first run (about 10 s: a fine
    # user time step) holds the lock from before its first time step; the second, started
    # meanwhile, is refused in one line; the first still finishes and its results stand.
    (tmp_path / "c.toml").write_text("[analysis]\nspeeds = [10, 11]\nprofiles = 50\ntime_step = 5e-5\n")
    exe = os.path.join(os.path.dirname(sys.executable), "railbridge")
    out = str(tmp_path / "o")
    first = subprocess.Popen(
        [exe, "run", str(tmp_path / "c.toml"), "-o", out],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    import time

    deadline = time.monotonic() + 120
    while not (tmp_path / "o.lock").exists():
        assert first.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    second = subprocess.run(
        [exe, "run", str(tmp_path / "c.toml"), "-o", out], capture_output=True, text=True, timeout=120
    )
    assert first.poll() is None, "the first run ended before the second was refused"
    assert second.returncode == 2
    assert "another railbridge run" in one_error_line(second.stderr)
    assert first.wait(timeout=300) == 0, first.stderr.read()
    assert strict_json(tmp_path / "o" / "summary.json")["profiles"] == 50


@pytest.mark.parametrize("name", ["\x1e", "a\nb", "x\u2028y", "tab\there"])
def test_control_characters_in_a_name_stay_on_one_error_line(tmp_path, name):
    # Found by test_fuzz_run_config: a train name '\x1e' (a line separator to str.splitlines)
    # split the error into two lines.
    import tomli_w

    cfg = tmp_path / "c.toml"
    cfg.write_text(tomli_w.dumps({"train": {"name": name}}), encoding="utf-8")
    code, out = main("check", cfg)
    assert code == 2
    assert "unknown train" in one_error_line(out)


def test_a_study_without_dask_names_the_extra(tmp_path):
    """``pip install .`` brings no Dask (the ``study`` extra does): ``study run`` says so in
    one line, exit 2, and writes nothing; ``run`` itself never imports Dask.

    The interpreter runs without ``site`` on a copy of site-packages (symlinks) that lacks
    dask and distributed, as a fresh install without the extra would be.
    """
    import sysconfig

    import railbridge

    site_packages = Path(sysconfig.get_paths()["purelib"])
    shadow = tmp_path / "site-packages"
    shadow.mkdir()
    for entry in site_packages.iterdir():
        if entry.name.split("-")[0].split(".")[0].lower() not in ("dask", "distributed"):
            (shadow / entry.name).symlink_to(entry)
    src = Path(railbridge.__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": f"{src}{os.pathsep}{shadow}", "MPLBACKEND": "Agg"}
    store = tmp_path / "q.zarr"
    script = f"import sys; sys.argv = ['railbridge', 'study', 'run', 'quick', '--store', {str(store)!r}]; "
    script += "from railbridge.cli import main; main()"
    proc = subprocess.run(
        [sys.executable, "-S", "-c", script], capture_output=True, text=True, timeout=300, env=env
    )
    assert proc.returncode == 2, proc.stderr
    assert one_error_line(proc.stderr) == (
        "error: running a study needs dask, which is not installed: pip install 'railbridge[study]'"
    )
    assert not store.exists()
    probe = (
        "import sys, railbridge.cli, railbridge.outputs, railbridge.study; "
        "print(any(m.startswith('dask') for m in sys.modules))"
    )
    imported = subprocess.run(
        [sys.executable, "-S", "-c", probe], capture_output=True, text=True, timeout=300, env=env
    )
    assert imported.stdout.strip() == "False", imported.stderr


@pytest.mark.parametrize(
    ("command", "name", "text", "needle"),
    [
        # Pydantic alone read each of these as a number: 1 m, one mode, 1 Hz, 1 kg, 250 km/h.
        (
            "check",
            "c.toml",
            "[bridge]\nspan = true\n",
            "bridge.span: Input should be a number, not true/false",
        ),
        (
            "check",
            "c.toml",
            "[bridge]\nmodes = true\n",
            "bridge.modes: Input should be a number, not true/false",
        ),
        (
            "check",
            "c.toml",
            '[bridge]\nspan = "30"\n',
            "bridge.span: Input should be a number, not text (got '30')",
        ),
        (
            "check",
            "c.toml",
            "[analysis]\nspeeds = [50.0, true]\n",
            "analysis.speeds[1]: Input should be a number",
        ),
        (
            "check",
            "c.toml",
            '[analysis]\ntime_step = "0.001"\n',
            "analysis.time_step: Input should be a number",
        ),
        (
            "study plan",
            "s.toml",
            'preset = "quick"\n[grid]\nspans = [10.0, true]\n',
            "grid.spans[1]: Input should be",
        ),
        ("assess", "a.toml", "", "line.speed_kmh: Input should be a number, not text (got '250')"),
        (
            "trains show",
            "t.toml",
            "",
            "vehicles[0].mass: Input should be a number, not true/false (got true) [kg]",
        ),
    ],
)
def test_a_boolean_or_text_where_a_number_belongs_is_refused(tmp_path, command, name, text, needle):
    """A TOML boolean or string where a number belongs is refused with the key (and the
    list item) named, through the entry point in a subprocess; only the words a key takes
    (``time_step = "auto"``) are text."""
    root = Path(__file__).resolve().parents[1]
    if command == "assess":
        text = (
            (root / "examples" / "assess_20m.toml")
            .read_text()
            .replace("speed_kmh = 250", 'speed_kmh = "250"')
        )
    if command == "trains show":
        text = (
            'name = "t"\n[[vehicles]]\nkind = "sprung-mass"\nlength = 5.0\naxles = [2.0]\n'
            "mass = true\nstiffness = 1.6e6\ndamping = 3e4\n"
        )
    (tmp_path / name).write_text(text)
    exe = os.path.join(os.path.dirname(sys.executable), "railbridge")
    args = [exe, *command.split(), str(tmp_path / name)] + (
        ["-o", str(tmp_path / "out")] if command == "assess" else []
    )
    res = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and needle in one_error_line(res.stderr), res.stderr
    assert not (tmp_path / "out").exists()


def test_the_words_a_number_key_takes_and_true_false_keys_still_read(tmp_path):
    """``"auto"`` where a key takes it, and the true/false keys, are read as before."""
    (tmp_path / "c.toml").write_text(
        '[analysis]\ntime_step = "auto"\nprofiles = "auto"\n[irregularity]\nquality = 1.0\n'
    )
    cfg = load_config(tmp_path / "c.toml")
    assert cfg.analysis.time_step == "auto" and cfg.analysis.profiles == "auto"
    (tmp_path / "s.toml").write_text('preset = "quick"\n[execution]\nstore_peaks = false\n')
    from railbridge.config import load_study

    assert load_study(tmp_path / "s.toml").store_peaks is False
