"""The ``flexlink`` command line."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from flexlink.orchestrator.system import CONTROLLERS, STATE_SOURCES

__all__ = ["main"]


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="flexlink")
def main() -> None:
    """FMI co-simulation of a single-link flexible robot arm (Chalhoub et al. 2006)."""


@main.group()
def fmus() -> None:
    """Build and inspect flexlink's FMUs."""


fmus.add_command(__import__("flexlink.cli_check", fromlist=["check"]).check)  # fmus check


@fmus.command("build")
@click.argument("names", nargs=-1)
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("build/fmus"), show_default=True, help="Destination folder.")
def fmus_build(names: tuple[str, ...], out_dir: Path) -> None:
    """Build the FMUs NAMES (all by default) into OUT, reproducibly from the sources."""
    from flexlink.fmus.build import FMU_SPECS, build_all

    unknown = [n for n in names if n not in FMU_SPECS]
    if unknown:
        raise click.BadParameter(
            f"unknown FMU(s) {', '.join(unknown)}; allowed: {', '.join(sorted(FMU_SPECS))}",
            param_hint="NAMES",
        )
    for name, path in build_all(out_dir, list(names) or None).items():
        click.echo(f"{name}: {path}")


@main.group()
def plant() -> None:
    """Run the plant FMU on its own."""


@plant.command("run")
@click.option("--modes", type=click.Choice(["1", "2"]), default="2", show_default=True,
              help="Number of elastic modes of the plant.")
@click.option("--step", type=float, default=1e-3, show_default=True,
              help="Communication step [s].")
@click.option("--stop", type=float, default=5.0, show_default=True, help="Stop time [s].")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("runs/plant"), show_default=True, help="Output folder.")
def plant_run(modes: str, step: float, stop: float, out_dir: Path) -> None:
    """Drive the plant FMU with a paper-like torque profile through fmpy; write a CSV."""
    import math

    import numpy as np
    from fmpy import simulate_fmu

    from flexlink.fmus.build import cached_fmu
    from flexlink.profiles import paper_like_torque

    if not (math.isfinite(step) and step > 0):
        raise click.BadParameter(f"{step!r}: must be finite and > 0", param_hint="--step")
    if not (math.isfinite(stop) and stop >= step):
        raise click.BadParameter(f"{stop!r}: must be finite and >= --step", param_hint="--stop")
    fmu = cached_fmu("plant")
    n = int(round(stop / step))
    times = np.arange(n + 1) * step
    signals = np.array([(t, paper_like_torque(t)) for t in times],
                       dtype=[("time", float), ("tau", float)])
    result = simulate_fmu(
        str(fmu), start_time=0.0, stop_time=n * step, output_interval=step,
        start_values={"n_modes": int(modes)}, input=signals,
        output=["tau", "theta", "theta_dot", "q1", "q2", "tip_deflection", "energy"],
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    csv = out_dir / "plant.csv"
    names = result.dtype.names
    np.savetxt(csv, np.column_stack([result[k] for k in names]), delimiter=",",
               header=",".join(f'"{k}"' for k in names), comments="")
    click.echo(f"plant ({modes} mode(s)), {n} steps of {step:g} s -> {csv}")
    click.echo(f"  final theta              {result['theta'][-1]: .6f} rad")
    click.echo(f"  max |tip deflection|     {np.abs(result['tip_deflection']).max() * 1e3: .3f} mm")
    click.echo(f"  max |torque|             {np.abs(result['tau']).max(): .1f} N m")


@main.group()
def cosim() -> None:
    """Co-simulate plant, observer and controller FMUs."""


def _fail(message: str, code: int = 2) -> None:
    click.echo(f"Error: {message}", err=True)
    sys.exit(code)


@cosim.command("run")
@click.option("--controller", type=click.Choice(CONTROLLERS), default=None,
              help="Controller FMU (preset; default fsmc).")
@click.option("--states", type=click.Choice(STATE_SOURCES), default=None,
              help="Controller states from the observer or the plant (default observer).")
@click.option("--plant-modes", type=click.Choice(["1", "2"]), default=None,
              help="Elastic modes of the plant (default 2).")
@click.option("--step", type=float, default=None, help="Communication step [s] (default 1e-3).")
@click.option("--stop", type=float, default=None, help="Stop time [s] (default 5).")
@click.option("--theta-d", type=float, default=None, help="Hub-angle set-point [rad].")
@click.option("--param", "params", multiple=True, metavar="INSTANCE.NAME=VALUE",
              help="Set a parameter of an instance (repeatable).")
@click.option("--config", "config", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="A system described in TOML (instead of a preset).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("runs/latest"), show_default=True, help="Output folder.")
@click.option("--rerun", "rerun", default="save", show_default=True,
              metavar="save|spawn|connect[=URL]|off", help="Where to stream the signals.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON object.")
def cosim_run(controller, states, plant_modes, step, stop, theta_d, params, config, out_dir,
              rerun, as_json) -> None:
    """Run the closed loop (a preset of the paper's scenarios, or --config FILE)."""
    import json
    import math

    from fmpy import read_model_description

    from flexlink.fmus.build import FMU_SPECS, cached_fmu
    from flexlink.orchestrator.errors import ConfigError
    from flexlink.orchestrator.job import run_job
    from flexlink.orchestrator.rerun_sink import parse_rerun_mode
    from flexlink.orchestrator.system import (
        apply_parameter,
        load_system,
        parse_parameter_override,
        preset,
    )
    from flexlink.orchestrator.validation import check_system

    problems = []
    for name, value in (("--step", step), ("--stop", stop)):
        if value is not None and not (math.isfinite(value) and value > 0):
            problems.append(f"{name} {value!r}: must be a finite number > 0")
    if step is not None and stop is not None and math.isfinite(step) and step > stop:
        problems.append(f"--step {step!r}: must not exceed --stop {stop!r}")
    if theta_d is not None and not (math.isfinite(theta_d) and theta_d != 0.0):
        problems.append(f"--theta-d {theta_d!r}: must be finite and non-zero (the FSMC "
                        "normalises the error by theta_d)")
    try:
        mode, url = parse_rerun_mode(rerun)
    except ValueError as exc:
        problems.append(str(exc))
        mode, url = "off", None
    if config is not None and (controller or states or plant_modes):
        problems.append("--config describes the whole system: do not combine it with "
                        "--controller, --states or --plant-modes")
    overrides = []
    for text in params:
        try:
            overrides.append(parse_parameter_override(text))
        except ConfigError as exc:
            problems.extend(exc.problems)
    if problems:
        _fail("; ".join(problems))
    try:
        if config is not None:
            spec = load_system(config)
            if step is not None:
                spec.step = step
            if stop is not None:
                spec.stop = stop
        else:
            spec = preset(controller or "fsmc", states or "observer", int(plant_modes or 2),
                          step if step is not None else 1e-3, stop if stop is not None else 5.0)
        if spec.step > spec.stop:
            raise ConfigError(f"step {spec.step!r}: must not exceed stop {spec.stop!r}")
        if theta_d is not None:
            controllers = [n for n, i in spec.instances.items() if i.fmu in CONTROLLERS]
            if not controllers:
                raise ConfigError("--theta-d: the system has no controller instance")
            for name in controllers:
                apply_parameter(spec, name, "theta_d", theta_d)
        found = []
        for inst, name, value in overrides:
            try:
                apply_parameter(spec, inst, name, value)
            except ConfigError as exc:
                found.extend(exc.problems)
        fmus = sorted({i.fmu for i in spec.instances.values() if i.fmu in FMU_SPECS})
        paths = {key: cached_fmu(key) for key in fmus}
        try:  # every problem at once, before anything runs
            check_system(spec, {k: read_model_description(str(p)) for k, p in paths.items()})
        except ConfigError as exc:
            found.extend(exc.problems)
        if found:
            raise ConfigError(found)
        outcome = run_job(spec, paths, out_dir, mode, url)
    except ConfigError as exc:
        _fail(str(exc))
    summary = outcome.summary
    if as_json:
        click.echo(json.dumps(summary))
    else:
        _print_summary(summary, outcome.out_dir)
    if outcome.result.error is not None:
        click.echo(f"Error: {outcome.result.error}", err=True)
        click.echo(f"partial results up to t = {summary['final_time']} s in {outcome.out_dir}",
                   err=True)
    elif outcome.result.interrupted:
        click.echo(f"interrupted: partial results in {outcome.out_dir}", err=True)
    sys.exit(outcome.exit_code)


def _fmt(value, scale=1.0, unit="", digits=3) -> str:
    return "n/a" if value is None else f"{value * scale:.{digits}f} {unit}".rstrip()


def _print_summary(summary: dict, out_dir: Path) -> None:
    rows = [
        ("2 % settling time", _fmt(summary["settling_time"], unit="s")),
        ("overshoot", _fmt(summary["overshoot"], unit="%", digits=2)),
        ("max |tip deflection|", _fmt(summary["max_abs_tip_deflection"], 1e3, "mm")),
        ("max |torque|", _fmt(summary["max_abs_torque"], unit="N m", digits=1)),
    ]
    errors = summary["max_abs_estimation_error"]
    units = {"theta": "rad", "q1": "m", "theta_dot": "rad/s", "q1_dot": "m/s"}
    if errors is None:
        rows.append(("max estimation error (t > 0.1 s)", "n/a (no observer)"))
    else:
        for state, value in errors.items():
            rows.append((f"max |{state} error| (t > 0.1 s)",
                         "n/a" if value is None else f"{value:.3e} {units.get(state, '')}"))
    rows.append(("wall time", _fmt(summary["wall_time"], unit="s", digits=2)))
    width = max(len(r[0]) for r in rows)
    for label, value in rows:
        click.echo(f"{label:<{width}}  {value}")
    click.echo(f"results in {out_dir}")


@main.command("view")
@click.argument("run", type=click.Path(path_type=Path))
def view(run: Path) -> None:
    """Open a saved run (its folder or its .rrd file) in the Rerun viewer."""
    import shutil
    import subprocess

    path = run / "run.rrd" if run.is_dir() else run
    if not path.is_file():
        _fail(f"RUN {str(run)!r}: no run.rrd there (was the run made with --rerun off?)")
    exe = shutil.which("rerun")
    if exe is None:
        _fail("the Rerun viewer ('rerun', from rerun-sdk) is not on PATH", 1)
    subprocess.Popen([exe, str(path)])


main.add_command(__import__("flexlink.cli_export", fromlist=["export"]).export)  # export


if __name__ == "__main__":
    sys.exit(main())
