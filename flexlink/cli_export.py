"""``flexlink export``: the FMUs, an SSP of the closed loop and reference runs for other tools."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import click

from flexlink.orchestrator.schedules import SCHEDULES
from flexlink.orchestrator.system import (
    CONTROLLERS,
    DEFAULT_SCENARIO,
    PLANT_MODES,
    SENSORS,
    STATE_SOURCES,
)

__all__ = ["export"]


def _fail(message: str, code: int = 2) -> None:
    click.echo(f"Error: {message}", err=True)
    sys.exit(code)


@click.command("export")
@click.argument("directory", type=click.Path(file_okay=False, path_type=Path), required=False)
@click.option("--master", type=click.Choice(list(SCHEDULES)), default="jacobi",
              show_default=True,
              help="The master schedule the SSP is for: jacobi (libcosim, fmpy's simulate_ssp, "
                   "most tools) or gauss-seidel (flexlink's own). Its parameter set validated "
                   "at --step is bound in the SSP.")
@click.option("--controller", type=click.Choice(CONTROLLERS), default=DEFAULT_SCENARIO.controller,
              show_default=True, help="Controller of the SSP's closed loop.")
@click.option("--states", type=click.Choice(STATE_SOURCES), default=DEFAULT_SCENARIO.states,
              show_default=True, help="Controller states from the observer or the plant.")
@click.option("--plant-modes", type=click.Choice([str(m) for m in PLANT_MODES]),
              default=str(DEFAULT_SCENARIO.plant_modes), show_default=True,
              help="Elastic modes of the plant.")
@click.option("--sensor", type=click.Choice(SENSORS), default=DEFAULT_SCENARIO.sensor,
              show_default=True,
              help="What the SSP's observer measures: the plant's hub angle, or an encoder "
                   "component 'sensor' between them (at the encoder FMU's defaults).")
@click.option("--step", type=float, default=DEFAULT_SCENARIO.step, show_default=True,
              help="Communication step of the SSP's experiment [s].")
@click.option("--stop", type=float, default=DEFAULT_SCENARIO.stop, show_default=True,
              help="Stop time of the SSP's experiment [s].")
@click.option("--force", is_flag=True,
              help="Write even when no parameter set is validated for --master at --step, or "
                   "when DIRECTORY holds files flexlink export did not write (files of the "
                   "same name are replaced, with a warning; the others are kept).")
@click.option("--fmi", type=click.Choice(["2", "3"]), default="2", show_default=True,
              help="FMI standard of the FMUs: 2 (with the SSP package) or 3 (FMI 3.0 "
                   "co-simulation FMUs and their reference runs; no SSP, see the README).")
@click.option("--host-env", is_flag=True,
              help="Print the FLEXLINK_LIBPYTHON and PYTHONPATH lines that make a non-Python "
                   "host use this Python for the FMUs (optional: each FMU records the Python "
                   "that built it), and exit.")
def export(directory: Path | None, master: str, controller: str, states: str, plant_modes: str,
           sensor: str, step: float, stop: float, force: bool, fmi: str,
           host_env: bool) -> None:
    """Write the FMUs, an SSP package of the closed loop and reference runs into DIRECTORY.

    Refuses (exit 2, nothing written) a --master and --step with no validated parameter
    set, and a DIRECTORY that holds files it did not write, unless --force.
    """
    from flexlink.export import host_environment

    if host_env:
        try:
            lines = host_environment()
        except RuntimeError as exc:
            _fail(str(exc), 1)
        for line in lines:
            click.echo(line)
        return
    if directory is None:
        raise click.UsageError("missing argument DIRECTORY (or use --host-env)")
    from flexlink.export.bundle import (
        ExportRefusedError,
        OverwriteWarning,
        UnvalidatedExportWarning,
        export_preset,
    )
    from flexlink.orchestrator.errors import ConfigError

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            written = export_preset(directory, master=master, controller=controller,
                                    states=states, plant_modes=int(plant_modes), sensor=sensor,
                                    step=step, stop=stop, force=force, fmi=int(fmi))
        except ConfigError as exc:
            _fail("; ".join(exc.problems))
        except ExportRefusedError as exc:
            _fail("\n  ".join(["refused, nothing written:", *exc.problems]))
        except OSError as exc:
            where = exc.filename or directory
            _fail(f"DIRECTORY {str(directory)!r}: {where} cannot be written "
                  f"({exc.strerror or exc}); what was written is listed in its "
                  "flexlink-export.sha256, and the next export into it replaces it")
    for w in caught:
        if issubclass(w.category, (UnvalidatedExportWarning, OverwriteWarning)):
            click.echo(f"Warning: {w.message}", err=True)
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    for name, path in written.items():
        click.echo(f"{name}: {path}")
