"""What the encoder costs: per sample (core, FMU through fmpy) and in the default job.

Run: ``python benchmarks/bench_encoder.py [--repeats N]``. Medians of ``N`` rounds:

- the bare core, one sample (``output`` + ``advance``): a 12-bit encoder without
  noise, and with noise (the counter-based Gaussian of ``fmus/encoder/noise.py``);
- the FMU through fmpy, per sample: ``doStep`` alone, and ``setReal(theta)`` +
  ``getReal(theta_measured)`` + ``doStep`` (what a master pays per step);
- the default job as a user pays it, whole process from the shell
  (``flexlink cosim run --rerun off``), with ``--sensor ideal`` and ``--sensor
  encoder`` (12-bit, noise 1e-4 rad), interleaved in each round, and their loops
  (µs per step, from each run's ``summary.json``).

The FMU builds are cached before the first round and excluded.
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

from flexlink.fmus.build import cached_fmu
from flexlink.fmus.encoder.core import EncoderCore
from fmu_session import initialized_slave

FLEXLINK = [sys.executable, "-m", "flexlink"]
STEP = 1e-3
SAMPLES = 5000
ENCODER = ["--param", "sensor.counts_per_revolution=4096", "--param", "sensor.noise_std=1e-4"]


def _theta(k: int) -> float:
    return 1e-4 * k


def core_run(noise_std: float) -> float:
    core = EncoderCore(4096, noise_std=noise_std, seed=1)
    start = time.perf_counter()
    for k in range(SAMPLES):
        theta = _theta(k)
        core.output(theta)
        core.advance(theta)
    return (time.perf_counter() - start) / SAMPLES


def fmu_run(fmu: Path, unzipdir: str) -> tuple[float, float]:
    def configure(slave, vr):
        slave.setReal([vr["noise_std"]], [1e-4])

    slave, vr = initialized_slave(fmu, unzipdir, configure)
    theta_vr, out_vr = [vr["theta"]], [vr["theta_measured"]]
    t, in_step = 0.0, 0.0
    start = time.perf_counter()
    for k in range(SAMPLES):
        slave.setReal(theta_vr, [_theta(k)])
        slave.getReal(out_vr)
        tic = time.perf_counter()
        slave.doStep(t, STEP)
        in_step += time.perf_counter() - tic
        t += STEP
    cycle = (time.perf_counter() - start) / SAMPLES
    slave.terminate()
    slave.freeInstance()
    return cycle, in_step / SAMPLES


def job(out: Path, env: dict, *args: str) -> tuple[float, float]:
    """Wall time of the whole process and its loop per step [s]."""
    start = time.perf_counter()
    proc = subprocess.run([*FLEXLINK, "cosim", "run", "--rerun", "off", "--out", str(out),
                           "--json", *args], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"cosim run {' '.join(args)} failed: {proc.stderr}")
    summary = json.loads(proc.stdout)
    return wall, summary["loop_time"] / round(summary["stop"] / summary["step"])


def main() -> None:
    from fmpy import extract

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    repeats = parser.parse_args().repeats
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"
        env = {**os.environ, "FLEXLINK_CACHE": str(cache)}
        os.environ["FLEXLINK_CACHE"] = str(cache)
        fmu = cached_fmu("encoder", cache)
        for key in ("plant", "observer", "fsmc"):
            cached_fmu(key, cache)
        unzipdir = extract(str(fmu))
        rows: dict[str, list[float]] = {}
        for _ in range(repeats):
            for noise in (0.0, 1e-4):
                rows.setdefault(f"core {noise}", []).append(core_run(noise))
            cycle, step = fmu_run(fmu, unzipdir)
            rows.setdefault("fmu cycle", []).append(cycle)
            rows.setdefault("fmu step", []).append(step)
            for name, args in (("ideal", ["--sensor", "ideal"]),
                               ("encoder", ["--sensor", "encoder", *ENCODER])):
                wall, loop = job(Path(tmp) / name, env, *args)
                rows.setdefault(f"{name} wall", []).append(wall)
                rows.setdefault(f"{name} loop", []).append(loop)
    med = {k: statistics.median(v) for k, v in rows.items()}
    print(f"encoder, medians of {repeats} interleaved rounds")
    print(f"  bare core, 12-bit, no noise            : {med['core 0.0'] * 1e6:8.2f} us/sample")
    print(f"  bare core, 12-bit, noise 1e-4 rad      : {med['core 0.0001'] * 1e6:8.2f} us/sample")
    print(f"  FMU doStep alone                       : {med['fmu step'] * 1e6:8.2f} us/sample")
    print(f"  FMU setReal + getReal + doStep         : {med['fmu cycle'] * 1e6:8.2f} us/sample")
    print("  default job, whole process (--rerun off):")
    for name in ("ideal", "encoder"):
        print(f"    --sensor {name:<8}: {med[f'{name} wall']:6.2f} s, loop "
              f"{med[f'{name} loop'] * 1e6:6.1f} us/step")
    print(f"    encoder / ideal   : {med['encoder wall'] / med['ideal wall']:6.3f} (process), "
          f"{med['encoder loop'] / med['ideal loop']:6.3f} (loop)")


if __name__ == "__main__":
    main()
