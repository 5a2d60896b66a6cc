"""What a communication step costs on each master: flexlink's three schedules and libcosim.

Run: ``python benchmarks/bench_schedules.py [--repeats N] [--baseline-dir DIR]``.
The default job (``flexlink cosim run``'s scenario, 5 s at 1 ms) runs as a whole
process from the shell, as a user pays it, on each of flexlink's schedules
(``--master gauss-seidel``, ``jacobi``, ``step-then-pass``), and libcosim (OSP, C++)
runs the same closed loop exported as an SSP (``flexlink export --master jacobi``).
Two figures per command:

- the loop per communication step: ``loop_time`` of the run's ``summary.json`` over
  its steps (start-up excluded); for libcosim the time of ``simulate_until`` after
  its first step (which initializes the FMUs), over the steps it ran;
- the whole process (start-up, FMU loading and results included): its wall time, and
  its CPU time (user and system, with the results writer it waits for), which a
  machine shared with other work moves less.

With ``--baseline-dir DIR`` (a checkout of another commit, with its own virtual
environment in ``DIR/.venv``, or ``--baseline-python``) every command also runs with
that checkout's flexlink and FMUs: a schedule that checkout does not have is left
out. Every figure is a median of ``N`` rounds; in each round every command runs once,
this checkout's right before the baseline's (interleaved, so a drift of the
machine's speed hits both alike). Each ratio is printed twice: of the medians, and
as the median (and range) of the ratios round by round ("paired"), which a drift
between rounds does not move.

The FMU builds are cached before the first round and excluded (``--cache DIR`` keeps
them for the next call). The commands run with ``PYTHONDONTWRITEBYTECODE`` cleared, as
an installed flexlink has its byte-code written, and in a scratch directory (a
checkout's own folders never shadow the flexlink its Python imports).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

SCHEDULES = ("gauss-seidel", "jacobi", "step-then-pass")
LIBCOSIM = "libcosim"

_LIBCOSIM = """
import json, sys, time
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
log_output_level(CosimLogLevel.ERROR)
step, stop = (int(round(float(x) * 1e9)) for x in sys.argv[2:4])
execution = CosimExecution.from_ssp_file(sys.argv[1], step_size=step)
if not execution.step(1):  # the first step initializes the FMUs
    sys.exit("libcosim: the first step failed")
start = time.perf_counter()
if not execution.simulate_until(stop):
    sys.exit("libcosim: the run failed")
print(json.dumps({"loop_time": time.perf_counter() - start, "steps": stop // step - 1}))
"""


@dataclass
class Side:
    """One checkout: the Python its flexlink is installed in, its FMU cache."""

    label: str
    python: str
    env: dict
    scratch: Path
    #: per command, one per round: µs per step, whole-process wall and CPU seconds
    per_step: dict[str, list[float]] = field(default_factory=dict)
    wall: dict[str, list[float]] = field(default_factory=dict)
    cpu: dict[str, list[float]] = field(default_factory=dict)
    commands: dict[str, list[str]] = field(default_factory=dict)

    def flexlink(self, *args: str) -> list[str]:
        return [self.python, "-m", "flexlink", *args]

    def run(self, command: list[str]) -> tuple[float, float, str]:
        """Run ``command``: its wall time, its CPU time (user + system, with the processes
        it waited for: the results writer) and what it printed."""
        with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
            start = time.perf_counter()
            proc = subprocess.Popen(command, stdout=out, stderr=err, env=self.env,
                                    cwd=self.scratch)
            _, status, usage = os.wait4(proc.pid, 0)
            wall = time.perf_counter() - start
            proc.returncode = os.waitstatus_to_exitcode(status)
            out.seek(0)
            err.seek(0)
            if proc.returncode != 0:
                raise SystemExit(f"{self.label}: {shlex.join(command)} failed "
                                 f"({proc.returncode}):\n{err.read()[-2000:]}")
            return wall, usage.ru_utime + usage.ru_stime, out.read()


def _label(checkout: Path) -> str:
    """The checkout and its commit (as ``git describe`` names it), if it is one."""
    proc = subprocess.run(["git", "-C", str(checkout), "describe", "--always", "--dirty"],
                          capture_output=True, text=True)
    return f"{checkout} at {proc.stdout.strip()}" if proc.returncode == 0 else str(checkout)


def _side(label: str, python: str, cache: Path, scratch: Path) -> Side:
    env = {**os.environ, "FLEXLINK_CACHE": str(cache)}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    scratch.mkdir(parents=True, exist_ok=True)
    return Side(label, python, env, scratch)


def _prepare(side: Side, step: float, stop: float, extra: list[str]) -> None:
    """Build the FMUs (cached), export the SSP, and make the side's commands."""
    steps = ["--step", str(step), "--stop", str(stop)]
    *_, helptext = side.run(side.flexlink("cosim", "run", "--help"))
    out = str(side.scratch / "run")
    for name in SCHEDULES:
        if name in helptext:
            side.commands[name] = side.flexlink("cosim", "run", "--rerun", "off", "--master",
                                                name, *steps, *extra, "--out", out)
    export = side.scratch / "export"
    command = side.flexlink("export", str(export), "--master", "jacobi", *steps)
    proc = subprocess.run(command, capture_output=True, text=True, env=side.env,
                          cwd=side.scratch)
    if proc.returncode != 0:  # no validated set at this step: the FMUs' own defaults
        side.run([*command, "--force"])
    side.commands[LIBCOSIM] = [side.python, "-c", _LIBCOSIM, str(export / "flexlink.ssp"),
                               str(step), str(stop)]
    for name, command in side.commands.items():  # warm: the FMU builds, the byte-code
        side.run(command)
        side.per_step[name], side.wall[name], side.cpu[name] = [], [], []


def _round(side: Side, name: str, steps: int) -> None:
    wall, cpu, stdout = side.run(side.commands[name])
    if name == LIBCOSIM:
        figures = json.loads(stdout.strip().splitlines()[-1])
        per_step = figures["loop_time"] / figures["steps"]
    else:
        summary = json.loads((side.scratch / "run" / "summary.json").read_text())
        if summary["status"] != "complete":
            raise SystemExit(f"{side.label}: {name}: the run did not complete: "
                             f"{summary['error']}")
        per_step = summary["loop_time"] / steps
    side.per_step[name].append(per_step * 1e6)
    side.wall[name].append(wall)
    side.cpu[name].append(cpu)


def _paired(a: list[float], b: list[float]) -> str:
    """The median and range of the ratios a/b round by round (drift cancels)."""
    ratios = sorted(x / y for x, y in zip(a, b, strict=True))
    return f"{statistics.median(ratios):4.2f} ({ratios[0]:4.2f}-{ratios[-1]:4.2f})"


def _report(this: Side, base: Side | None, repeats: int, steps: int) -> None:
    med = statistics.median
    print(f"default job, {steps} steps; medians of {repeats} interleaved rounds, whole "
          "processes (byte-code written, as installed)")
    if base is not None:
        print(f"  this: {this.label}\n  baseline: {base.label}")
    figures = (("loop, us per step", "per_step", "8.1f"),
               ("whole process, wall s", "wall", "8.3f"),
               ("whole process, CPU s (user + system)", "cpu", "8.3f"))
    for title, attribute, form in figures:
        print(f"  {title}")
        mine = getattr(this, attribute)
        theirs = getattr(base, attribute) if base is not None else {}
        for name in this.commands:
            line = f"    {name:16s} {med(mine[name]):{form}}"
            if name in theirs:
                line += (f"  baseline {med(theirs[name]):{form}}  ratio "
                         f"{med(mine[name]) / med(theirs[name]):4.2f}  paired "
                         f"{_paired(mine[name], theirs[name])}")
            elif base is not None:
                line += "  (not in the baseline)"
            print(line)
    for side in (this,) if base is None else (this, base):
        if "jacobi" in side.commands and LIBCOSIM in side.commands:
            print(f"  {side.label}: flexlink's Jacobi / libcosim, paired: per step "
                  f"{_paired(side.per_step['jacobi'], side.per_step[LIBCOSIM])}, whole "
                  f"process wall {_paired(side.wall['jacobi'], side.wall[LIBCOSIM])}, CPU "
                  f"{_paired(side.cpu['jacobi'], side.cpu[LIBCOSIM])}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="rounds (default 7)")
    parser.add_argument("--baseline-dir", type=Path,
                        help="a checkout of another commit with its venv in DIR/.venv")
    parser.add_argument("--baseline-python", help="the baseline's Python (default "
                        "DIR/.venv/bin/python)")
    parser.add_argument("--step", type=float, default=1e-3, help="communication step [s]")
    parser.add_argument("--stop", type=float, default=5.0, help="stop time [s]")
    parser.add_argument("--cosim-args", default="",
                        help="more options of cosim run, one string (e.g. '--states true')")
    parser.add_argument("--cache", type=Path, help="keep the FMU builds here (default: a "
                        "scratch directory)")
    parser.add_argument("--only", nargs="+", choices=[*SCHEDULES, LIBCOSIM],
                        help="run only these")
    args = parser.parse_args(argv)
    if args.baseline_python is None and args.baseline_dir is not None:
        args.baseline_python = str(args.baseline_dir / ".venv" / "bin" / "python")
    steps = round(args.stop / args.step)
    extra = shlex.split(args.cosim_args)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache = args.cache or tmp / "cache"
        this = _side(_label(Path(__file__).resolve().parents[1]), sys.executable,
                     cache / "this", tmp / "this")
        base = (None if args.baseline_python is None else
                _side(_label(args.baseline_dir) if args.baseline_dir else args.baseline_python,
                      args.baseline_python,
                      cache / "baseline", tmp / "baseline"))
        for side in (this,) if base is None else (this, base):
            _prepare(side, args.step, args.stop, extra)
            if args.only:
                side.commands = {n: c for n, c in side.commands.items() if n in args.only}
        for _ in range(args.repeats):
            for name in this.commands:
                _round(this, name, steps)
                if base is not None and name in base.commands:
                    _round(base, name, steps)
        _report(this, base, args.repeats, steps)


if __name__ == "__main__":
    main()
