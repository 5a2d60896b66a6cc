"""``flexlink sweep``: many co-simulations on Dask, one row per point.

The whole sweep is checked before anything is submitted, every problem at once
(exit 2): the axes, the options, and every point's system as ``cosim run``
checks it (parameters against the FMUs' declared types and ranges). Then the
points run on a local cluster of worker processes (or the cluster at
``--scheduler``) and ``--out`` is written as a unit. Exit code: 0 when every
point has its row (``complete`` or ``failed``: a diverging point is a result), 1
when some point could not run (status ``error``), 130 / 143 / 129 when a signal
stopped the sweep (the rows so far are written; ``--resume`` goes on from them).

Bounds: a sweep of more than 100,000 points is refused before any is drawn
(``--max-points`` raises it), and a signal while the points are checked exits at
once with nothing written. ``--scheduler`` must answer as a Dask scheduler within
``--connect-timeout`` (10 s; else exit 2 naming the address); the points left get
``error`` rows once the cluster has had no worker, or its scheduler no answer, for
``--cluster-timeout`` (60 s).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import click

from flexlink.cli_scenario import (
    SCENARIO_PARAMETERS,
    fail,
    fail_on_problems,
    options_from,
    scenario_options,
)

__all__ = ["sweep"]

#: Rows printed as a table at the end (more: only the totals).
_TABLE_ROWS = 60
#: From this many points on, checking them is announced (it takes about 0.5 ms a point).
_ANNOUNCED_POINTS = 1000


def _spec_from(ctx: click.Context, scenario: dict, grid, samples, seed, max_points: int):
    """The sweep spec from ``--config`` (its ``[sweep]`` table and system) and the
    command line (which wins), and every problem found reading them."""
    from flexlink.orchestrator.errors import ConfigError
    from flexlink.orchestrator.sweep.spec import SweepSpec, parse_axis, sweep_from_table
    from flexlink.orchestrator.system import read_toml

    problems: list[str] = []
    cli = options_from(**scenario)
    config = scenario["config"]
    base, axes, file_samples, file_seed = cli, [], None, 0
    if config is not None:
        data = read_toml(config, "a sweep")
        table = data.pop("sweep", {})
        system = data if data else None
        base, axes, file_samples, file_seed, found = sweep_from_table(
            table, system=system, config=config if system is not None else None,
            max_points=max_points)
        problems += found
        given = {name: value for name, value in scenario.items()
                 if name not in ("params", "config", "master", "fmi") and value is not None}
        # options with a default: the file's value stands unless the command line gives one
        for name in ("master", "fmi"):
            if ctx.get_parameter_source(name) is click.core.ParameterSource.COMMANDLINE:
                given[name] = int(scenario[name]) if name == "fmi" else scenario[name]
        if "plant_modes" in given:
            given["plant_modes"] = int(given["plant_modes"])
        base = base.with_values(params=base.params + tuple(scenario["params"]), **given)
    given_axes: dict[str, str] = {}
    for text in grid:
        try:
            axis = parse_axis(text, max_points)
        except ConfigError as exc:
            problems.extend(exc.problems)
            continue
        if axis.name in given_axes:
            problems.append(f"--grid {text!r}: the axis {axis.name} is given twice (first "
                            f"as --grid {given_axes[axis.name]!r}); give each axis once, "
                            "with all its values")
            continue
        given_axes[axis.name] = text
        axes = [a for a in axes if a.name != axis.name] + [axis]  # over the file's axis
    if samples is None:
        samples = file_samples
    if seed is None:
        seed = file_seed
    elif samples is None:
        problems.append("--seed without --samples: the grid has no random draws")
    return SweepSpec(base, tuple(axes), samples, seed), problems


@click.command("sweep")
@scenario_options
@click.option("--grid", "grid", multiple=True, metavar="NAME=V1,V2,...|NAME=START:STOP:COUNT",
              help="An axis: INSTANCE.PARAMETER, step, stop, master, controller, states or "
                   "plant_modes, with a list of values or a range (repeatable: the product).")
@click.option("--samples", type=int, default=None,
              help="Draw this many random points inside the axes' ranges instead of the grid.")
@click.option("--seed", type=int, default=None, help="Seed of --samples (default 0).")
@click.option("--max-points", type=int, default=None, metavar="N",
              help="Allow a sweep of more than 100,000 points (each is checked before "
                   "anything runs).")
@click.option("--workers", type=int, default=None,
              help="Worker processes of the local cluster (default: the number of cores).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Submit to an existing Dask cluster (e.g. tcp://host:8786).")
@click.option("--connect-timeout", type=float, default=None, metavar="SECONDS",
              help="With --scheduler: refuse a scheduler that does not answer within this "
                   "time (default 10).")
@click.option("--cluster-timeout", type=float, default=None, metavar="SECONDS",
              help="Give the points left error rows once the cluster has had no worker, or "
                   "its scheduler no answer, for this long (default 60).")
@click.option("--out", "out_dir", type=click.Path(path_type=Path),
              default=Path("runs/sweep"), show_default=True, help="Output folder.")
@click.option("--resume", is_flag=True,
              help="Skip the points that already have a row in --out (same spec).")
@click.option("--keep-runs", is_flag=True,
              help="Keep each point's run folder (config.toml, results.csv, summary.json) "
                   "in OUT/runs/.")
@click.option("--max-output", type=float, default=None,
              help="With --keep-runs: refuse a sweep whose kept runs would exceed this many "
                   "bytes (default 2e9).")
@click.option("--json", "as_json", is_flag=True, help="Print sweep.json as one JSON object.")
@click.option("--dry-run", is_flag=True,
              help="Check the whole sweep and list its points; run nothing.")
@click.pass_context
def sweep(ctx, **options) -> None:
    """Run a set of co-simulations (the product of --grid axes, or --samples random
    points) on Dask and write one row per point into OUT/sweep.csv."""
    from flexlink.orchestrator.stopping import exit_command, for_command

    scenario = {name: options.pop(name) for name in SCENARIO_PARAMETERS}
    stop_request, scope = for_command()
    with scope:
        exit_command(_sweep(ctx, scenario=scenario, stop_request=stop_request, **options))


def _sweep(ctx, *, grid, samples, seed, max_points, workers, scheduler, connect_timeout,
           cluster_timeout, out_dir, resume, keep_runs, max_output, as_json, dry_run, scenario,
           stop_request) -> int:

    from flexlink.cli_cosim import MAX_OUTPUT, output_size, size_problem
    from flexlink.orchestrator.errors import ConfigError
    from flexlink.orchestrator.scenario import UnusableEnvironmentError
    from flexlink.orchestrator.stopping import exit_code_for
    from flexlink.orchestrator.sweep import MAX_POINTS, SweepStopped, plan_sweep, run_sweep
    from flexlink.orchestrator.sweep.cluster import CLUSTER_TIMEOUT, CONNECT_TIMEOUT

    problems: list[str] = []
    if max_points is not None and max_points < 1:
        problems.append(f"--max-points {max_points}: must be at least 1")
    bound = MAX_POINTS if max_points is None or max_points < 1 else max_points
    try:
        spec, found = _spec_from(ctx, scenario, grid, samples, seed, bound)
    except ConfigError as exc:
        fail(str(exc))
    problems += found
    if workers is not None and workers < 1:
        problems.append(f"--workers {workers}: must be at least 1")
    if workers is not None and scheduler is not None:
        problems.append("--workers sets the local cluster's size; with --scheduler the "
                        "cluster's own workers run the points: give one of them")
    if scheduler is not None and not scheduler.strip():
        problems.append("--scheduler '': give the scheduler's address (tcp://host:8786)")
    if connect_timeout is not None and scheduler is None:
        problems.append("--connect-timeout bounds reaching --scheduler: it needs --scheduler")
    timeouts = {}
    for option, value, default in (("--connect-timeout", connect_timeout, CONNECT_TIMEOUT),
                                   ("--cluster-timeout", cluster_timeout, CLUSTER_TIMEOUT)):
        if value is not None and not (math.isfinite(value) and 0 < value <= 86400):
            problems.append(f"{option} {value!r}: must be a number of seconds in (0, 86400]")
        timeouts[option] = default if value is None else value
    if max_output is not None and not keep_runs:
        problems.append("--max-output bounds the kept run folders: it needs --keep-runs")
    limit = MAX_OUTPUT if max_output is None else max_output
    if not (math.isfinite(limit) and limit > 0):
        problems.append(f"--max-output {max_output!r}: must be a positive number of bytes")
    problems = (spec.problems(require_axes=not found, max_points=bound) + spec.base.problems()
                + problems)
    fail_on_problems(problems, None if dry_run else out_dir)
    if spec.count() >= _ANNOUNCED_POINTS:
        click.echo(f"checking {spec.count():,} points before anything runs", err=True)
    try:
        plan = plan_sweep(spec, stop=stop_request, max_points=bound)
    except SweepStopped as stopped:
        click.echo(f"{stop_request.name} while checking the points ({stopped.checked:,} of "
                   f"{spec.count():,} checked): nothing was run or written", err=True)
        return exit_code_for(stopped.signum)
    except ConfigError as exc:
        fail(str(exc))
    except UnusableEnvironmentError as exc:
        fail(str(exc), 1)
    for warning in plan.warnings:
        click.echo(f"Warning: {warning}", err=True)
    if keep_runs:
        estimate = sum(output_size(t.points, t.columns, False) for t in plan.tasks)
        size = size_problem(estimate, limit, Path(out_dir), f"{len(plan.tasks)} kept runs")
        if size:
            fail(size)
    if dry_run:
        from flexlink.orchestrator.sweep.plan import describe_point

        for task in plan.tasks:
            if stop_request:
                return exit_code_for(stop_request.signum)
            click.echo(f"{task.index}: {describe_point(task.values)} ({task.points:,} "
                       "communication points)")
        click.echo(f"{len(plan.tasks)} points checked; nothing run")
        return 0
    if stop_request:
        click.echo(f"{stop_request.name} before any point ran: {out_dir} is unchanged",
                   err=True)
        return exit_code_for(stop_request.signum)
    try:
        result = run_sweep(plan, out=out_dir, workers=workers, scheduler=scheduler,
                           resume=resume, keep_runs=keep_runs, stop=stop_request,
                           progress=sys.stderr, connect_timeout=timeouts["--connect-timeout"],
                           cluster_timeout=timeouts["--cluster-timeout"])
    except ConfigError as exc:
        fail(f"{exc}; {out_dir} is unchanged")
    except OSError as exc:
        fail(f"could not write the sweep into {out_dir}: {exc}; the previous contents are "
             "unchanged", 1)
    if as_json:
        click.echo((Path(out_dir) / "sweep.json").read_text().strip())
    else:
        _print_result(result, Path(out_dir))
    if result.stop_signal is not None:
        t = result.totals
        click.echo(f"{result.status} by {stop_request.name}: {t['rows']} of {t['points']} "
                   f"points in {out_dir}; --resume runs the other {t['not_run']}", err=True)
        return exit_code_for(result.stop_signal)
    return 1 if result.totals["error"] else 0


def _number(value, scale=1.0, digits=3) -> str:
    return "" if not isinstance(value, (int, float)) else f"{value * scale:.{digits}f}"


def _print_result(result, out_dir: Path) -> None:
    axes = result.spec.names
    if len(result.rows) <= _TABLE_ROWS:
        header = ["point", *axes, "status", "settling [s]", "max |tip| [mm]",
                  "max |torque| [N m]", "wall [s]"]
        lines = []
        for row in result.rows:
            m = row.metrics
            lines.append([str(row.index), *(_value(row.values[a]) for a in axes), row.status,
                          _number(m["settling_time"]),
                          _number(m["max_abs_tip_deflection"], 1e3, 2),
                          _number(m["max_abs_torque"], digits=1),
                          _number(row.wall_time, digits=2)])
        widths = [max(len(h), *(len(line[i]) for line in lines)) if lines else len(h)
                  for i, h in enumerate(header)]
        click.echo("  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)))
        for line in lines:
            click.echo("  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)))
    t = result.totals
    parts = [f"{t['complete']} complete", f"{t['failed']} failed"]
    if t["error"]:
        parts.append(f"{t['error']} could not run")
    if t["resumed"]:
        parts.append(f"{t['resumed']} resumed")
    if t["not_run"]:
        parts.append(f"{t['not_run']} not run")
    click.echo(f"{t['points']} points: {', '.join(parts)}; {t['wall_time']:.1f} s on "
               f"{result.environment['cluster']}")
    for row in result.rows:
        if row.status == "error":
            click.echo(f"point {row.index}: {row.error}", err=True)
    click.echo(f"results in {out_dir}")


def _value(value) -> str:
    return value if isinstance(value, str) else repr(value)
