"""What writing ``results.csv`` costs, by flexlink's standard-library process or by pyarrow.

Run: ``python benchmarks/bench_results_writer.py [--repeats N]``.

A run hands its rows, as raw doubles, to a writer process on the machine's other
core (:mod:`flexlink.orchestrator.results_process`), which formats them with
``%.17g`` and appends them to ``results.csv``. pyarrow's CSV writer formats in C;
this benchmark weighs the two as whole processes fed the rows of the default job
(``flexlink cosim run --rerun off``, 5 s at 1 ms), each run in turn in every round
(paired ratios, as in ``bench_cosim.py``), and prints:

- each writer's wall and CPU seconds, whole process (its interpreter's start-up and
  imports included: that is what a run pays, on the other core);
- the median ratio pyarrow / flexlink;
- whether the two files hold the same bytes, and whether pyarrow's text reads back
  to the same doubles.

The commands run with ``PYTHONDONTWRITEBYTECODE`` cleared (see ``bench_cosim.py``).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from flexlink.orchestrator import results_process

#: A writer with pyarrow's CSV writer, the same protocol as ``results_process``
#: (numpy turns the rows into columns).
_PYARROW_WRITER = """
import os, sys
import numpy as np
import pyarrow as pa, pyarrow.csv as pa_csv
fd, width = int(sys.argv[1]), int(sys.argv[2])
rows = np.frombuffer(sys.stdin.buffer.read(), "<f8").reshape(-1, width)
columns = [pa.array(rows[:, i]) for i in range(width)]
batch = pa.record_batch(columns, names=[f"c{i}" for i in range(width)])
with os.fdopen(fd, "wb") as sink:
    with pa_csv.CSVWriter(sink, batch.schema,
                          write_options=pa_csv.WriteOptions(include_header=False)) as writer:
        writer.write_batch(batch)
"""


def _default_rows(folder: Path) -> np.ndarray:
    """The rows of the default job's ``results.csv`` (run once here)."""
    out = folder / "run"
    subprocess.run([sys.executable, "-m", "flexlink", "cosim", "run", "--rerun", "off",
                    "--out", str(out)], check=True, capture_output=True)
    return np.loadtxt(out / "results.csv", delimiter=",", skiprows=1, ndmin=2)


def _timed(command: list[str], width: int, payload: bytes,
           target: Path) -> tuple[float, float]:
    """Wall and CPU seconds of ``command FD WIDTH`` writing ``payload``'s rows to ``target``."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    with open(target, "wb") as sink:
        fd = sink.fileno()
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        started = time.perf_counter()
        subprocess.run([*command, str(fd), str(width)], input=payload, pass_fds=(fd,),
                       env=env, check=True)
        wall = time.perf_counter() - started
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=11)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rows = _default_rows(folder)
        width = rows.shape[1]
        payload = np.ascontiguousarray(rows, dtype="<f8").tobytes()
        writers = {
            "flexlink (stdlib)": [sys.executable, "-I", results_process.__file__],
            "pyarrow": [sys.executable, "-c", _PYARROW_WRITER],
        }
        figures: dict[str, list[tuple[float, float]]] = {name: [] for name in writers}
        for _ in range(args.repeats):
            for name, command in writers.items():
                figures[name].append(_timed(command, width, payload, folder / f"{name}.csv"))
        print(f"{rows.shape[0]} rows x {width} columns (the default job), "
              f"{args.repeats} rounds, medians, whole process")
        for name, runs in figures.items():
            print(f"  {name:<18} wall {statistics.median(w for w, _ in runs):.3f} s   "
                  f"cpu {statistics.median(c for _, c in runs):.3f} s")
        paired = [p[0] / f[0] for p, f in zip(figures["pyarrow"],
                                                  figures["flexlink (stdlib)"], strict=True)]
        print(f"  pyarrow / flexlink wall, paired: median {statistics.median(paired):.2f}x "
              f"(range {min(paired):.2f}-{max(paired):.2f})")
        ours = (folder / "flexlink (stdlib).csv").read_bytes()
        theirs = (folder / "pyarrow.csv").read_bytes()
        back = np.loadtxt(folder / "pyarrow.csv", delimiter=",", ndmin=2)
        print(f"  same bytes: {ours == theirs}; pyarrow's text reads back to the same "
              f"doubles: {np.array_equal(back, rows)}; sizes {len(ours)} and {len(theirs)} B")


if __name__ == "__main__":
    main()
