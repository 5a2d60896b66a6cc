"""Microseconds per observer doStep, both kinds: through fmpy (FMU) and for the bare core.

Run: ``python benchmarks/bench_observer.py``. Prints medians over several repeats;
each FMU step is ``setReal(theta)`` (recomputes the corrected estimate),
``getReal`` of the five outputs, ``setReal(tau)`` and ``doStep`` of 1 ms. The
sliding-mode kind runs at its default internal step (5 us, 200 substeps per step).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from flexlink.fmus.build import cached_fmu
from flexlink.fmus.observer.luenberger import LuenbergerCore
from flexlink.fmus.observer.sliding import SlidingModeCore
from fmu_session import initialised_slave

from flexlink.profiles import paper_like_torque

STEP = 1e-3
REPEATS = 5
STEPS = {"luenberger": 2000, "sliding-mode": 30}


def core_run(kind: str, torques) -> float:
    core = LuenbergerCore() if kind == "luenberger" else SlidingModeCore()
    if kind == "luenberger":
        core.start(STEP)
    start = time.perf_counter()
    for k, tau in enumerate(torques):
        theta = 1e-4 * k
        core.correct(theta)
        if kind == "luenberger":
            core.predict(tau, STEP)
        else:
            core.predict(theta, tau, STEP)
    return (time.perf_counter() - start) / len(torques)


def fmu_run(fmu: Path, unzipdir: str, kind: str, torques) -> float:
    slave, vr = initialised_slave(
        fmu, unzipdir, lambda slave, vr: slave.setString([vr["kind"]], [kind]))
    theta_vr, tau_vr = [vr["theta"]], [vr["tau"]]
    out_vr = [vr[n] for n in ("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat",
                              "innovation")]
    slave.doStep(0.0, STEP)
    t = STEP
    in_step = 0.0
    start = time.perf_counter()
    for k, tau in enumerate(torques):
        slave.setReal(theta_vr, [1e-4 * k])
        slave.getReal(out_vr)
        slave.setReal(tau_vr, [tau])
        tic = time.perf_counter()
        slave.doStep(t, STEP)
        in_step += time.perf_counter() - tic
        t += STEP
    elapsed = (time.perf_counter() - start) / len(torques)
    slave.terminate()
    slave.freeInstance()
    return elapsed, in_step / len(torques)


def main() -> None:
    from fmpy import extract

    with tempfile.TemporaryDirectory() as cache:
        fmu = cached_fmu("observer", Path(cache))
        unzipdir = extract(str(fmu))
        for kind, steps in STEPS.items():
            torques = [paper_like_torque(k * STEP) for k in range(steps)]
            core, wrapped, do_step = [], [], []
            for _ in range(REPEATS):
                core.append(core_run(kind, torques))
                cycle, step = fmu_run(fmu, unzipdir, kind, torques)
                wrapped.append(cycle)
                do_step.append(step)
            core_us = statistics.median(core) * 1e6
            fmu_us = statistics.median(wrapped) * 1e6
            step_us = statistics.median(do_step) * 1e6
            print(f"observer {kind}, {steps} steps of {STEP * 1e3:g} ms, "
                  f"median of {REPEATS} runs")
            print(f"  bare core  correct + predict                  : {core_us:8.1f} us/step")
            print(f"  FMU        doStep alone                       : {step_us:8.1f} us/step")
            print(f"  FMU        setReal x2 + getReal + doStep       : {fmu_us:8.1f} us/step")


if __name__ == "__main__":
    main()
