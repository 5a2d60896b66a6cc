"""The robustness map's tables from a sweep folder: which points of the envelope hold.

Run: ``python studies/robustness.py SWEEP_DIR [--json]`` on the ``--out`` of
``flexlink sweep --config studies/robustness.toml`` (with the default design, with
``--design paper``, or with ``--grid design=paper,robust`` for both); prints a
Markdown table per design and loop (Young's modulus across, payload down) and the
counts. ``flexlink robustness`` runs the same sweep and writes these tables
(``map.md``) and the heat maps itself.

A point *holds* as :func:`flexlink.robustness.verdict` judges it: the run completes,
the hub angle settles in the 2 % band, and the arm is quiet at rest (rms tip
deflection <= 0.1 mm, rms torque <= 5 N m). Cells: settling time / peak torque / rms
torque at rest; ``V`` settles but vibrates, ``-`` never stays in the band,
``F instance`` that FMU failed.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from flexlink.robustness import RobustnessMap, map_table


def read_rows(folder: Path) -> list[dict]:
    with open(folder / "sweep.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path)
    parser.add_argument("--json", action="store_true", help="print the counts as JSON")
    args = parser.parse_args()
    if not (args.folder / "sweep.csv").is_file():
        sys.exit(f"{args.folder}: no sweep.csv (the study's --out)")
    # A sweep without a design axis ran one design: its --design, else the default.
    try:
        base = json.loads((args.folder / "sweep.json").read_text())["spec"]["base"]
        design = base.get("design") or "default design"
    except (OSError, ValueError, KeyError, TypeError):
        design = "default design"
    robustness = RobustnessMap.from_rows(read_rows(args.folder), design=design)
    if args.json:
        print(json.dumps({d: robustness.counts(d) for d in robustness.designs}))
        return
    print(map_table(robustness))


if __name__ == "__main__":
    main()
