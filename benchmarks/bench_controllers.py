"""Microseconds per controller doStep (CSMC and FSMC): through fmpy and for the bare core.

Run: ``python benchmarks/bench_controllers.py``. Replays recorded closed-loop
states (one-mode plant core, 2000 samples of 1 ms) into each controller and
prints medians over several repeats. The FSMC figure includes both fuzzy
evaluations (eta-FIS and alpha-FIS) at every sample.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from flexlink.fmus.build import cached_fmu
from flexlink.fmus.controllers.fuzzy import default_alpha_fis, default_eta_fis
from flexlink.fmus.controllers.sliding import SlidingModeCore, SmcParameters
from flexlink.fmus.plant.core import PlantCore
from fmu_session import initialised_slave

from flexlink.physics import LinkParameters

STEP = 1e-3
STEPS = 2000
REPEATS = 7
STATES = ("theta", "q1", "theta_dot", "q1_dot")


def make_core(kind: str) -> SlidingModeCore:
    if kind == "csmc":
        return SlidingModeCore(SmcParameters())
    return SlidingModeCore(SmcParameters(F3=7.5), eta_fis=default_eta_fis(),
                           alpha_fis=default_alpha_fis())


def record_states(kind: str) -> list[tuple[float, float, float, float]]:
    core, plant = make_core(kind), PlantCore(LinkParameters(n_modes=1), np.zeros(6))
    states = []
    for k in range(STEPS):
        o = plant.outputs()
        x = (float(o[0]), float(o[1]), float(o[3]), float(o[4]))
        states.append(x)
        plant.step(core.advance(k * STEP, STEP, x).tau, STEP)
    return states


def core_run(kind: str, states) -> float:
    core = make_core(kind)
    start = time.perf_counter()
    for k, x in enumerate(states):
        core.advance(k * STEP, STEP, x)  # one evaluation per sample, as in the slave
    return (time.perf_counter() - start) / len(states)


def fmu_run(fmu: Path, unzipdir: str, states) -> float:
    slave, vr = initialised_slave(fmu, unzipdir)
    in_vr = [vr[n] for n in STATES]
    tau_vr = [vr["tau"]]
    start = time.perf_counter()
    for k, x in enumerate(states):
        slave.setReal(in_vr, list(x))
        slave.getReal(tau_vr)
        slave.doStep(k * STEP, STEP)
    elapsed = (time.perf_counter() - start) / len(states)
    slave.terminate()
    slave.freeInstance()
    return elapsed


def main() -> None:
    from fmpy import extract

    print(f"controllers, {STEPS} samples of {STEP * 1e3:g} ms, median of {REPEATS} runs")
    with tempfile.TemporaryDirectory() as cache:
        for kind in ("csmc", "fsmc"):
            states = record_states(kind)
            fmu = cached_fmu(kind, Path(cache))
            unzipdir = extract(str(fmu))
            core, wrapped = [], []
            for _ in range(REPEATS):  # interleaved, so drift hits both alike
                core.append(core_run(kind, states))
                wrapped.append(fmu_run(fmu, unzipdir, states))
            core_us = statistics.median(core) * 1e6
            fmu_us = statistics.median(wrapped) * 1e6
            print(f"  {kind}  bare core  advance (one evaluation)    : {core_us:7.1f} us/step")
            print(f"  {kind}  FMU        setReal + getReal + doStep  : {fmu_us:7.1f} us/step")


if __name__ == "__main__":
    main()
