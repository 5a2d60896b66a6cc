"""``flexlink robustness``: the robustness map over the uncertainty envelope."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import click

from flexlink.cli_scenario import fail, fail_on_problems
from flexlink.designs import DEFAULT_ENVELOPE, DESIGNS
from flexlink.orchestrator.schedules import SCHEDULES
from flexlink.orchestrator.system import CONTROLLERS, STATE_SOURCES
from flexlink.robustness import GRID_POINTS, LOOPS

__all__ = ["robustness"]


def _points(texts: tuple[str, ...], problems: list[str]) -> dict[str, int]:
    """``--points NAME=N`` as ``{name: N}``, every bad one a problem."""
    points: dict[str, int] = {}
    for text in texts:
        name, sep, count = text.partition("=")
        name = name.strip()
        if not sep or name not in DEFAULT_ENVELOPE.factors:
            problems.append(f"--points {text!r}: expected NAME=N with NAME one of "
                            f"{', '.join(DEFAULT_ENVELOPE.factors)}")
            continue
        try:
            value = int(count)
        except ValueError:
            value = 0
        if not 1 <= value <= 50:
            problems.append(f"--points {text!r}: N must be a whole number from 1 to 50")
            continue
        points[name] = value
    return points


@click.command("robustness")
@click.option("--design", "designs", type=click.Choice(list(DESIGNS)), multiple=True,
              help="A design to map (repeatable; default: every design, side by side).")
@click.option("--controller", "controllers", type=click.Choice(CONTROLLERS), multiple=True,
              help="A controller to map (repeatable; default: both).")
@click.option("--states", "states", type=click.Choice(STATE_SOURCES), multiple=True,
              help="A state source to map (repeatable; default: both).")
@click.option("--points", "points", multiple=True, metavar="NAME=N",
              help="Grid points across the envelope of youngs_modulus (default "
                   f"{GRID_POINTS['youngs_modulus']}) or payload_mass (default "
                   f"{GRID_POINTS['payload_mass']}); repeatable.")
@click.option("--master", type=click.Choice(list(SCHEDULES)), default=None,
              help="Master schedule (default gauss-seidel).")
@click.option("--step", type=float, default=None, help="Communication step [s] (default 0.001).")
@click.option("--stop", type=float, default=None,
              help="Stop time [s] (default 5; the rest window starts at 3.5 s).")
@click.option("--plant-modes", type=click.Choice(["1", "2"]), default=None,
              help="Elastic modes of the plant (default 2).")
@click.option("--workers", type=int, default=None,
              help="Worker processes of the local cluster (default: the number of cores).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run the points on the Dask cluster of this scheduler (tcp://host:8786).")
@click.option("--out", "out_dir", type=click.Path(path_type=Path),
              default=Path("runs/robustness"), show_default=True, help="Output folder.")
@click.option("--resume", is_flag=True,
              help="Skip the points that already have a row in --out (same map).")
def robustness(designs, controllers, states, points, master, step, stop, plant_modes,
               workers, scheduler, out_dir, resume) -> None:
    """Map which points of the uncertainty envelope hold, per loop and design.

    Sweeps Young's modulus (0.8-1.2x 71.70 GPa) and payload (0.25-2x 3.405 kg)
    for the CSMC and the FSMC on true states and on the observer's estimates,
    with every design (80 points a design by default), and writes OUT as a unit:
    sweep.csv and sweep.json (as flexlink sweep), map.md (a table per design and
    loop), map.json (the counts) and one PNG heat map per metric (settling time,
    peak torque, rms torque at rest; loops down, designs side by side).

    A point holds when its run completes, settles in the 2 % band and is quiet at
    rest (rms tip deflection <= 0.1 mm, rms torque <= 5 N m). Exit status: 0 when
    every point has its row, 1 when some point could not run, 2 for bad options,
    130 / 143 / 129 after a signal (the map of the rows so far is written;
    --resume goes on from them).
    """
    from flexlink.orchestrator.stopping import exit_command, for_command

    stop_request, scope = for_command()
    with scope:
        exit_command(_robustness(
            designs=designs or tuple(sorted(DESIGNS)), controllers=controllers or CONTROLLERS,
            states=states or STATE_SOURCES, points=points, master=master, step=step,
            stop=stop, plant_modes=int(plant_modes) if plant_modes else None,
            workers=workers, scheduler=scheduler, out_dir=out_dir, resume=resume,
            stop_request=stop_request))


def _robustness(*, designs, controllers, states, points, master, step, stop, plant_modes,
                workers, scheduler, out_dir, resume, stop_request) -> int:
    from flexlink.orchestrator.errors import ConfigError
    from flexlink.orchestrator.metrics import REST_FROM
    from flexlink.orchestrator.scenario import UnusableEnvironmentError
    from flexlink.orchestrator.stopping import exit_code_for
    from flexlink.orchestrator.sweep import SweepStopped, plan_sweep
    from flexlink.robustness import loop_label, loop_name, map_spec, run_map

    problems: list[str] = []
    counts = _points(points, problems)
    if workers is not None and workers < 1:
        problems.append(f"--workers {workers}: must be at least 1")
    if workers is not None and scheduler is not None:
        problems.append("--workers sets the local cluster's size; with --scheduler the "
                        "cluster's own workers run the points: give one of them")
    for option, value in (("--step", step), ("--stop", stop)):
        if value is not None and not (math.isfinite(value) and value > 0):
            problems.append(f"{option} {value!r}: must be a finite number > 0 [s]")
    loops = [loop for loop in LOOPS if loop[0] in controllers and loop[1] in states]
    designs = tuple(dict.fromkeys(designs))
    spec, _ = map_spec(designs, loops, counts, master=master, step=step, stop=stop,
                       plant_modes=plant_modes)
    fail_on_problems(problems + spec.problems() + spec.base.problems(), out_dir)
    if stop is not None and stop < REST_FROM:
        click.echo(f"Warning: --stop {stop:g} ends before the rest window ({REST_FROM:g} s "
                   "on): no point can hold", err=True)
    try:
        plan = plan_sweep(spec, stop=stop_request)
    except SweepStopped:
        click.echo(f"{stop_request.name} while checking the points: nothing was run or "
                   "written", err=True)
        return exit_code_for(stop_request.signum)
    except ConfigError as exc:
        fail(str(exc))
    except UnusableEnvironmentError as exc:
        fail(str(exc), 1)
    try:
        made = run_map(out_dir, designs=designs, loops=loops, points=counts, master=master,
                       step=step, stop=stop, plant_modes=plant_modes, workers=workers,
                       scheduler=scheduler, resume=resume, stop_request=stop_request,
                       progress=sys.stderr, plan=plan,
                       warn=lambda w: click.echo(f"Warning: {w}", err=True))
    except ConfigError as exc:
        fail(f"{exc}; {out_dir} is unchanged")
    except OSError as exc:
        fail(f"could not write the map into {out_dir}: {exc}; the previous contents are "
             "unchanged", 1)
    result, robustness = made.sweep, made.map
    tallies = {d: robustness.counts(d) for d in designs}
    per_loop = len(robustness.youngs_modulus) * len(robustness.payload_mass)
    lines = [["points that hold", *designs]]
    lines += [[loop_label(loop), *(f"{tallies[d]['per_loop_hold'][loop_name(loop)]} of "
                                   f"{per_loop}" for d in designs)] for loop in loops]
    lines.append(["all", *(f"{tallies[d]['hold']} of {tallies[d]['points']}" for d in designs)])
    widths = [max(len(line[i]) for line in lines) for i in range(len(lines[0]))]
    for line in lines:
        click.echo("  ".join([line[0].ljust(widths[0]),
                              *(c.rjust(w) for c, w in zip(line[1:], widths[1:], strict=True))]))
    t = result.totals
    click.echo(f"{t['points']} points in {t['wall_time']:.1f} s on "
               f"{result.environment['cluster']}; map in {out_dir / 'map.md'}")
    for row in result.rows:
        if row.status == "error":
            click.echo(f"point {row.index}: {row.error}", err=True)
    if result.stop_signal is not None:
        click.echo(f"{result.status} by {stop_request.name}: {t['rows']} of {t['points']} "
                   f"points in {out_dir} (the others are n/r in the map); --resume runs the "
                   f"other {t['not_run']}", err=True)
        return exit_code_for(result.stop_signal)
    if stop_request:  # noted while the map was drawn: it and the folder are whole
        click.echo(f"{stop_request.name}: received while the map was written; it is "
                   "complete", err=True)
        return exit_code_for(stop_request.signum)
    return 1 if t["error"] else 0
