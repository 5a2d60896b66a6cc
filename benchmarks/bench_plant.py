"""Microseconds per plant doStep: through fmpy (FMU) and for the bare core.

Run: ``python benchmarks/bench_plant.py``. Prints medians over several repeats of
a 2 s run (2000 steps of 1 ms, two modes, paper-like torque profile).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from flexlink.fmus.build import cached_fmu
from flexlink.fmus.plant.core import PlantCore
from fmu_session import initialised_slave

from flexlink.physics import LinkParameters
from flexlink.profiles import paper_like_torque

STEP = 1e-3
STEPS = 2000
REPEATS = 7


def core_run(torques) -> float:
    core = PlantCore(LinkParameters(n_modes=2), np.zeros(6))
    core.step(0.0, STEP)  # warm the matrix cache, as the FMU's first step does
    start = time.perf_counter()
    for tau in torques:
        core.step(tau, STEP)
        core.outputs()
    return (time.perf_counter() - start) / len(torques)


def fmu_run(fmu: Path, unzipdir: str, torques) -> float:
    slave, vr = initialised_slave(fmu, unzipdir)
    tau_vr = [vr["tau"]]
    out_vr = [vr[n] for n in ("theta", "q1", "theta_dot", "q1_dot", "tip_deflection")]
    slave.setReal(tau_vr, [0.0])
    slave.doStep(0.0, STEP)
    t = STEP
    start = time.perf_counter()
    for tau in torques:
        slave.setReal(tau_vr, [tau])
        slave.doStep(t, STEP)
        slave.getReal(out_vr)
        t += STEP
    elapsed = (time.perf_counter() - start) / len(torques)
    slave.terminate()
    slave.freeInstance()
    return elapsed


def main() -> None:
    from fmpy import extract

    torques = [paper_like_torque(k * STEP) for k in range(STEPS)]
    with tempfile.TemporaryDirectory() as cache:
        fmu = cached_fmu("plant", Path(cache))
        unzipdir = extract(str(fmu))
        core, wrapped = [], []
        for _ in range(REPEATS):  # interleaved, so drift hits both alike
            core.append(core_run(torques))
            wrapped.append(fmu_run(fmu, unzipdir, torques))
    core_us = statistics.median(core) * 1e6
    fmu_us = statistics.median(wrapped) * 1e6
    print(f"plant, two modes, {STEPS} steps of {STEP * 1e3:g} ms, median of {REPEATS} runs")
    print(f"  bare core  step + outputs           : {core_us:8.1f} us/step")
    print(f"  FMU        setReal + doStep + getReal: {fmu_us:8.1f} us/step")
    print(f"  FMU wrapper overhead                 : {fmu_us - core_us:8.1f} us/step "
          f"(ratio {fmu_us / core_us:.2f})")


if __name__ == "__main__":
    main()
