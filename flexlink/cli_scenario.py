"""The scenario options shared by ``flexlink cosim run`` and ``flexlink sweep``.

:func:`scenario_options` adds them to a click command; :func:`options_from` turns
what click parsed into a :class:`~flexlink.orchestrator.scenario.ScenarioOptions`.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import click

from flexlink.designs import DEFAULT_DESIGN, DESIGNS, FALLBACK_DESIGN
from flexlink.orchestrator.scenario import ScenarioOptions
from flexlink.orchestrator.schedules import SCHEDULES
from flexlink.orchestrator.system import (
    CONTROLLERS,
    DEFAULT_SCENARIO,
    SENSOR_INSTANCE,
    SENSORS,
    STATE_SOURCES,
)

__all__ = ["scenario_options", "options_from", "fail", "SCENARIO_PARAMETERS"]

#: The keyword arguments :func:`scenario_options` gives the command.
SCENARIO_PARAMETERS = ("controller", "states", "plant_modes", "sensor", "step", "stop",
                       "theta_d", "master", "params", "config", "design", "fmi")


def fail(message: str, code: int = 2) -> None:
    """Print ``Error: message`` on stderr and exit with ``code``."""
    click.echo(f"Error: {message}", err=True)
    sys.exit(code)


def fail_on_problems(problems: list[str], out_dir: Path | None = None) -> None:
    """Exit 2 naming every problem, the ``--out`` folder's among them (a folder
    flexlink may not write into is refused before anything is planned or run); return
    when there is none."""
    from flexlink.orchestrator.errors import ConfigError
    from flexlink.orchestrator.run_folder import RunFolder

    problems = list(problems)
    if out_dir is not None:
        try:
            RunFolder(out_dir)
        except ConfigError as exc:
            problems.append(str(exc))
    if problems:
        fail(str(ConfigError(problems)) if len(problems) > 1 else problems[0])


def scenario_options(command: Callable) -> Callable:
    """Add ``--controller ... --config`` (the keyword arguments of
    :data:`SCENARIO_PARAMETERS`) to a click command."""
    decorators = [
        click.option("--controller", type=click.Choice(CONTROLLERS), default=None,
                     help=f"Controller FMU (preset; default {DEFAULT_SCENARIO.controller})."),
        click.option("--states", type=click.Choice(STATE_SOURCES), default=None,
                     help="Controller states from the observer or the plant "
                          f"(default {DEFAULT_SCENARIO.states})."),
        click.option("--plant-modes", type=click.Choice(["1", "2"]), default=None,
                     help=f"Elastic modes of the plant (default {DEFAULT_SCENARIO.plant_modes})."),
        click.option("--sensor", type=click.Choice(SENSORS), default=None,
                     help="What the observer measures: the plant's hub angle (ideal) or an "
                          f"encoder instance '{SENSOR_INSTANCE}' between them, its parameters "
                          f"through --param {SENSOR_INSTANCE}.NAME=VALUE (preset; default "
                          f"{DEFAULT_SCENARIO.sensor})."),
        click.option("--step", type=float, default=None,
                     help=f"Communication step [s] (default {DEFAULT_SCENARIO.step:g})."),
        click.option("--stop", type=float, default=None,
                     help=f"Stop time [s] (default {DEFAULT_SCENARIO.stop:g})."),
        click.option("--theta-d", type=float, default=None, help="Hub-angle set-point [rad]."),
        click.option("--master", type=click.Choice(list(SCHEDULES)),
                     default=DEFAULT_SCENARIO.master, show_default=True,
                     help="Master schedule: flexlink's Gauss-Seidel, the Jacobi schedule of "
                          "most other tools (with its validated parameter set), or "
                          "step-then-pass (each FMU steps, then passes its outputs on: "
                          "CoFmuPy's Gauss-Seidel)."),
        click.option("--design", type=click.Choice(list(DESIGNS)), default=None,
                     help="The controllers' and observer's constants: 'robust' holds over "
                          "E 0.8-1.2x and payload 0.25-2x, 'paper' is Chalhoub et al.'s "
                          f"(default: the --config file's design, else {DEFAULT_DESIGN} at "
                          f"1 ms on any master, {FALLBACK_DESIGN} at other steps)."),
        click.option("--param", "params", multiple=True, metavar="INSTANCE.NAME=VALUE",
                     help="Set a parameter of an instance (repeatable)."),
        click.option("--config", "config", type=click.Path(path_type=Path), default=None,
                     help="A system described in TOML (instead of a preset)."),
        click.option("--fmi", type=click.Choice(["2", "3"]), default="2", show_default=True,
                     help="FMI standard of flexlink's FMUs: 2 (FMI 2.0) or 3 (FMI 3.0 "
                          "co-simulation; the same tables and cores, the same results)."),
    ]
    for decorate in reversed(decorators):
        command = decorate(command)
    return command


def options_from(controller, states, plant_modes, step, stop, theta_d, master, params,
                 config, sensor=None, design=None, fmi="2", **_ignored) -> ScenarioOptions:
    """The parsed click values as :class:`ScenarioOptions`."""
    return ScenarioOptions(controller=controller, states=states,
                           plant_modes=int(plant_modes) if plant_modes else None,
                           sensor=sensor, step=step, stop=stop, theta_d=theta_d,
                           master=master, params=tuple(params), config=config, design=design,
                           fmi=int(fmi))
