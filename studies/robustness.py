"""The robustness map: which points of the envelope hold, per loop, from a sweep folder.

Run: ``python studies/robustness.py SWEEP_DIR [--json]`` (the ``--out`` of
``flexlink sweep --config studies/robustness.toml``, with the default design, or with
``--design paper``, or with ``--grid design=paper,robust`` for both side by side); prints
a Markdown table per loop (Young's modulus across, payload down) and the counts, per
design when the sweep has a ``design`` axis.

A point *holds* when the run completes, the hub angle settles in the 2 % band around
theta_d (``settling_time``) and the arm is quiet at rest: rms tip deflection at rest
<= 0.1 mm and rms torque at rest <= 5 N m (the sweep's ``rms_*_at_rest`` columns, over
the run after :data:`flexlink.orchestrator.metrics.REST_FROM`). Cell marks: the
settling time [s] of a point that holds; ``V`` settles but vibrates (tip rms [mm] /
torque rms [N m] at rest); ``-`` never stays in the band; ``F instance`` that FMU failed.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

#: The limits of "quiet at rest".
TIP_RMS_LIMIT = 1e-4
TORQUE_RMS_LIMIT = 5.0
NOMINAL_E = 71.70e9
NOMINAL_PAYLOAD = 3.405
LOOPS = [(c, s) for c in ("csmc", "fsmc") for s in ("true", "observer")]


def _float(text) -> float | None:
    return None if text in ("", None) else float(text)


def verdict(row: dict) -> str:
    """``hold``, ``vibrates``, ``unsettled`` or ``failed`` for one sweep row."""
    if row["status"] != "complete":
        return "failed"
    if _float(row["settling_time"]) is None:
        return "unsettled"
    tip, torque = _float(row["rms_tip_deflection_at_rest"]), _float(row["rms_torque_at_rest"])
    if tip is None or torque is None or tip > TIP_RMS_LIMIT or torque > TORQUE_RMS_LIMIT:
        return "vibrates"
    return "hold"


def _cell(row: dict) -> str:
    kind = verdict(row)
    if kind == "failed":
        who = row["error"].split(" failed at ", 1)[0] if " failed at " in row["error"] else "?"
        return f"F {who}"
    if kind == "unsettled":
        return "-"
    settling = float(row["settling_time"])
    if kind == "vibrates":
        return (f"V {float(row['rms_tip_deflection_at_rest']) * 1e3:.2g} mm / "
                f"{float(row['rms_torque_at_rest']):.2g} N m")
    return f"{settling:.2f} s"


def read_rows(folder: Path) -> list[dict]:
    with open(folder / "sweep.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def counts(rows: list[dict]) -> dict:
    """Points per verdict, overall and per loop."""
    total = {"points": len(rows)}
    for row in rows:
        total[verdict(row)] = total.get(verdict(row), 0) + 1
    per_loop = {}
    for controller, states in LOOPS:
        mine = [r for r in rows if r["controller"] == controller and r["states"] == states]
        per_loop[f"{controller}/{states}"] = sum(verdict(r) == "hold" for r in mine)
    total["per_loop_hold"] = per_loop
    return total


def table(rows: list[dict]) -> str:
    e_values = sorted({float(r["plant.youngs_modulus"]) for r in rows})
    payloads = sorted({float(r["plant.payload_mass"]) for r in rows})
    lines = []
    for controller, states in LOOPS:
        mine = {(float(r["plant.youngs_modulus"]), float(r["plant.payload_mass"])): r
                for r in rows if r["controller"] == controller and r["states"] == states}
        held = sum(verdict(r) == "hold" for r in mine.values())
        lines += [f"**{controller.upper()} on {states} states**: {held} of {len(mine)} hold", "",
                  "| payload \\ E | " + " | ".join(f"{e / NOMINAL_E:.1f}x" for e in e_values)
                  + " |", "|" + " --- |" * (len(e_values) + 1)]
        for payload in payloads:
            cells = [_cell(mine[(e, payload)]) if (e, payload) in mine else ""
                     for e in e_values]
            lines.append(f"| {payload / NOMINAL_PAYLOAD:g}x | " + " | ".join(cells) + " |")
        lines.append("")
    c = counts(rows)
    lines.append(f"{c.get('hold', 0)} of {c['points']} hold; {c.get('vibrates', 0)} settle but "
                 f"vibrate; {c.get('unsettled', 0)} do not settle; {c.get('failed', 0)} failed")
    return "\n".join(lines)


def by_design(rows: list[dict]) -> dict[str, list[dict]]:
    """The rows per design (a sweep with a ``design`` axis), else all under ``""``."""
    if rows and "design" in rows[0]:
        return {d: [r for r in rows if r["design"] == d]
                for d in sorted({r["design"] for r in rows})}
    return {"": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path)
    parser.add_argument("--json", action="store_true", help="print the counts as JSON")
    args = parser.parse_args()
    if not (args.folder / "sweep.csv").is_file():
        sys.exit(f"{args.folder}: no sweep.csv (the study's --out)")
    groups = by_design(read_rows(args.folder))
    if args.json:
        print(json.dumps({design or "sweep": counts(rows) for design, rows in groups.items()}))
        return
    for design, rows in groups.items():
        if design:
            print(f"### design {design}\n")
        print(table(rows) + "\n")


if __name__ == "__main__":
    main()
