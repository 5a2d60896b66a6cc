"""``flexlink fmus check``: the FMI 2.0 and 3.0 compliance suite on the command line."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

__all__ = ["check"]


@click.command("check")
@click.argument("fmus", nargs=-1, metavar="[FMU ...]")
@click.option("--json", "as_json", is_flag=True, help="Print the results as one JSON object.")
@click.option("--ref-dir", type=click.Path(file_okay=False, exists=True, path_type=Path),
              default=None,
              help="Folder with <Model>_in.csv, <Model>_ref.csv, <Model>_ref.opt in the FMI "
                   "cross-check layout and convention (outputs recorded after each doStep, as "
                   "flexlink export writes them); the reference-run check is skipped without "
                   "it.")
@click.option("--cycles", type=click.IntRange(1, 100000), default=40, show_default=True,
              help="Instantiate/free cycles of the 'repeated' (memory) check.")
@click.option("--fmi", type=click.Choice(["2", "3"]), default="2", show_default=True,
              help="FMI standard of flexlink's FMUs named by key (an .fmu file is checked in "
                   "its own standard).")
def check(fmus: tuple[str, ...], as_json: bool, ref_dir: Path | None, cycles: int,
          fmi: str) -> None:
    """Check FMI 2.0 or 3.0 co-simulation FMUs: all of flexlink's by default.

    FMU is a path to a .fmu file or the name of one of flexlink's FMUs (plant, csmc,
    fsmc, observer, kalman_observer, encoder; built on demand, for --fmi). Exits with
    status 1 when any check fails.
    """
    from flexlink.compliance import check_fmus, format_table
    from flexlink.fmus.build import FMU_SPECS, cached_fmu

    chosen: dict[str, Path] = {}
    for item in fmus or tuple(FMU_SPECS):
        if item in FMU_SPECS:
            chosen[item] = cached_fmu(item) if fmi == "2" else cached_fmu(item, fmi=3)
        elif Path(item).is_file():
            chosen[item] = Path(item)
        else:
            raise click.BadParameter(
                f"{item!r} is neither an .fmu file nor one of {', '.join(sorted(FMU_SPECS))}",
                param_hint="FMU")
    reports = check_fmus(chosen, ref_dir=ref_dir, cycles=cycles)
    passed = all(r.passed for r in reports)
    if as_json:
        click.echo(json.dumps({"passed": passed, "fmus": [r.to_dict() for r in reports]},
                              indent=2))
    else:
        click.echo(format_table(reports))
    sys.exit(0 if passed else 1)
