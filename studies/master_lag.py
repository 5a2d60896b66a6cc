"""One FMU set on every master schedule: the 8 loops against flexlink's Gauss-Seidel loop.

Run: ``python studies/master_lag.py [--steps 0.001 0.0005 0.002] [--stop 5]
[--observer NAME=VALUE ...] [--controller NAME=VALUE ...] [--orders] [--json]``.

Each of the 8 loops (CSMC/FSMC x true/observer states x 1/2 plant modes, ideal
sensor, the FMUs' own parameters but the observer's kind: the paper design, no
master-specific set) runs on flexlink's three schedules (Gauss-Seidel, Jacobi,
step-then-pass) at each step, with the time stamps wired (the preset's). The
observer is the Kalman kind by default (on the test-bed model: its predictions
see the second elastic mode, which the Luenberger kind's one-mode model does not,
and a Jacobi master's step of delay is bridged by them). Each run is held against
the Gauss-Seidel run of the same loop at the same step:

- 2 % settling time within 2 %;
- max |tip deflection| and max |torque| within 10 %;
- final hub angle within 1e-3 rad;
- rms torque at rest (t > 3.5 s) within 2x (or both below 0.05 N m).

With ``--orders``: the observer loop and the true-state loop (FSMC, two modes) on each of
the six orders a step-then-pass master may step plant, observer and controller in
(CoFmuPy's order within a loop is a Python set's), at the first step.

Prints one Markdown table per step (each cell: settling s / max tip mm / max torque
N m / rms torque at rest N m, ``ok`` or the failed criteria) and the counts.
"""

from __future__ import annotations

import argparse
import json
import math

from flexlink.fmus.build import FMU_SPECS, cached_fmu
from flexlink.orchestrator.job import roles_of
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.metrics import summarise
from flexlink.orchestrator.schedules import schedule_named
from flexlink.orchestrator.system import parse_parameter_override, preset

SCHEDULES = ("gauss-seidel", "jacobi", "step-then-pass")
LOOPS = [(c, s, m) for c in ("csmc", "fsmc") for s in ("true", "observer") for m in (1, 2)]
THETA_D = math.pi / 2
#: The bands of the comparison with the Gauss-Seidel loop.
SETTLING_BAND = 0.02
PEAK_BAND = 0.10
FINAL_ANGLE_BAND = 1e-3
REST_FACTOR = 2.0
#: Torque RMS at rest below which two runs count as equally quiet [N m].
QUIET = 0.05


#: The observer's parameters of the one set (see the module notes).
ONE_SET = {"kind": "kalman"}


def run(loop: tuple[str, str, int], schedule: str, step: float, stop: float,
        fmus: dict, observer: dict | None = None, controller: dict | None = None) -> dict:
    """The summary of one loop on one schedule, with its final hub angle. ``controller``:
    parameters of the controller on top of its defaults (none by default)."""
    spec = preset(*loop, step=step, stop=stop)
    spec.instances["observer"].parameters.update(
        {"communication_step": step, **(ONE_SET if observer is None else observer)})
    spec.instances["controller"].parameters.update(controller or {})
    result = CoSimulation(spec, fmus, schedule=schedule_named(schedule)).run()
    metrics = summarise(result, roles_of(spec), THETA_D) if result.values is not None else {}
    metrics["complete"] = result.complete
    metrics["final_angle"] = (float(result.column("plant.theta")[-1])
                              if result.complete else math.nan)
    return metrics


def failures(ours: dict, reference: dict) -> list[str]:
    """The criteria ``ours`` misses against the Gauss-Seidel ``reference``."""
    if not ours["complete"]:
        return ["failed"]
    missed = []

    def within(key, band):
        a, b = ours.get(key), reference.get(key)
        return a is not None and b is not None and abs(a - b) <= band * abs(b)

    if not within("settling_time", SETTLING_BAND):
        missed.append("settling")
    if not within("max_abs_tip_deflection", PEAK_BAND):
        missed.append("tip")
    if not within("max_abs_torque", PEAK_BAND):
        missed.append("torque")
    if not abs(ours["final_angle"] - reference["final_angle"]) <= FINAL_ANGLE_BAND:
        missed.append("angle")
    a, b = ours.get("rms_torque_at_rest"), reference.get("rms_torque_at_rest")
    quiet = a is not None and b is not None and (max(a, b) <= QUIET
                                                 or (a <= REST_FACTOR * b
                                                     and b <= REST_FACTOR * a))
    if not quiet:
        missed.append("rest")
    return missed


def cell(metrics: dict, missed: list[str]) -> str:
    if not metrics["complete"]:
        return "failed"

    def fmt(value, scale=1.0, digits=3):
        return "-" if value is None else f"{value * scale:.{digits}g}"

    return (f"{fmt(metrics['settling_time'])} / {fmt(metrics['max_abs_tip_deflection'], 1e3)}"
            f" / {fmt(metrics['max_abs_torque'])} / {fmt(metrics['rms_torque_at_rest'], 1, 2)}"
            f" {'ok' if not missed else ','.join(missed)}")


def study(steps, stop: float, observer: dict | None = None,
          controller: dict | None = None) -> dict:
    fmus = {key: cached_fmu(key) for key in FMU_SPECS}
    table = {}
    for step in steps:
        for loop in LOOPS:
            runs = {name: run(loop, name, step, stop, fmus, observer, controller)
                    for name in SCHEDULES}
            for name in SCHEDULES:
                missed = [] if name == "gauss-seidel" else failures(runs[name],
                                                                    runs["gauss-seidel"])
                table[step, loop, name] = (runs[name], missed)
    return table


def orders(step: float, stop: float, observer: dict | None = None) -> None:
    """Print the default loops on every step-then-pass order against Gauss-Seidel."""
    import itertools

    from flexlink.orchestrator.schedules import StepThenPass

    fmus = {key: cached_fmu(key) for key in FMU_SPECS}
    print(f"\n### step-then-pass orders, step {step * 1e3:g} ms\n")
    print("| loop | order | cell |\n|---|---|---|")
    for loop in (("fsmc", "observer", 2), ("fsmc", "true", 2)):
        reference = run(loop, "gauss-seidel", step, stop, fmus, observer)
        for order in itertools.permutations(("plant", "observer", "controller")):
            spec = preset(*loop, step=step, stop=stop)
            spec.instances["observer"].parameters.update(
                {"communication_step": step, **(ONE_SET if observer is None else observer)})
            result = CoSimulation(spec, fmus, schedule=StepThenPass(order)).run()
            metrics = summarise(result, roles_of(spec), THETA_D)
            metrics["complete"] = result.complete
            metrics["final_angle"] = (float(result.column("plant.theta")[-1])
                                      if result.complete else math.nan)
            print(f"| {' '.join(map(str, loop))} | {', '.join(order)} | "
                  f"{cell(metrics, failures(metrics, reference))} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=float, nargs="+", default=[1e-3, 0.5e-3, 2e-3])
    parser.add_argument("--stop", type=float, default=5.0)
    parser.add_argument("--observer", nargs="*", metavar="NAME=VALUE", default=None,
                        help="the observer's parameters instead of the one set's "
                             "(kind=kalman); values read as TOML")
    parser.add_argument("--controller", nargs="*", metavar="NAME=VALUE", default=None,
                        help="parameters of the controller on top of its defaults (e.g. "
                             "lag_correction=false); values read as TOML")
    parser.add_argument("--orders", action="store_true",
                        help="the default loops on each step-then-pass order instead")
    parser.add_argument("--json", action="store_true", help="print the table as JSON")
    args = parser.parse_args()
    observer = None
    if args.observer is not None:
        observer = {}
        for text in args.observer:
            _, name, value = parse_parameter_override(f"observer.{text}")
            observer[name] = value
    controller = {}
    for text in args.controller or ():
        _, name, value = parse_parameter_override(f"controller.{text}")
        controller[name] = value
    if args.orders:
        orders(args.steps[0], args.stop, observer)
        return
    table = study(args.steps, args.stop, observer, controller)
    if args.json:
        print(json.dumps([{"step": step, "loop": list(loop), "schedule": name,
                           "metrics": metrics, "missed": missed}
                          for (step, loop, name), (metrics, missed) in table.items()],
                         default=str))
        return
    for step in args.steps:
        print(f"\n### step {step * 1e3:g} ms (settling s / max tip mm / max torque N m / "
              "rms torque at rest N m)\n")
        print("| loop | " + " | ".join(SCHEDULES) + " |")
        print("|---|" + "---|" * len(SCHEDULES))
        held = {name: 0 for name in SCHEDULES[1:]}
        for loop in LOOPS:
            cells = []
            for name in SCHEDULES:
                metrics, missed = table[step, loop, name]
                cells.append(cell(metrics, missed))
                if name != "gauss-seidel" and not missed:
                    held[name] += 1
            print(f"| {loop[0]} {loop[1]} {loop[2]} mode(s) | " + " | ".join(cells) + " |")
        print("\nwithin the bands of the Gauss-Seidel loop: "
              + ", ".join(f"{name} {count}/{len(LOOPS)}" for name, count in held.items()))


if __name__ == "__main__":
    main()
