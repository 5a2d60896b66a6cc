"""The ``flexlink`` command line."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import click

__all__ = ["main", "LazyGroup"]


class LazyGroup(click.Group):
    """A click group whose commands named in ``lazy_commands`` are imported when used.

    Each command's module is imported only when that command runs (or is listed by
    ``--help``): a ``cosim run`` does not pay for the imports of ``robustness``,
    ``sweep`` or ``export``.

    Parameters
    ----------
    lazy_commands : mapping of str to str
        Command name -> ``"module:attribute"`` of its :class:`click.Command`.
    """

    def __init__(self, *args, lazy_commands: dict[str, str] | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.lazy_commands = dict(lazy_commands or {})

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *self.lazy_commands})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in self.lazy_commands and cmd_name not in self.commands:
            module, attribute = self.lazy_commands[cmd_name].split(":")
            self.add_command(getattr(importlib.import_module(module), attribute), cmd_name)
        return super().get_command(ctx, cmd_name)

    def resolve_all(self) -> None:
        """Import every lazy command (for tools that read :attr:`commands`: the docs)."""
        for name in self.lazy_commands:
            self.get_command(click.Context(self), name)
        for command in self.commands.values():
            if isinstance(command, LazyGroup):
                command.resolve_all()


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]},
             lazy_commands={"export": "flexlink.cli_export:export",
                            "sweep": "flexlink.cli_sweep:sweep",
                            "plot": "flexlink.cli_plot:plot",
                            "paper": "flexlink.cli_paper:paper",
                            "robustness": "flexlink.cli_robustness:robustness"})
@click.version_option(package_name="flexlink")
def main() -> None:
    """FMI co-simulation of a single-link flexible robot arm (Chalhoub et al. 2006)."""


@main.group(cls=LazyGroup, lazy_commands={"check": "flexlink.cli_check:check"})
def fmus() -> None:
    """Build and inspect flexlink's FMUs."""


@fmus.command("build")
@click.argument("names", nargs=-1)
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("build/fmus"), show_default=True, help="Destination folder.")
@click.option("--fmi", type=click.Choice(["2", "3"]), default="2", show_default=True,
              help="FMI standard of the FMUs: 2 (FMI 2.0) or 3 (FMI 3.0 co-simulation).")
def fmus_build(names: tuple[str, ...], out_dir: Path, fmi: str) -> None:
    """Build the FMUs NAMES (all by default) into OUT, reproducibly from the sources.

    The FMI 2.0 and FMI 3.0 FMUs are built from the same variable tables and cores,
    and have the same file names: build them into different folders.
    """
    from flexlink.fmus.build import FMU_SPECS, build_all

    unknown = [n for n in names if n not in FMU_SPECS]
    if unknown:
        raise click.BadParameter(
            f"unknown FMU(s) {', '.join(unknown)}; allowed: {', '.join(sorted(FMU_SPECS))}",
            param_hint="NAMES",
        )
    for name, path in build_all(out_dir, list(names) or None, int(fmi)).items():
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
    # no time stamp on the torque (-1): held over the step it is given for
    signals = np.array([(t, paper_like_torque(t), -1.0) for t in times],
                       dtype=[("time", float), ("tau", float), ("tau_time", float)])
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


cosim.add_command(__import__("flexlink.cli_cosim", fromlist=["cosim_run"]).cosim_run)  # run


@main.command("view")
@click.argument("run", type=click.Path(path_type=Path))
def view(run: Path) -> None:
    """Open a saved run (its folder or its .rrd file) in the Rerun viewer.

    The recording is read through first (exit 2 when it is not a whole Rerun
    recording); then the viewer runs until its window is closed, and a viewer that
    fails (no display, say) is exit 1 with its error.
    """
    import shutil
    import subprocess
    import tempfile

    path = run / "run.rrd" if run.is_dir() else run
    if not path.is_file():
        _fail(f"RUN {str(run)!r}: no run.rrd there (was the run made with --rerun off?)")
    problem = _recording_problem(path)
    if problem:
        _fail(f"RUN {str(run)!r}: {path} is not a readable Rerun recording ({problem})")
    exe = shutil.which("rerun")
    if exe is None:
        _fail("the Rerun viewer ('rerun', from rerun-sdk) is not on PATH", 1)
    with tempfile.TemporaryFile("w+", errors="replace") as log:  # a pipe could fill up
        code = subprocess.run([exe, str(path)], stdout=log, stderr=subprocess.STDOUT).returncode
        if code != 0:
            log.seek(0)
            lines = [line.strip() for line in log.read().splitlines() if line.strip()]
            errors = [line for line in lines if "error" in line.lower()]
            _fail(f"the Rerun viewer exited with status {code}: "
                  f"{(errors or lines or ['no message'])[-1]}", 1)


def _recording_problem(path: Path) -> str | None:
    """Why ``path`` is not a whole Rerun recording (``None`` when it is)."""
    import warnings

    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a truncated file's warning: its error follows
            reader = RrdReader(path)
            if not reader.recordings():
                return "it holds no recording"
            for _chunk in reader.stream():
                pass
    except (RuntimeError, ValueError, OSError) as exc:
        return str(exc)
    return None



if __name__ == "__main__":  # ``python -m flexlink.cli``: the same as the console script
    from flexlink.entry import main as entry_main

    entry_main()
