"""``flexlink export``: the FMUs, an SSP of the closed loop and reference runs for other tools."""

from __future__ import annotations

import math
from pathlib import Path

import click

from flexlink.orchestrator.system import CONTROLLERS, STATE_SOURCES

__all__ = ["export"]


@click.command("export")
@click.argument("directory", type=click.Path(file_okay=False, path_type=Path), required=False)
@click.option("--controller", type=click.Choice(CONTROLLERS), default="fsmc",
              show_default=True, help="Controller of the SSP's closed loop.")
@click.option("--states", type=click.Choice(STATE_SOURCES), default="observer",
              show_default=True, help="Controller states from the observer or the plant.")
@click.option("--plant-modes", type=click.Choice(["1", "2"]), default="2", show_default=True,
              help="Elastic modes of the plant.")
@click.option("--step", type=float, default=1e-3, show_default=True,
              help="Communication step of the SSP's experiment [s].")
@click.option("--stop", type=float, default=5.0, show_default=True,
              help="Stop time of the SSP's experiment [s].")
@click.option("--host-env", is_flag=True,
              help="Print the LD_PRELOAD and PYTHONPATH lines a non-Python host needs, and exit.")
def export(directory: Path | None, controller: str, states: str, plant_modes: str, step: float,
           stop: float, host_env: bool) -> None:
    """Write the four FMUs, an SSP package of the closed loop and reference runs into DIRECTORY."""
    from flexlink.export import host_environment, write_export

    if host_env:
        for line in host_environment():
            click.echo(line)
        return
    if directory is None:
        raise click.UsageError("missing argument DIRECTORY (or use --host-env)")
    if not (math.isfinite(step) and step > 0):
        raise click.BadParameter(f"{step!r}: must be finite and > 0", param_hint="--step")
    if not (math.isfinite(stop) and stop >= step):
        raise click.BadParameter(f"{stop!r}: must be finite and >= --step", param_hint="--stop")
    from flexlink.orchestrator.system import preset

    spec = preset(controller, states, int(plant_modes), step, stop)
    written = write_export(directory, spec)
    for name, path in written.items():
        click.echo(f"{name}: {path}")
