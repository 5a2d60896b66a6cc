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
from pathlib import Path

import click

from flexlink.cli_scenario import fail, options_from, scenario_options
from flexlink.orchestrator.rerun_process import DEFAULT_MODE
from flexlink.orchestrator.sizes import MAX_OUTPUT, human_bytes, output_size, size_problem

__all__ = ["cosim_run", "what_ran", "settling_text", "size_problem", "output_size",
           "human_bytes", "MAX_OUTPUT"]

@click.command("run")
@scenario_options
@click.option("--out", "out_dir", type=click.Path(path_type=Path),
              default=Path("runs/latest"), show_default=True, help="Output folder.")
@click.option("--rerun", "rerun", default=DEFAULT_MODE, show_default=True,
              metavar="save|spawn|connect[=URL]|off", help="Where to stream the signals.")
@click.option("--max-output", type=float, default=MAX_OUTPUT, show_default=True,
              help="Refuse a run whose results would exceed this many bytes.")
@click.option("--parquet", is_flag=True,
              help="Also write results.parquet (the results.csv table, by pyarrow).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON object.")
def cosim_run(out_dir, rerun, max_output, parquet, as_json, **scenario) -> None:
    """Run the closed loop (a preset of the paper's scenarios, or --config FILE)."""
    from flexlink.orchestrator.stopping import exit_command, for_command

    stop_request, scope = for_command()
    with scope:
        exit_command(_run(options_from(**scenario), out_dir, rerun, max_output, as_json,
                          stop_request, parquet))


def _warn(message: str) -> None:
    click.echo(f"Warning: {message}", err=True)


def _run(options, out_dir, rerun, max_output, as_json, stop_request, parquet=False) -> int:
    import json

    from flexlink.orchestrator import rerun_process
    from flexlink.orchestrator.errors import ConfigError
    from flexlink.orchestrator.job import ResultsWriteError, roles_of, run_in_folder
    from flexlink.orchestrator.rerun_process import parse_rerun_mode
    from flexlink.orchestrator.run_folder import RunFolder
    from flexlink.orchestrator.scenario import UnusableEnvironmentError, simulation_for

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
    structure = options.structure_problems()
    problems += structure
    if problems and not structure:
        problems += _parameter_problems(options)
    if problems:
        fail("; ".join(problems) if len(problems) == 1 else str(ConfigError(problems)))
    try:
        RunFolder(out_dir)  # refused before anything runs: nothing is touched
        sim = simulation_for(options, warn=_warn)
    except ConfigError as exc:
        fail(str(exc))
    except UnusableEnvironmentError as exc:
        fail(str(exc), 1)
    roles = roles_of(sim.spec)
    try:
        outcome = run_in_folder(sim, out_dir, mode, url, stop=stop_request,
                                max_output=max_output, parquet=parquet)
    except ConfigError as exc:
        fail(str(exc))
    except (ResultsWriteError, OSError) as exc:
        fail(f"{exc}; the previous results in {out_dir} are unchanged", 1)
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


def _parameter_problems(options) -> list[str]:
    """The problems of the system and its parameters, checked with the bad options
    (step, stop, set-point) left at their defaults, so that one message says all."""
    from flexlink.orchestrator.errors import ConfigError
    from flexlink.orchestrator.scenario import simulation_for

    usable = options.with_values(step=None, stop=None, theta_d=None)
    try:
        simulation_for(usable)
    except ConfigError as exc:
        return exc.problems
    except Exception:  # noqa: BLE001 - the options' own problems are reported regardless
        return []
    return []


def _fmt(value, scale=1.0, unit="", digits=3) -> str:
    return "n/a" if value is None else f"{value * scale:.{digits}f} {unit}".rstrip()


def what_ran(summary: dict) -> list[str]:
    """The lines that say what ran: the header (controller, states, plant modes, sensor,
    observer kind, master, step), then one line per parameter an option set
    implicitly (``summary["implicit_parameters"]``)."""
    from flexlink.orchestrator.system import _toml_value

    def text(value) -> str:
        return "none" if value is None else str(value)

    lines = [f"ran: controller {text(summary.get('controller'))}, states "
             f"{text(summary.get('states'))}, plant modes {text(summary.get('plant_modes'))}, "
             f"sensor {text(summary.get('sensor'))}, observer "
             f"{text(summary.get('observer_kind'))}, design {text(summary.get('design'))}, "
             f"master {text(summary.get('master'))}, step {summary['step']:g} s"]
    bound = [(f"{b['parameter']} = {_toml_value(b['value'])}", b["bound_by"])
             for b in summary.get("implicit_parameters") or ()]
    width = max((len(setting) for setting, _ in bound), default=0)
    lines += [f"  {setting:<{width}}  (from {cause})" for setting, cause in bound]
    return lines


def settling_text(summary: dict) -> str:
    """The settling time, or why there is none: never settled, too short to tell, no
    set-point (:func:`~flexlink.orchestrator.metrics.settling_verdict`)."""
    from flexlink.orchestrator.metrics import NEVER_SETTLED, REST_FROM, TOO_SHORT

    verdict, end = summary.get("settling"), summary.get("final_time")
    if summary["settling_time"] is not None:
        return _fmt(summary["settling_time"], unit="s")
    if verdict == NEVER_SETTLED:
        return f"n/a: never settled (outside the 2 % band at the end, {end:g} s)"
    if verdict == TOO_SHORT:
        ends = "reached no point" if end is None else f"ends at {end:g} s"
        return f"n/a: too short to tell (the run {ends}, before {REST_FROM:g} s)"
    return "n/a (no set-point)"


def _print_summary(summary: dict, out_dir: Path, roles: dict) -> None:
    from flexlink.orchestrator.metrics import REST_FROM

    for line in what_ran(summary):
        click.echo(line)
    rows = [
        ("2 % settling time", settling_text(summary)),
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
