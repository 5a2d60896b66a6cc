"""``flexlink cosim run``: the closed loop from the command line.

Everything the user gives is checked before anything runs, all problems at once
(exit 2): the options, the system, every parameter against the FMUs' declared
types and ranges, the size of the results. Then the run writes its folder as a
unit (:mod:`flexlink.orchestrator.run_folder`) whatever ends it, and the exit
code says how it ended: 0 complete, 1 an FMU failed (or the results could not be
written), 130 / 143 / 129 for SIGINT / SIGTERM / SIGHUP.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import click

from flexlink.cli_scenario import fail, options_from, scenario_options
from flexlink.orchestrator.rerun_process import DEFAULT_MODE

__all__ = ["cosim_run", "size_problem", "output_size", "human_bytes", "MAX_OUTPUT"]

#: Bytes per value in results.csv (17 significant digits, sign, exponent, comma).
_CSV_BYTES_PER_VALUE = 24
#: Default bound on the results a run may write (``--max-output``).
MAX_OUTPUT = 2e9


def human_bytes(n: float) -> str:
    """``1.5 GB`` and the like (powers of 1000)."""
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if n < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} EB"


def output_size(points: int, columns: int, rerun_save: bool) -> int:
    """Bytes a run's results take, about: ``results.csv`` (and ``run.rrd``)."""
    return points * (columns + 1) * _CSV_BYTES_PER_VALUE * (2 if rerun_save else 1)


def size_problem(estimate: float, limit: float, folder: Path, what: str) -> str | None:
    """Why ``estimate`` bytes of results (``what`` they are) must not be written: above
    ``limit``, or more than ``folder``'s disk has free; ``None`` when they may."""
    if estimate > limit:
        return (f"{what}: the results would take about {human_bytes(estimate)}, above "
                f"--max-output {human_bytes(limit)}; shorten --stop, lengthen --step or raise "
                "--max-output")
    probe = folder if folder.exists() else next(
        (p for p in folder.parents if p.exists()), Path("."))
    try:
        free = shutil.disk_usage(probe).free
    except OSError:
        return None
    if estimate > free:
        return (f"the results would take about {human_bytes(estimate)} but {probe} has "
                f"{human_bytes(free)} free")
    return None


@click.command("run")
@scenario_options
@click.option("--out", "out_dir", type=click.Path(path_type=Path),
              default=Path("runs/latest"), show_default=True, help="Output folder.")
@click.option("--rerun", "rerun", default=DEFAULT_MODE, show_default=True,
              metavar="save|spawn|connect[=URL]|off", help="Where to stream the signals.")
@click.option("--max-output", type=float, default=MAX_OUTPUT, show_default=True,
              help="Refuse a run whose results would exceed this many bytes.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON object.")
def cosim_run(out_dir, rerun, max_output, as_json, **scenario) -> None:
    """Run the closed loop (a preset of the paper's scenarios, or --config FILE)."""
    from flexlink.orchestrator.stopping import exit_command, for_command

    stop_request, scope = for_command()
    with scope:
        exit_command(_run(options_from(**scenario), out_dir, rerun, max_output, as_json,
                          stop_request))


def _warn(message: str) -> None:
    click.echo(f"Warning: {message}", err=True)


def _run(options, out_dir, rerun, max_output, as_json, stop_request) -> int:
    import json

    from flexlink.orchestrator import rerun_process
    from flexlink.orchestrator.errors import ConfigError
    from flexlink.orchestrator.job import ResultsWriteError, roles_of, run_job
    from flexlink.orchestrator.rerun_process import parse_rerun_mode
    from flexlink.orchestrator.run_folder import RunFolder
    from flexlink.orchestrator.scenario import (
        UnusableEnvironmentError,
        build_system,
        prepare_simulation,
    )

    problems = options.experiment_problems() + options.set_point_problems()
    try:
        mode, url = parse_rerun_mode(rerun)
    except ValueError as exc:
        problems.append(str(exc))
        mode, url = "off", None
    if mode != "off" and not problems:
        rerun_process.prestart()  # started already, unless called other than by the entry
    if not (math.isfinite(max_output) and max_output > 0):
        problems.append(f"--max-output {max_output!r}: must be a positive number of bytes")
    problems += options.structure_problems()
    if problems:
        fail("; ".join(problems) if len(problems) == 1 else str(ConfigError(problems)))
    try:
        spec, found = build_system(options, warn=_warn)
        roles = roles_of(spec)
        try:
            sim = prepare_simulation(spec, options.master, found)
        except UnusableEnvironmentError as exc:
            fail(str(exc), 1)
        size = size_problem(output_size(len(sim.grid), len(sim.columns), mode == "save"),
                            max_output, Path(out_dir),
                            f"{len(sim.grid):,} communication points x {len(sim.columns)} "
                            "signals")
        if size:
            raise ConfigError(size)
        folder = RunFolder(out_dir)
        try:
            staging = folder.acquire()
        except OSError as exc:
            raise ConfigError(f"--out {str(out_dir)!r}: cannot be written "
                              f"({exc.strerror or exc})") from None
    except ConfigError as exc:
        fail(str(exc))
    try:
        outcome = run_job(sim, staging, mode, url, stop=stop_request)
        folder.commit()
    except (ResultsWriteError, OSError) as exc:
        folder.abandon()
        fail(f"{exc}; the previous results in {out_dir} are unchanged", 1)
    finally:
        folder.release()
    summary = outcome.summary
    if as_json:
        click.echo(json.dumps(summary, allow_nan=False))
    else:
        _print_summary(summary, Path(out_dir), roles)
    result = outcome.result
    if result.error is not None:
        click.echo(f"Error: {result.error}", err=True)
        if summary["final_time"] is None:
            click.echo(f"no communication point was reached; the configuration and the "
                       f"summary are in {out_dir}", err=True)
        else:
            click.echo(f"partial results up to t = {summary['final_time']:g} s in {out_dir}",
                       err=True)
    elif result.interrupted:
        click.echo(f"{result.status} by {summary['signal']}: partial results up to t = "
                   f"{summary['final_time'] or 0:g} s in {out_dir}", err=True)
    return outcome.exit_code


def _fmt(value, scale=1.0, unit="", digits=3) -> str:
    return "n/a" if value is None else f"{value * scale:.{digits}f} {unit}".rstrip()


def _print_summary(summary: dict, out_dir: Path, roles: dict) -> None:
    from flexlink.orchestrator.metrics import REST_FROM

    rows = [
        ("2 % settling time", _fmt(summary["settling_time"], unit="s")),
        ("overshoot", _fmt(summary["overshoot"], unit="%", digits=2)),
        ("max |tip deflection|", _fmt(summary["max_abs_tip_deflection"], 1e3, "mm")),
        ("max |torque|", _fmt(summary["max_abs_torque"], unit="N m", digits=1)),
        (f"torque RMS at rest (t > {REST_FROM:g} s)",
         _fmt(summary["rms_torque_at_rest"], unit="N m", digits=2)),
        (f"tip RMS at rest (t > {REST_FROM:g} s)",
         _fmt(summary["rms_tip_deflection_at_rest"], 1e3, "mm")),
    ]
    errors = summary["max_abs_estimation_error"]
    units = {"theta": "rad", "q1": "m", "theta_dot": "rad/s", "q1_dot": "m/s"}
    if errors is None:
        reason = "no points after 0.1 s" if "observer" in roles else "no observer"
        rows.append(("max estimation error (t > 0.1 s)", f"n/a ({reason})"))
    else:
        for state, value in errors.items():
            rows.append((f"max |{state} error| (t > 0.1 s)",
                         "n/a" if value is None else f"{value:.3e} {units.get(state, '')}"))
    status = summary["status"]
    for name, failure in summary.get("failed_instances", {}).items():
        status += (f"; {name} failed at t = {failure['time']:g} s (a diagnostic: the loop went "
                   "on without it)")
    rows.append(("status", status))
    rows.append(("wall time", _fmt(summary["wall_time"], unit="s", digits=2)))
    width = max(len(r[0]) for r in rows)
    for label, value in rows:
        click.echo(f"{label:<{width}}  {value}")
    click.echo(f"results in {out_dir}")
