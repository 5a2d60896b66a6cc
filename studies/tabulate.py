"""The README's tables of the studies, from their sweep folders.

Run: ``python studies/tabulate.py step|payload|youngs|encoder SWEEP_DIR`` (the ``--out`` of the
study's ``flexlink sweep``); prints Markdown.

``step``: for each of the eight loops, the settling time at each communication step and
the largest step at which the loop still settles. A loop *settles* at a step when the run
completes, the hub angle enters the 2 % band around theta_d and stays in it to the end
(``settling_time``), and the tip vibration has died out: max |tip deflection| over the
last second below 1 mm (read from the kept run's ``results.csv``; the study keeps its
runs for this). The largest step is the largest of the grid at which the loop settles
at that step and at every smaller one.

``payload`` / ``youngs``: settling time, max |tip deflection| and max |torque| per
controller and state source against the varied parameter.

``encoder``: per observer kind, the torque and tip RMS at rest (after 3.5 s) and the
max |tip| and |torque| per loop against the encoder's resolution or noise (the sweep's
axis ``sensor.counts_per_revolution`` or ``sensor.noise_std``).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

#: The tip vibration that counts as died out, over the last second [m].
RESIDUAL_LIMIT = 1e-3
LOOPS = [(c, s, m) for c in ("csmc", "fsmc") for s in ("true", "observer") for m in (1, 2)]


def _rows(folder: Path) -> tuple[list[dict], dict]:
    record = json.loads((folder / "sweep.json").read_text())
    with open(folder / "sweep.csv", newline="") as fh:
        return list(csv.DictReader(fh)), record


def _float(text: str) -> float | None:
    return None if text in ("", None) else float(text)


def _failed_instance(row: dict) -> str:
    """Which instance's failure ended the run (``plant failed at t = ...``)."""
    return row["error"].split(" failed at ", 1)[0] if " failed at " in row["error"] else "?"


def _residual(folder: Path, row: dict) -> float | None:
    """max |tip deflection| over the last second of a kept run [m]."""
    path = folder / "runs" / f"point-{int(row['point']):04d}" / "results.csv"
    if not path.is_file():
        return None
    with open(path) as fh:
        header = [h.strip('"') for h in fh.readline().strip().split(",")]
    tip = header.index("plant.tip_deflection")
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=(0, tip), ndmin=2)
    late = data[:, 0] >= data[-1, 0] - 1.0
    return float(np.max(np.abs(data[late, 1]))) if late.any() else None


def _mm(value: float | None) -> str:
    if value is None:
        return "?"
    return "<0.01" if value < 1e-5 else f"{value * 1e3:.2g}"


def step_table(folder: Path) -> str:
    rows, record = _rows(folder)
    steps = sorted({float(r["step"]) for r in rows})
    lines = [f"master: {record['spec']['base']['master']}; cell: 2 % settling time [s] "
             "(max |tip| over the last second [mm]); F (instance) = that FMU failed (diverged); "
             "- = theta never stays in the band", ""]
    header = ["controller", "states", "modes", *(f"{s * 1e3:g} ms" for s in steps),
              "largest step that settles"]
    lines += ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for controller, states, modes in LOOPS:
        by_step = {float(r["step"]): r for r in rows if r["controller"] == controller
                   and r["states"] == states and int(r["plant_modes"]) == modes}
        cells, largest, broken = [], None, False
        for step in steps:
            row = by_step.get(step)
            if row is None:
                cells.append("")
                continue
            residual = _residual(folder, row) if row["status"] == "complete" else None
            settling = _float(row["settling_time"])
            if row["status"] != "complete":
                cells.append(f"F ({_failed_instance(row)})")
                ok = False
            elif settling is None:
                cells.append(f"- ({_mm(residual)})")
                ok = False
            else:
                ok = residual is not None and residual < RESIDUAL_LIMIT
                cells.append(f"{settling:.3f} ({_mm(residual)})")
            if ok and not broken:
                largest = step
            broken = broken or not ok
        lines.append("| " + " | ".join([controller.upper(), states, str(modes), *cells,
                                         f"{largest * 1e3:g} ms" if largest else "none"])
                     + " |")
    return "\n".join(lines)


def parameter_table(folder: Path, name: str, unit: str, scale: float, nominal: float) -> str:
    rows, _ = _rows(folder)
    values = sorted({float(r[name]) for r in rows})
    cases = [(c, s) for c in ("csmc", "fsmc") for s in ("true", "observer")]
    header = [f"{name.split('.')[-1]} [{unit}]", "x nominal",
              *(f"{c.upper()} {s}" for c, s in cases)]
    lines = ["cell: 2 % settling time [s] / max |tip| [mm] / max |torque| [N m]; "
             "F: the instance whose failure (divergence) ended the run, and when", "",
             "| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for value in values:
        cells = []
        for controller, states in cases:
            row = next(r for r in rows if float(r[name]) == value
                       and r["controller"] == controller and r["states"] == states)
            if row["status"] != "complete":
                cells.append(f"F: {_failed_instance(row)} at {float(row['final_time']):.3f} s")
                continue
            settling = _float(row["settling_time"])
            cells.append(f"{settling:.3f}" if settling is not None else "-")
            cells[-1] += (f" / {float(row['max_abs_tip_deflection']) * 1e3:.2f}"
                          f" / {float(row['max_abs_torque']):.1f}")
        lines.append("| " + " | ".join([f"{value * scale:.4g}", f"{value / nominal:.3g}",
                                         *cells]) + " |")
    return "\n".join(lines)


def encoder_table(folder: Path) -> str:
    rows, record = _rows(folder)
    axis = next(a["name"] for a in record["spec"]["axes"] if a["name"].startswith("sensor."))
    loops = [(c, m) for c in ("csmc", "fsmc") for m in (1, 2)]
    lines = []
    for kind in ("luenberger", "kalman"):
        lines += [f"**{kind}**: torque RMS at rest [N m] / tip RMS at rest [mm] / max |tip| "
                  "[mm] / max |torque| [N m]; F: the instance whose failure ended the run", "",
                  f"| {axis} | " + " | ".join(f"{c.upper()}, {m} mode{'s' * (m > 1)}"
                                             for c, m in loops) + " |",
                  "|" + " --- |" * (len(loops) + 1)]
        for value in sorted({float(r[axis]) for r in rows}):
            cells = []
            for controller, modes in loops:
                row = next(r for r in rows if float(r[axis]) == value
                           and r["observer.kind"] == kind and r["controller"] == controller
                           and int(r["plant_modes"]) == modes)
                if row["status"] != "complete":
                    cells.append(f"F: {_failed_instance(row)}")
                    continue
                cells.append(f"{float(row['rms_torque_at_rest']):.3g} / "
                             f"{float(row['rms_tip_deflection_at_rest']) * 1e3:.2g} / "
                             f"{float(row['max_abs_tip_deflection']) * 1e3:.2f} / "
                             f"{float(row['max_abs_torque']):.1f}")
            shown = str(int(value)) if value.is_integer() else f"{value:g}"
            lines.append(f"| {shown} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study", choices=["step", "payload", "youngs", "encoder"])
    parser.add_argument("folder", type=Path)
    args = parser.parse_args()
    if not (args.folder / "sweep.csv").is_file():
        sys.exit(f"{args.folder}: no sweep.csv (the study's --out)")
    if args.study == "step":
        print(step_table(args.folder))
    elif args.study == "encoder":
        print(encoder_table(args.folder))
    elif args.study == "payload":
        print(parameter_table(args.folder, "plant.payload_mass", "kg", 1.0, 3.405))
    else:
        print(parameter_table(args.folder, "plant.youngs_modulus", "GPa", 1e-9, 71.70e9))


if __name__ == "__main__":
    main()
