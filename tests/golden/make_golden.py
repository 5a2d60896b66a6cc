"""Write the golden references of tests/golden/ from the independent transcriptions.

    python -m tests.golden.make_golden [--only plant,csmc,fsmc,observer,kalman_observer,
                                                encoder,closed-loop]

Regenerating is a deliberate act (a reviewed commit of the changed files), never done
by the tests. Nothing here imports flexlink: the references come from
``tests/independent/`` (see its docstring and README.md beside this file).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..independent import control, observer
from ..independent.link import Link

HERE = Path(__file__).resolve().parent
STEP = 1e-3
STOP = 1.0
#: |fmu - ref| <= RelTol * max |ref| per output (README.md: how each was chosen)
REL_TOL = {"FlexlinkPlant": 3e-4, "FlexlinkCsmc": 1e-10, "FlexlinkFsmc": 1e-10,
           "FlexlinkObserver": 5e-10, "FlexlinkKalmanObserver": 1e-7, "FlexlinkEncoder": 1e-15}
PLANT_OUTPUTS = ("theta", "q1", "q2", "theta_dot", "q1_dot", "q2_dot", "tip_deflection",
                 "tip_x", "tip_y", "energy")
CONTROLLER_OUTPUTS = {"FlexlinkCsmc": ("tau", "s", "phi"),
                      "FlexlinkFsmc": ("tau", "s", "phi", "eta", "alpha", "w")}
OBSERVER_OUTPUTS = ("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat", "innovation")


def times() -> np.ndarray:
    return np.arange(round(STOP / STEP) + 1) * STEP


def golden_torque(t: float) -> float:
    """The plant's input: off until 0.02 s, a rise, a decay and a braking swing [N m]."""
    if t < 0.02:
        return 0.0
    s = t - 0.02
    return 180.0 * (1.0 - math.exp(-s / 0.03)) * (math.exp(-s / 0.3)
                                                   - 0.4 * math.sin(2.0 * math.pi * s / 0.9))


def golden_states(t: float) -> tuple[float, float, float, float]:
    """The controllers' input: a smooth rise to pi/2 with a decaying 7 Hz vibration and a
    small overshoot, so e_n and s_n sweep the fuzzy systems' ranges."""
    theta_d, tc = math.pi / 2, 0.06
    bump = 0.04 * theta_d * math.sin(math.pi * min(t, 0.5) / 0.5) ** 2 * (t > 0.15)
    bump_dot = (0.04 * theta_d * math.pi / 0.5 * math.sin(2 * math.pi * t / 0.5)
                if 0.15 < t < 0.5 else 0.0)
    theta = theta_d * (1.0 - (1.0 + t / tc) * math.exp(-t / tc)) + bump
    theta_dot = theta_d * t / tc**2 * math.exp(-t / tc) + bump_dot
    w, decay = 2 * math.pi * 7.0, 0.5
    q = 0.002 * math.sin(w * t) * math.exp(-t / decay)
    q_dot = 0.002 * math.exp(-t / decay) * (w * math.cos(w * t) - math.sin(w * t) / decay)
    return theta, q, theta_dot, q_dot


def write_csv(path: Path, names, columns) -> None:
    data = np.column_stack(columns)
    with open(path, "w") as fh:
        fh.write(",".join(f'"{n}"' for n in names) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.17g")


def write_run(model: str, inputs: dict, outputs: dict) -> None:
    t = times()
    write_csv(HERE / f"{model}_in.csv", ["time", *inputs], [t, *inputs.values()])
    write_csv(HERE / f"{model}_ref.csv", ["time", *outputs], [t, *outputs.values()])
    (HERE / f"{model}_ref.opt").write_text(
        f"StartTime, 0.0\nStopTime, {STOP}\nStepSize, {STEP}\nRelTol, {REL_TOL[model]}\n")
    print(f"wrote {model}: {len(t)} rows, outputs {', '.join(outputs)}", flush=True)


# The FMI cross-check convention (fmpy.simulate_fmu, fmusim): the inputs of t_0 are set in
# initialization mode and the outputs recorded as row 0; then, for each k, set u(t_k),
# doStep(t_k, h) and record the outputs as row k+1. Row k+1 of a model with direct
# feedthrough therefore holds its outputs at t_(k+1) computed from the inputs of t_k.

def plant() -> dict:
    t = times()
    tau = np.array([golden_torque(float(s)) for s in t])
    link = Link(n_modes=2)
    states = link.simulate_zoh(np.zeros(6), tau[:-1], STEP, rtol=1e-11, method="Radau")
    tips = np.array([link.tip(x) for x in states])
    out = dict(zip(PLANT_OUTPUTS[:6], states.T, strict=True))
    out.update(tip_deflection=tips[:, 0], tip_x=tips[:, 1], tip_y=tips[:, 2],
               energy=np.array([link.energy(x) for x in states]),
               sample_time=t,  # the outputs' time stamp: the time they are for
               torque_lead=np.zeros(len(t)))  # no stamp on tau: no lead
    write_run("FlexlinkPlant", {"tau": tau, "tau_time": np.full(len(t), -1.0)}, out)
    return {"theta": states[:, 0], "tau": tau}


def controller(model: str) -> None:
    t = times()
    u = np.array([golden_states(float(s)) for s in t])
    fuzzy = model == "FlexlinkFsmc"
    law = control.PaperController(fuzzy=fuzzy, F3=7.5 if fuzzy else 12.5)
    names = CONTROLLER_OUTPUTS[model]
    rows = [[law.outputs(0.0, u[0])[n] for n in names]]
    for k in range(len(t) - 1):
        law.advance(float(t[k]), STEP, u[k])
        rows.append([law.outputs(float(t[k + 1]), u[k])[n] for n in names])
    rows = np.array(rows)
    # no time stamp (-1): the states are taken as of the controller's time
    inputs = dict(zip(("theta", "q1", "theta_dot", "q1_dot"), u.T, strict=True))
    outputs = dict(zip(names, rows.T, strict=True))
    # the torque's stamp after phi: the common outputs' last, before the FSMC's own
    outputs = {**{n: outputs[n] for n in names[:3]}, "tau_time": t,
               **{n: outputs[n] for n in names[3:]}}
    write_run(model, {**inputs, "state_time": np.full(len(t), -1.0),
                      "torque_lead": np.zeros(len(t))}, outputs)


def _write_observer_run(model: str, signals: dict, rows: list) -> None:
    """An observer's reference: its inputs without time stamps (-1: taken as of the
    observer's time; the estimates are for it) and ``rows`` of the four estimates and the
    innovation."""
    t = times()
    rows = np.array(rows)
    write_run(model, {"theta": signals["theta"], "tau": signals["tau"],
                      "theta_time": np.full(len(t), -1.0), "tau_time": np.full(len(t), -1.0),
                      "torque_lead": np.zeros(len(t))},
              {**dict(zip(OBSERVER_OUTPUTS[:4], rows.T[:4], strict=True)), "estimate_time": t,
               "innovation": rows.T[4]})


def observer_run(signals: dict) -> None:
    theta, tau = signals["theta"], signals["tau"]
    est = observer.Luenberger(observer.DEFAULT_POLES, (0.1, 0.004, 0.2, 0.5), STEP,
                              startup_time=observer.STARTUP_TIME)
    rows = [[*est.correct(float(theta[0])), est.innovation]]
    for k in range(len(theta) - 1):
        est.correct(float(theta[k]))          # u(t_k) set: corrected at once
        est.predict(float(tau[k]), STEP)       # doStep: predict ...
        rows.append([*est.correct(float(theta[k])), est.innovation])  # ... theta_k held
    _write_observer_run("FlexlinkObserver", signals, rows)


def kalman_observer_run(signals: dict) -> None:
    """The Kalman observer at its defaults: the test-bed model (two modes at 1 ms), R =
    floor^2 = 1e-10, both process noises 9e-6, the time-varying filter from P0 =
    diag(0.1, 0.01, 0.01, 1, 1, 1)^2 at the samples before 0.02 s, the steady-state gain
    from then on; prior (0.1, 0.004, 0, 0.2, 0.5, 0). Input and convention as the
    observer's: at each sample the prior is corrected with the theta held (the one set
    at the sample before, then the new one), and the corrected estimate predicted."""
    theta, tau = signals["theta"], signals["tau"]
    r, h = 1e-5 ** 2, STEP
    ad, bd, qd, steady = observer.kalman_design(2, r, 9e-6, 9e-6, h)
    startup = round(observer.STARTUP_TIME / h)
    p0 = np.diag(np.square([0.1, 0.01, 0.01, 1.0, 1.0, 1.0]))
    gains = observer.time_varying_gains(ad, qd, r, p0, startup)
    published = [0, 1, 3, 4]
    prior = np.array([0.1, 0.004, 0.0, 0.2, 0.5, 0.0])
    rows = []
    for k in range(len(theta)):
        gain = gains[k] if k < startup else steady
        held = float(theta[max(k - 1, 0)])  # doStep reached t_k with theta_(k-1) held
        rows.append([*(prior + gain * (held - prior[0]))[published], held - prior[0]])
        if k + 1 < len(theta):  # u(t_k) set: corrected, then predicted over the step
            prior = ad @ (prior + gain * (float(theta[k]) - prior[0])) + bd * float(tau[k])
    _write_observer_run("FlexlinkKalmanObserver", signals, rows)


def encoder_run(signals: dict) -> None:
    """The encoder at its defaults (4096 counts, no noise, bias or delay): the plant
    reference's theta rounded half up to the count, q = 2 pi / 4096, by numpy. The FMU
    has no feedthrough delay here, so row k+1 is the count of theta(t_k) (the input held)."""
    theta = signals["theta"]
    q = 2.0 * math.pi / 4096
    counted = np.floor(theta / q + 0.5) * q
    out = np.concatenate([counted[:1], counted[:-1]])
    # no time stamp on theta (-1): none passed on either
    none = np.full(len(theta), -1.0)
    write_run("FlexlinkEncoder", {"theta": theta, "theta_time": none},
              {"theta_measured": out, "measured_time": none})


# ------------------------------------------------------------- closed-loop figures
def metrics(t, theta, tip, tau, errors, theta_d=math.pi / 2) -> dict:
    outside = np.nonzero(np.abs(theta - theta_d) > 0.02 * theta_d)[0]
    if not len(outside):
        settling = float(t[0])
    else:
        settling = float(t[outside[-1] + 1]) if outside[-1] + 1 < len(t) else None
    late = t > 0.1
    return {"settling_time": settling,
            "overshoot": max(0.0, float(np.max(theta)) - theta_d) / theta_d * 100.0,
            "max_abs_tip_deflection": float(np.max(np.abs(tip))),
            "max_abs_torque": float(np.max(np.abs(tau))),
            "max_abs_estimation_error": {k: float(np.max(np.abs(v[late])))
                                         for k, v in errors.items()}}


def closed_loop(kind: str, states: str, modes: int, stop: float = 5.0) -> dict:
    """Gauss-Seidel at 1 ms: plant -> observer -> controller at t_k, then all step."""
    link = Link(n_modes=modes)
    n = modes + 1
    law = control.PaperController(fuzzy=kind == "fsmc", F3=7.5 if kind == "fsmc" else 12.5)
    est = observer.Luenberger(observer.DEFAULT_POLES, (0.1, 0.004, 0.2, 0.5), STEP,
                              startup_time=observer.STARTUP_TIME)
    steps = round(stop / STEP)
    x = np.zeros(2 * n)
    rec = {k: np.empty(steps + 1) for k in ("theta", "tip", "tau", "e0", "e1", "e2", "e3")}
    from scipy.integrate import solve_ivp

    for k in range(steps + 1):
        t = k * STEP
        true = np.array([x[0], x[1], x[n], x[n + 1]])
        xhat = est.correct(float(x[0]))
        used = xhat if states == "observer" else true
        tau = law.outputs(t, used)["tau"]
        rec["theta"][k], rec["tip"][k], rec["tau"][k] = x[0], link.tip(x)[0], tau
        for i in range(4):
            rec[f"e{i}"][k] = xhat[i] - true[i]
        if k == steps:
            break
        law.advance(t, STEP, used)
        est.predict(tau, STEP)
        sol = solve_ivp(link.derivative, (t, t + STEP), x, args=(tau,), method="DOP853",
                        rtol=1e-10, atol=1e-13)
        x = sol.y[:, -1]
    t = np.arange(steps + 1) * STEP
    errors = dict(zip(("theta", "q1", "theta_dot", "q1_dot"),
                      (rec[f"e{i}"] for i in range(4)), strict=True))
    return metrics(t, rec["theta"], rec["tip"], rec["tau"], errors)


def closed_loops() -> None:
    figures = {}
    for kind in ("csmc", "fsmc"):
        for states in ("true", "observer"):
            for modes in (1, 2):
                start = time.perf_counter()
                figures[f"{kind}-{states}-{modes}"] = closed_loop(kind, states, modes)
                print(f"closed loop {kind}-{states}-{modes}: "
                      f"{figures[f'{kind}-{states}-{modes}']} "
                      f"({time.perf_counter() - start:.0f} s)", flush=True)
    (HERE / "closed_loop.json").write_text(json.dumps(
        {"what": "paper's loop, 1 ms, 5 s, theta_d = pi/2, the default parameters; "
                 "independent plant (DOP853 rtol 1e-10), laws and observer",
         "runs": figures}, indent=1, sort_keys=True) + "\n")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", default="plant,csmc,fsmc,observer,kalman_observer,encoder,"
                                           "closed-loop")
    parts = set(parser.parse_args().only.split(","))
    signals = None
    if parts & {"plant", "observer", "kalman_observer", "encoder"}:
        signals = plant()
    if "csmc" in parts:
        controller("FlexlinkCsmc")
    if "fsmc" in parts:
        controller("FlexlinkFsmc")
    if "observer" in parts:
        observer_run(signals)
    if "kalman_observer" in parts:
        kalman_observer_run(signals)
    if "encoder" in parts:
        encoder_run(signals)
    if "closed-loop" in parts:
        closed_loops()
    return 0


if __name__ == "__main__":
    sys.exit(main())
