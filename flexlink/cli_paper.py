"""``flexlink paper``: the paper's results section reproduced (runs, Figs. 2-14, report)."""

from __future__ import annotations

import sys
from pathlib import Path

import click

__all__ = ["paper"]


@click.command("paper")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("runs/paper"), show_default=True,
              help="Folder for report.md, the figures and the runs.")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run the cases on the Dask cluster of this scheduler (tcp://HOST:PORT) "
                   "instead of a local cluster of worker processes.")
def paper(out_dir: Path, scheduler: str | None) -> None:
    """Reproduce the paper's section 5: its eight closed loops (CSMC/FSMC, observer/true
    states, one-/two-mode plant; 1 ms, 5 s), one PNG per figure (Figs. 2-14) and
    report.md, the paper's printed numbers beside flexlink's.

    The cases run as one sweep (OUT/sweep: sweep.csv, sweep.json, each case's run
    folder). Exit status: 0 when every case completed, 1 when one failed (the report
    says which), 2 for a bad option (an unreachable scheduler, an --out in use), 130
    after Ctrl-C (the finished runs stay in OUT/sweep).
    """
    from flexlink.orchestrator.stopping import for_command
    from flexlink.paper.cases import print_progress
    from flexlink.paper.reproduce import reproduce

    # Signals are noted, never raised inside an FMU: the run in progress ends at its
    # next step with its folder written, and no further case starts.
    request, scope = for_command()
    try:
        with scope:
            result = reproduce(out_dir, scheduler=scheduler, progress=print_progress,
                               stop_request=request)
    except ValueError as exc:  # ConfigError: --out unwritable or busy, the scheduler
        click.echo(f"Error: {exc}", err=True)
        sys.exit(2)
    except OSError as exc:
        click.echo(f"Error: --out {str(out_dir)!r}: cannot be written ({exc.strerror or exc})",
                   err=True)
        sys.exit(1)
    if result.interrupted:
        done = sum(r.status == "complete" for r in result.ran)
        click.echo(f"{request.name or 'interrupted'}: {done} of 8 cases complete in "
                   f"{out_dir / 'sweep'}; no report written", err=True)
        sys.exit(128 + (request.signum or 2))
    click.echo(f"{len(result.figures)} figures and {result.report}")
    if request:  # a signal while the figures were drawn: they and the report are finished
        click.echo(f"{request.name}: received while the report was written; it is complete",
                   err=True)
        sys.exit(128 + request.signum)
    if not result.complete:
        failed = ", ".join(r.case.name for r in result.ran if r.status != "complete")
        click.echo(f"Error: case(s) {failed} did not complete; see their summary.json",
                   err=True)
        sys.exit(1)
