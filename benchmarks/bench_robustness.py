"""Speed of ``flexlink robustness``: the 80-point map of one design, the whole command.

Run: ``python benchmarks/bench_robustness.py [--repeats 3] [--workers 2] [--design robust]``.

Each repeat runs ``flexlink robustness --design DESIGN --workers N`` from the shell into
a fresh folder (the FMUs are built beforehand by one warm-up run) and prints the medians
of: the whole command's wall time (what a user pays: interpreter, planning, the cluster's
start and close, the points, the map), and its phases from ``sweep.json``'s totals
(planning, cluster start, the points from first submit to last row, cluster close), the
rest (interpreter, imports, drawing the map, writing the folder), the points' loop time
and worker time per point, and the FMU instances reused. Then the map alone (the table
and the three heat maps drawn from the rows) in this process.

The machine's load average is printed before and after: on a shared machine the figures
are only as good as the cores that were free.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FLEXLINK = [sys.executable, "-m", "flexlink"]


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


def _run(out: Path, design: str, workers: int) -> tuple[float, dict, list[dict]]:
    started = time.perf_counter()
    subprocess.run([*FLEXLINK, "robustness", "--design", design, "--workers", str(workers),
                    "--out", str(out)], check=True, capture_output=True, text=True)
    wall = time.perf_counter() - started
    totals = json.loads((out / "sweep.json").read_text())["totals"]
    with open(out / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return wall, totals, rows


def _median(values) -> float:
    return statistics.median(values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--design", default="robust")
    args = parser.parse_args()
    print(_load())
    walls, phases, loops, points, reused = [], {}, [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        _run(Path(tmp) / "warm", args.design, args.workers)  # FMUs built, caches warm
        for i in range(args.repeats):
            wall, totals, rows = _run(Path(tmp) / f"map-{i}", args.design, args.workers)
            walls.append(wall)
            for key in ("plan_time", "cluster_start_time", "run_time", "cluster_close_time"):
                phases.setdefault(key, []).append(totals[key])
            phases.setdefault("rest", []).append(
                wall - totals["wall_time"] - totals["plan_time"])
            loops += [float(r["loop_time"]) for r in rows]
            steps = round(float(rows[0]["stop"]) / float(rows[0]["step"]))
            points += [float(r["wall_time"]) for r in rows]
            reused.append(totals["fmu_instances"])
            print(f"  repeat {i + 1}: {wall:.1f} s, {totals['complete']} of {totals['points']} "
                  "complete")
        from flexlink.robustness import RobustnessMap, write_map

        map_times = []
        for i in range(args.repeats):
            folder = Path(tmp) / f"drawn-{i}"
            folder.mkdir()
            started = time.perf_counter()
            write_map(folder, RobustnessMap.from_rows(rows))
            map_times.append(time.perf_counter() - started)
    n = len(rows)
    print(f"flexlink robustness --design {args.design} --workers {args.workers} "
          f"({n} points, {steps} steps each), medians of {args.repeats}:")
    print(f"  whole command          {_median(walls):6.1f} s  (target < 60 s)")
    labels = {"plan_time": "planning (every point)", "cluster_start_time": "cluster start",
              "run_time": "points (submit to last)", "cluster_close_time": "cluster close",
              "rest": "interpreter, map, folder"}
    for key, label in labels.items():
        print(f"  {label:<23}{_median(phases[key]):6.1f} s")
    print(f"  per point: loop {_median(loops):.3f} s, worker {_median(points):.3f} s "
          f"({1e6 * _median(loops) / steps:.0f} us a step); FMU instances "
          f"{reused[-1]['reused']} reused, {reused[-1]['instantiated']} made")
    print(f"  the map alone (table, 3 heat maps) {_median(map_times):.2f} s")
    print(_load())


if __name__ == "__main__":
    main()
