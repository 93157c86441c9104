"""The ``railbridge`` command line (typer)."""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Annotated

import numpy as np
import tomli_w
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from . import __version__
from .errors import InputError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Train–bridge interaction with random rail irregularities.")
trains_app = typer.Typer(help="List the built-in trains, or show one.", invoke_without_command=True)
app.add_typer(trains_app, name="trains")
console = Console()
err_console = Console(stderr=True)


def _fail(msg: str) -> None:
    err_console.print(f"[bold red]error:[/] {msg}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


@app.command()
def run(
    config: Annotated[Path | None, typer.Argument(help="Run configuration TOML (default: the "
                                                  "paper's case study).")] = None,
    outdir: Annotated[Path, typer.Option("-o", "--outdir", help="Output folder.")] = Path("out"),
    workers: Annotated[int | None, typer.Option(help="Threads (default: all cores).")] = None,
) -> None:
    """Run one bridge + train over speeds x profiles; write results.zarr, config.toml, a plot."""
    from .config import build_run, load_config
    from .plots import plot_spectra
    from .simulate import simulate
    from .statistics import response_statistics

    try:
        cfg = load_config(config)
        bridge, train, profiles, speeds, kwargs = build_run(cfg)
    except InputError as exc:
        _fail(str(exc))
        return
    resolved = cfg.resolved()
    n_prof = profiles.n_profiles if profiles is not None else 0
    console.print(f"railbridge {__version__}: L = {bridge.span:g} m, f1 = {bridge.frequency:g} Hz, "
                  f"train {train.name} ({len(train.vehicles)} vehicles, {kwargs['model']}), "
                  f"{len(speeds)} speeds x {n_prof} profiles + reference")
    with Progress(TextColumn("[progress.description]{task.description}"), BarColumn(),
                  TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(),
                  TimeRemainingColumn(), console=console, transient=False) as bar:
        task = bar.add_task("simulating", total=1.0)
        try:
            ds = simulate(bridge, train, speeds, profiles, workers=workers,
                          progress=lambda f: bar.update(task, completed=f), **kwargs)
        except (ValueError, InputError) as exc:
            _fail(str(exc))
            return
    stats = response_statistics(ds)
    ds = ds.merge(stats)
    ds.attrs["config"] = json.dumps(resolved)
    ds.attrs["railbridge_version"] = __version__
    # Write into a scratch folder first so a failure leaves no half-written output.
    outdir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".railbridge-", dir=outdir.parent))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # zarr v3 consolidated-metadata note
            ds.to_zarr(tmp / "results.zarr", mode="w")
        (tmp / "config.toml").write_text(tomli_w.dumps(resolved))
        plot_spectra(ds, tmp / "spectra")
        outdir.mkdir(parents=True, exist_ok=True)
        for item in tmp.iterdir():
            target = outdir / item.name
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
            item.replace(target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _print_summary(ds)
    console.print(f"wrote {outdir / 'results.zarr'}, {outdir / 'config.toml'}, "
                  f"{outdir / 'spectra.png'} (.pdf)")


def _print_summary(ds) -> None:
    table = Table(title="peak responses (maximum over speeds)")
    table.add_column("quantity")
    table.add_column("reference")
    table.add_column("mean")
    table.add_column("95 % quantile")
    table.add_column("at speed [m/s]")
    for q, unit, scale in (("deflection", "mm", 1e3), ("acceleration", "m/s²", 1.0)):
        ref = ds[f"reference_peak_{q}"]
        mean = ds[f"mean_{q}"] if ds.sizes["profile"] else ref
        k = int(np.argmax(mean.values))
        q95 = ds[f"q95_{q}"].values[k] * scale if ds.sizes["profile"] else float("nan")
        table.add_row(f"{q} [{unit}]", f"{float(ref.max()) * scale:.4g}",
                      f"{float(mean[k]) * scale:.4g}", f"{q95:.4g}",
                      f"{float(ds.speed[k]):g}")
    console.print(table)


@app.command()
def profiles(
    quality: Annotated[float, typer.Option(help="Rail quality a: 0 good ... 1 poor "
                                           "(German PSD); FRA class 1-6 with --psd fra.")] = 1.0,
    count: Annotated[int, typer.Option(min=1, help="Number of profiles.")] = 3,
    length: Annotated[float, typer.Option(min=0.0, help="Track length [m].")] = 100.0,
    seed: Annotated[int, typer.Option(min=0, help="Root seed.")] = 2019,
    step: Annotated[float, typer.Option(min=1e-4, help="Sampling step [m].")] = 0.05,
    psd: Annotated[str, typer.Option(help="german or fra.")] = "german",
    harmonics: Annotated[int, typer.Option(min=1)] = 1000,
    output: Annotated[Path, typer.Option("-o", "--output", help="CSV file to write.")] = Path(
        "profiles.csv"),
) -> None:
    """Write sample irregularity profiles to CSV: column x [m], then one column per profile [m]."""
    from .irregularity import fra_spectrum, german_spectrum, harmonic_profiles

    try:
        if psd == "german":
            if not 0 <= quality <= 1:
                raise InputError("--quality: the German rail quality a must be in [0, 1]")
            spec = german_spectrum(quality)
        elif psd == "fra":
            if quality not in range(1, 7):
                raise InputError("--quality: the FRA track class must be 1..6")
            spec = fra_spectrum(int(quality))
        else:
            raise InputError(f"--psd: must be 'german' or 'fra', got {psd!r}")
    except InputError as exc:
        _fail(str(exc))
        return
    prof = harmonic_profiles(spec, count, harmonics, seed)
    x = np.arange(0.0, length + step / 2, step)
    r = prof.evaluate(x)
    header = "x," + ",".join(f"r{k}" for k in range(count))
    np.savetxt(output, np.column_stack([x, r]), delimiter=",", header=header, comments="",
               fmt="%.9g")
    std = r.std(axis=0) * 1e3
    console.print(f"wrote {count} profiles over {length:g} m to {output} "
                  f"(std {std.mean():.3f} mm on average)")


@trains_app.callback()
def trains(ctx: typer.Context) -> None:
    """List the built-in trains."""
    if ctx.invoked_subcommand is not None:
        return
    from .trains import builtin_trains, get_train

    table = Table(title="built-in trains")
    for col in ("name", "vehicles", "axles", "length [m]", "mass [t]", "description"):
        table.add_column(col)
    for name, desc in builtin_trains().items():
        t = get_train(name)
        table.add_row(name, str(len(t.vehicles)), str(t.axle_positions.size), f"{t.length:.2f}",
                      f"{t.axle_loads.sum() / 9.81 / 1e3:.1f}", desc)
    console.print(table)


@trains_app.command("show")
def trains_show(name: Annotated[str, typer.Argument(help="Built-in train name or a TOML file.")]
                ) -> None:
    """Show one train: vehicles, axles, loads and the vehicles' natural frequencies."""
    from .trains import get_train, load_train
    from .vehicles import natural_frequencies

    try:
        train = load_train(name) if name.endswith(".toml") else get_train(name)
    except InputError as exc:
        _fail(str(exc))
        return
    console.print(f"[bold]{train.name}[/]: {train.description}")
    console.print(f"length {train.length:.2f} m, {train.axle_positions.size} axles, "
                  f"total static load {train.axle_loads.sum() / 1e3:.1f} kN")
    table = Table(title="vehicles, front first")
    for col in ("#", "vehicle", "kind", "front [m]", "axles from train front [m]",
                "axle loads [kN]"):
        table.add_column(col)
    fronts = train.vehicle_fronts
    seen: dict[int, str] = {}
    for k, (v, m) in enumerate(zip(train.vehicles, train.matrices(), strict=True)):
        axles = ", ".join(f"{fronts[k] + a:.2f}" for a in m.axles)
        loads = ", ".join(f"{s / 1e3:.1f}" for s in m.static_loads)
        label = train.names[k] if train.names else v.kind
        if len(m.axles) > 8:
            axles = f"{fronts[k] + m.axles[0]:.2f} ... {fronts[k] + m.axles[-1]:.2f} ({len(m.axles)})"
            loads = f"{m.static_loads.min() / 1e3:.1f} ... {m.static_loads.max() / 1e3:.1f}"
        table.add_row(str(k + 1), label, v.kind, f"{fronts[k]:.2f}", axles, loads)
        seen.setdefault(id(v), label)
    console.print(table)
    for v in {id(v): v for v in train.vehicles}.values():
        freqs = natural_frequencies(v)
        if not freqs:
            continue
        ft = Table(title=f"{seen[id(v)]}: natural frequencies on a rigid rail (wheels fixed)")
        for col in ("mode (dominant DOF)", "frequency [Hz]", "damping ratio [-]"):
            ft.add_column(col)
        for n, f, z in freqs:
            ft.add_row(n, f"{f:.3f}", f"{z:.3f}")
        console.print(ft)


@app.command()
def version() -> None:
    """Print the package version."""
    console.print(__version__)


def main() -> None:
    """Entry point: bad input exits with status 2 and a one-line message."""
    try:
        app()
    except InputError as exc:  # pragma: no cover - safety net
        err_console.print(f"error: {exc}")
        sys.exit(2)


if __name__ == "__main__":
    main()
