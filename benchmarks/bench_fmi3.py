"""What a communication step of the default job costs in FMI 3.0 against FMI 2.0.

Run: ``python benchmarks/bench_fmi3.py [--repeats N] [--master NAME]``. The default
job (``flexlink cosim run``'s scenario, 5 s at 1 ms) is run in this process through
flexlink's master, with the FMI 2.0 FMUs and with their FMI 3.0 twins, ``N`` rounds,
the two interleaved in each round (a drift of the machine's speed hits both alike).
Per run the loop's cost per communication step (the run's ``loop_time`` over its
steps, start-up excluded) is taken; printed are the median of each standard, the
ratio of the medians, and the median and range of the paired ratios (the FMI 3.0
run over the FMI 2.0 run of the same round).

The results of the two are compared too: the same values at every point (the
results.csv of either is the same file).

The FMU builds are cached before the first round and excluded.
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np


def _simulation(fmi: int, master: str):
    from flexlink.orchestrator.scenario import ScenarioOptions, simulation_for

    return simulation_for(ScenarioOptions(master=master, fmi=fmi))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="rounds (default 7)")
    parser.add_argument("--master", default="gauss-seidel", help="schedule (default "
                        "gauss-seidel)")
    args = parser.parse_args(argv)
    sims = {fmi: _simulation(fmi, args.master) for fmi in (2, 3)}  # builds, opens the FMUs
    per_step: dict[int, list[float]] = {2: [], 3: []}
    values: dict[int, np.ndarray] = {}
    for _ in range(args.repeats):
        for fmi, sim in sims.items():
            result = sim.run()
            if not result.complete:
                raise SystemExit(f"FMI {fmi}: the run failed: {result.error}")
            steps = len(result.time) - 1
            per_step[fmi].append(result.loop_time / steps * 1e6)
            values[fmi] = result.values
    same = np.array_equal(values[2], values[3])
    medians = {fmi: statistics.median(v) for fmi, v in per_step.items()}
    paired = sorted(b / a for a, b in zip(per_step[2], per_step[3], strict=True))
    print(f"default job, {args.master}, {len(values[2]) - 1} steps, {args.repeats} rounds")
    for fmi in (2, 3):
        print(f"  FMI {fmi}.0 loop: {medians[fmi]:7.1f} us per step (median; range "
              f"{min(per_step[fmi]):.1f} to {max(per_step[fmi]):.1f})")
    print(f"  FMI 3.0 / FMI 2.0: {medians[3] / medians[2]:.2f} (ratio of the medians); "
          f"paired: {statistics.median(paired):.2f} (range {paired[0]:.2f} to "
          f"{paired[-1]:.2f})")
    print(f"  the same values at every point: {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
