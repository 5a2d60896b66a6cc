"""Microseconds per observer doStep, every kind: through fmpy (FMU) and for the bare core.

Run: ``python benchmarks/bench_observer.py``. Prints medians over several repeats;
each FMU step is ``setReal(theta)`` (recomputes the corrected estimate),
``getReal`` of the five outputs, ``setReal(tau)`` and ``doStep`` of 1 ms. The
sliding-mode kind runs at its default internal step (5 us, 200 substeps per step);
the Luenberger and Kalman kinds past their start-up stage (the steady-state gain,
the cost of the whole run but its first 20 samples).

The Luenberger kind is also timed with the Jacobi schedule's cycle (``getReal`` of
the five outputs, then ``setReal`` of theta and tau, then ``doStep``), with
``prediction_estimator`` off (the default) and on.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from flexlink.fmus.build import cached_fmu
from flexlink.fmus.observer.kalman import KalmanCore
from flexlink.fmus.observer.luenberger import LuenbergerCore
from flexlink.fmus.observer.sliding import SlidingModeCore
from fmu_session import initialized_slave

from flexlink.profiles import paper_like_torque

STEP = 1e-3
REPEATS = 5
STEPS = {"luenberger": 2000, "kalman": 2000, "sliding-mode": 30}


def core_run(kind: str, torques) -> float:
    core = {"luenberger": LuenbergerCore, "kalman": KalmanCore,
            "sliding-mode": SlidingModeCore}[kind]()
    if kind != "sliding-mode":
        core.start(STEP)
    start = time.perf_counter()
    for k, tau in enumerate(torques):
        theta = 1e-4 * k
        estimate = core.correct(theta)
        if kind == "kalman":
            core.published(estimate)  # what the FMU publishes
        if kind != "sliding-mode":
            core.predict(tau, STEP)
        else:
            core.predict(theta, tau, STEP)
    return (time.perf_counter() - start) / len(torques)


def fmu_run(fmu: Path, unzipdir: str, kind: str, torques, jacobi: bool = False,
            prediction_estimator: bool = False) -> float:
    def configure(slave, vr):
        slave.setString([vr["kind"]], [kind])
        if prediction_estimator:
            slave.setBoolean([vr["prediction_estimator"]], [True])

    slave, vr = initialized_slave(fmu, unzipdir, configure)
    theta_vr, tau_vr = [vr["theta"]], [vr["tau"]]
    inputs_vr = [vr["theta"], vr["tau"]]
    out_vr = [vr[n] for n in ("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat",
                              "innovation")]
    warm_up = 0 if kind == "sliding-mode" else 25  # past the start-up stage (0.02 s)
    for k in range(warm_up):
        slave.doStep(k * STEP, STEP)
    t = warm_up * STEP
    in_step = 0.0
    start = time.perf_counter()
    for k, tau in enumerate(torques):
        if jacobi:
            slave.getReal(out_vr)
            slave.setReal(inputs_vr, [1e-4 * k, tau])
        else:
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
        torques = [paper_like_torque(k * STEP) for k in range(STEPS["luenberger"])]
        cases = [(jacobi, flag) for jacobi in (False, True) for flag in (False, True)]
        timings: dict = {case: [] for case in cases}
        for _ in range(REPEATS):  # interleaved, so drift hits every case alike
            for jacobi, flag in cases:
                timings[jacobi, flag].append(
                    fmu_run(fmu, unzipdir, "luenberger", torques, jacobi, flag)[0])
        print(f"observer luenberger, FMU cycle per master schedule, {len(torques)} steps, "
              f"median of {REPEATS} runs")
        for (jacobi, flag), values in timings.items():
            cycle = ("jacobi       getReal + setReal + doStep" if jacobi else
                     "gauss-seidel setReal x2 + getReal + doStep")
            print(f"  FMU {cycle}  prediction_estimator={str(flag).lower():5s}: "
                  f"{statistics.median(values) * 1e6:7.1f} us/step")


if __name__ == "__main__":
    main()
