"""``flexlink plot``: the paper's panels for one run folder, as PNG files."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

__all__ = ["plot"]


@click.command("plot")
@click.argument("run_dir", metavar="RUN_DIR", type=click.Path(path_type=Path))
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None,
              help="Folder for the PNG files (default RUN_DIR-plots, beside the run: "
                   "the next run into RUN_DIR replaces that folder whole).")
def plot(run_dir: Path, out_dir: Path | None) -> None:
    """Draw the panels of the paper's figures from RUN_DIR's results.csv.

    Hub angle against theta_d, tip deflection and torque; with an observer, the
    estimated against the actual q21, theta_dot and q21_dot. Exits 2 when RUN_DIR
    holds no results.
    """
    from flexlink.paper.panels import plot_run
    from flexlink.paper.run_data import RunDataError, load_run

    try:
        run = load_run(run_dir)
    except RunDataError as exc:
        click.echo(f"Error: {exc}", err=True)
        sys.exit(2)
    target = out_dir if out_dir is not None else default_plot_folder(run_dir)
    try:
        written = plot_run(run, target)
    except OSError as exc:
        click.echo(f"Error: --out {str(target)!r}: cannot be written ({exc.strerror or exc})",
                   err=True)
        sys.exit(2)
    for path in written:
        click.echo(str(path))


def default_plot_folder(run_dir: Path) -> Path:
    """``RUN_DIR-plots`` beside the run folder.

    Not inside it: a run replaces its folder whole, and a folder holding files the
    run did not write is refused as ``--out`` (:mod:`flexlink.orchestrator.run_folder`).
    """
    run = Path(os.path.abspath(run_dir))
    return run.with_name(f"{run.name}-plots")
