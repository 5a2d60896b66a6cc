"""What the default co-simulation costs a user, start to finish, beside its floor and peers.

Run: ``python benchmarks/bench_cosim.py [--repeats N]``. Every figure is a median
of ``N`` rounds; in each round every command runs once, in turn (interleaved, so a
drift of the machine's speed hits all of them alike), each as a whole process from
the shell, as a user pays it. Each ratio is printed twice: of the medians, and as
the median (and range) of the ratios of the two commands run one after the other
in each round ("paired"), which a drift between rounds does not move:

- the default job, ``flexlink cosim run --rerun off`` and ``--rerun save``, whole
  process; its loop (µs per step, from the run's own ``summary.json``) and the
  real-time factor;
- ``--rerun save`` with the recording process started when the command asks for
  it instead of before the imports (the entry point reads ``argv`` ahead of click
  only for that early start);
- its start-up, ``flexlink cosim run --rerun off --stop 0.001``;
- the floor of any Python master on fmpy: ``python -c "import numpy, fmpy"``;
- the hand-written in-process reference runner on the same scenario (the same slave
  objects, no FMI), its loop only, run right after ``--rerun off`` in each round;
- libcosim (OSP, C++) running the same closed loop exported as an SSP
  (``flexlink export --master jacobi``), whole process, against flexlink running the
  same schedule, parameter set and design (``flexlink cosim run --master jacobi
  --design paper``).

The FMU builds are cached before the first round and excluded. The commands run
with ``PYTHONDONTWRITEBYTECODE`` cleared, whatever the calling shell sets: an
installed flexlink has its byte-code written (pip compiles a wheel's modules, and an
editable install writes them on first import), as numpy and fmpy have theirs; with
the variable set, every run would compile flexlink's ~60 modules again (~0.1 s)
and the floor would not.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FLEXLINK = [sys.executable, "-m", "flexlink"]
SIMULATED = 5.0
STEP = 1e-3

_LIBCOSIM = """
import sys
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
log_output_level(CosimLogLevel.ERROR)
nanos = [int(round(float(x) * 1e9)) for x in sys.argv[2:4]]
execution = CosimExecution.from_ssp_file(sys.argv[1], step_size=nanos[0])
if not execution.simulate_until(nanos[1]):
    sys.exit("libcosim: the run failed")
"""

#: ``cosim run`` without the Rerun process started before the imports (the one piece
#: of the command line the entry point reads ahead of click: is it measured to matter?)
_NO_EARLY_RERUN = """
import sys
from flexlink.orchestrator import rerun_process
rerun_process.prestart = lambda: None
sys.argv = ["flexlink", *sys.argv[1:]]
from flexlink.entry import main
main()
"""


def _wall(command: list[str], env: dict) -> float:
    start = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed ({proc.returncode}): {proc.stderr}")
    return wall


def _reference_loop() -> float:
    from flexlink.orchestrator.reference import run_reference
    from flexlink.orchestrator.system import preset

    result = run_reference(preset())
    assert result.complete, result.error
    return result.loop_time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        env = {**os.environ, "FLEXLINK_CACHE": str(tmp / "cache")}
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        out = str(tmp / "run")
        _wall([*FLEXLINK, "fmus", "build", "--out", str(tmp / "fmus")], env)  # warm the cache
        _wall([*FLEXLINK, "cosim", "run", "--rerun", "off", "--out", out], env)
        export = subprocess.run([*FLEXLINK, "export", str(tmp / "export"), "--master", "jacobi",
                                 "--step", str(STEP), "--stop", str(SIMULATED)],
                                capture_output=True, text=True, env=env)
        ssp = tmp / "export" / "flexlink.ssp"
        peers = export.returncode == 0
        if not peers:
            print(f"(no validated Jacobi set at {STEP:g} s: libcosim not measured: "
                  f"{export.stderr.strip().splitlines()[-1] if export.stderr else ''})")
        commands = {
            "floor": [sys.executable, "-c", "import numpy, fmpy"],
            "startup": [*FLEXLINK, "cosim", "run", "--rerun", "off", "--stop", "0.001",
                        "--out", out],
            "off": [*FLEXLINK, "cosim", "run", "--rerun", "off", "--out", out],
            "save": [*FLEXLINK, "cosim", "run", "--rerun", "save", "--out", out],
            "save-late": [sys.executable, "-c", _NO_EARLY_RERUN, "cosim", "run", "--rerun",
                          "save", "--out", out],
        }
        if peers:
            # the exported loop's constants: the Jacobi set over the FMUs' defaults
            commands["jacobi"] = [*FLEXLINK, "cosim", "run", "--rerun", "off", "--master",
                                  "jacobi", "--design", "paper", "--out", out]
            commands["libcosim"] = [sys.executable, "-c", _LIBCOSIM, str(ssp), str(STEP),
                                    str(SIMULATED)]
        walls: dict[str, list[float]] = {name: [] for name in commands}
        loops, references = [], []
        for _ in range(args.repeats):
            for name, command in commands.items():
                walls[name].append(_wall(command, env))
                if name == "off":
                    loops.append(json.loads((Path(out) / "summary.json").read_text())
                                 ["loop_time"])
                    references.append(_reference_loop())  # at once: the same machine speed
    m = {name: statistics.median(values) for name, values in walls.items()}

    def paired(a: list[float], b: list[float]) -> str:
        """The median and range of the ratios a/b round by round (drift cancels)."""
        ratios = sorted(x / y for x, y in zip(a, b, strict=True))
        return f"paired {statistics.median(ratios):4.2f} ({ratios[0]:4.2f}-{ratios[-1]:4.2f})"

    steps = round(SIMULATED / STEP)
    loop, reference = statistics.median(loops), statistics.median(references)
    print(f"default job: FSMC + observer, two-mode plant, {SIMULATED:g} s at {STEP * 1e3:g} ms "
          f"({steps} steps); medians of {args.repeats} interleaved rounds, whole processes"
          " (byte-code written, as installed)")
    print(f"  cosim run --rerun off            {m['off']:7.3f} s   real-time factor "
          f"{SIMULATED / m['off']:5.1f}x")
    print(f"  cosim run --rerun save           {m['save']:7.3f} s   "
          f"{100 * (m['save'] / m['off'] - 1):+5.1f} % over --rerun off; "
          f"{paired(walls['save'], walls['off'])}")
    print(f"  the same, recorder started late  {m['save-late']:7.3f} s   (not before the "
          f"imports: the entry point's argv check) early / late "
          f"{paired(walls['save'], walls['save-late'])}")
    print(f"  start-up (--stop 0.001)          {m['startup']:7.3f} s   "
          f"{m['startup'] / m['floor']:4.2f}x the floor; "
          f"{paired(walls['startup'], walls['floor'])}")
    print(f"  floor: python -c 'import numpy, fmpy' {m['floor']:7.3f} s")
    print(f"  loop (summary.json loop_time)    {loop:7.3f} s   {loop / steps * 1e6:6.1f} us/step"
          f"   {SIMULATED / loop:5.1f}x real time")
    print(f"  reference runner loop (no FMI)   {reference:7.3f} s   "
          f"{reference / steps * 1e6:6.1f} us/step   loop / reference = {loop / reference:4.2f}; "
          f"{paired(loops, references)}")
    if peers:
        print(f"  cosim run --master jacobi        {m['jacobi']:7.3f} s")
        print(f"  libcosim, the exported SSP       {m['libcosim']:7.3f} s   "
              f"flexlink / libcosim = {m['jacobi'] / m['libcosim']:4.2f}; "
              f"{paired(walls['jacobi'], walls['libcosim'])}")


if __name__ == "__main__":
    main()
