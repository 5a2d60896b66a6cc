"""Why the plant uses ETDRK4: cost and accuracy of candidate ZOH step integrators.

Run: ``python benchmarks/bench_integrators.py``. Two-mode plant, 1 s of the
paper-like torque profile at a 1 ms communication step; each method advances one
communication step at a time with the torque held. Accuracy is the largest
deviation from an rtol 1e-11 DOP853 solve at the communication points.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from flexlink.fmus.plant import integrator
from scipy.integrate import solve_ivp

from flexlink.physics import LinkModel, LinkParameters
from flexlink.profiles import paper_like_torque

H = 1e-3
STEPS = 1000


def run(step_fn, x0):
    xs = [x0]
    start = time.perf_counter()
    for k in range(STEPS):
        xs.append(step_fn(xs[-1], paper_like_torque(k * H), k))
    return np.array(xs), (time.perf_counter() - start) / STEPS * 1e6


def main() -> None:
    model = LinkModel(LinkParameters(n_modes=2))
    x0 = np.zeros(model.n_states)

    def ivp(method, rtol):
        def step(x, tau, k):
            return solve_ivp(model.state_derivative, (k * H, (k + 1) * H), x, args=(tau,),
                             method=method, rtol=rtol, atol=rtol * 1e-3).y[:, -1]
        return step

    def rk4(substeps):
        def step(x, tau, k):
            h = H / substeps
            f = model.state_derivative
            for _ in range(substeps):
                k1 = f(0, x, tau)
                k2 = f(0, x + 0.5 * h * k1, tau)
                k3 = f(0, x + 0.5 * h * k2, tau)
                k4 = f(0, x + h * k3, tau)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return x
        return step

    def etd(max_step):
        stepper = integrator.ZohStepper(model, max_internal_step=max_step)
        return lambda x, tau, k: stepper.step(x, tau, H)

    reference, _ = run(ivp("DOP853", 1e-11), x0)
    candidates = {
        "solve_ivp Radau rtol 1e-9": ivp("Radau", 1e-9),
        "solve_ivp LSODA rtol 1e-9": ivp("LSODA", 1e-9),
        "RK4, 5 substeps": rk4(5),
        "RK4, 10 substeps": rk4(10),
        "ETDRK4, 1 ms internal": etd(1e-3),
        "ETDRK4, 0.5 ms internal (chosen)": etd(0.5e-3),
    }
    print(f"two-mode plant, {STEPS} steps of {H * 1e3:g} ms, paper-like torque")
    print(f"{'method':36s} {'us/step':>10s} {'max err theta':>14s} {'max err tip':>12s}")
    for name, fn in candidates.items():
        times = []
        for _ in range(3 if "ETD" in name else 1):
            xs, us = run(fn, x0)
            times.append(us)
        err = xs - reference
        tip = np.abs(err[:, 1:3] @ model.tip_shape).max()
        print(f"{name:36s} {statistics.median(times):10.1f} {np.abs(err[:, 0]).max():14.2e} "
              f"{tip:12.2e}")


if __name__ == "__main__":
    main()
