"""One FMU set on every master: the 8 loops against flexlink's Gauss-Seidel loop.

Run: ``python studies/master_lag.py [--steps 0.001 0.0005 0.002] [--stop 5]
[--sensors ideal encoder] [--hosts ...] [--observer NAME=VALUE ...]
[--controller NAME=VALUE ...] [--orders] [--json] [--load FILE] [--write-figures]``.

Each of the 8 loops (CSMC/FSMC x true/observer states x 1/2 plant modes), behind an
ideal sensor and behind the 12-bit encoder, with the loop set bound
(:data:`flexlink.orchestrator.parameter_sets.LOOP_SET`, as ``flexlink export``
binds it: one FMU set for every master, the time stamps wired), runs at each step
on each host:

- flexlink's three schedules (``gauss-seidel``, ``jacobi``, ``step-then-pass``);
- ``libcosim``: OSP libcosim (libcosimpy) running the loop's SSP package;
- ``fmpy-ssp``: fmpy's ``simulate_ssp`` running the same package.

Each run is held against flexlink's Gauss-Seidel run of the same loop, sensor and
step:

- 2 % settling time within 2 %;
- max |tip deflection| and max |torque| within 10 %;
- final hub angle within 1e-3 rad;
- rms torque at rest (t > 3.5 s) within 2x (or both below 0.05 N m).

With ``--orders``: the observer loop and the true-state loop (FSMC, two modes) on each of
the six orders a step-then-pass master may step plant, observer and controller in
(CoFmuPy's order within a loop is a Python set's), at the first step.

Prints one Markdown table per step and sensor (each cell: settling s / max tip mm /
max torque N m / rms torque at rest N m, ``ok`` or the failed criteria) and the
counts. ``--write-figures`` writes what each host measured at 1 ms (the defaults:
every host, both sensors) to :data:`FIGURES`, which the export's README quotes.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

from flexlink.fmus.build import FMU_SPECS, cached_fmu
from flexlink.orchestrator.job import roles_of
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.metrics import summarise
from flexlink.orchestrator.parameter_sets import LOOP_SET, ParameterSet, bind_set
from flexlink.orchestrator.schedules import schedule_named
from flexlink.orchestrator.system import (
    parse_parameter_override,
    preset,
    use_kalman_observer_fmu,
)

SCHEDULES = ("gauss-seidel", "jacobi", "step-then-pass")
FOREIGN = ("libcosim", "fmpy-ssp")
HOSTS = SCHEDULES + FOREIGN
SENSORS = ("ideal", "encoder")
LOOPS = [(c, s, m) for c in ("csmc", "fsmc") for s in ("true", "observer") for m in (1, 2)]
THETA_D = math.pi / 2
#: The bands of the comparison with the Gauss-Seidel loop.
SETTLING_BAND = 0.02
PEAK_BAND = 0.10
FINAL_ANGLE_BAND = 1e-3
REST_FACTOR = 2.0
#: Torque RMS at rest below which two runs count as equally quiet [N m].
QUIET = 0.05
#: The figures the export's README quotes (``--write-figures``).
FIGURES = Path(__file__).resolve().parents[1] / "flexlink" / "export" / "loop_figures.json"


def loop_spec(loop: tuple[str, str, int], step: float, stop: float, sensor: str = "ideal",
              observer: dict | None = None, controller: dict | None = None):
    """The loop with the loop set bound as the exporter binds it (``observer``,
    ``controller``: their parameters given first, over the set's)."""
    spec = preset(*loop, step=step, stop=stop, sensor=sensor)
    spec.instances["observer"].parameters.update(observer or {})
    spec.instances["controller"].parameters.update(controller or {})
    bind_set(spec, roles_of(spec), ParameterSet("any", step, LOOP_SET))
    return use_kalman_observer_fmu(spec)


def run_spec(spec, host: str, fmus: dict, schedule=None):
    """The :class:`~flexlink.orchestrator.master.RunResult` of ``spec`` on ``host``."""
    if host in FOREIGN:
        from flexlink.export import simulate_ssp_fmpy, simulate_ssp_libcosim, write_ssp

        with tempfile.TemporaryDirectory() as tmp:
            ssp = write_ssp(spec, fmus, Path(tmp) / "loop.ssp")
            runner = simulate_ssp_libcosim if host == "libcosim" else simulate_ssp_fmpy
            return runner(ssp, spec.step, spec.stop)
    return CoSimulation(spec, fmus, schedule=schedule or schedule_named(host)).run()


def measure(spec, result) -> dict:
    """The run's summary with ``complete`` and its final hub angle."""
    complete = (result.error is None and result.values is not None
                and bool(math.isclose(result.time[-1], spec.stop, rel_tol=1e-9))
                and bool((abs(result.values) < math.inf).all()))
    metrics = summarise(result, roles_of(spec), THETA_D) if complete else {}
    metrics["complete"] = complete
    metrics["final_angle"] = float(result.column("plant.theta")[-1]) if complete else math.nan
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


def study(steps, stop: float, sensors=SENSORS, hosts=HOSTS,
          observer: dict | None = None, controller: dict | None = None) -> dict:
    """``{(step, sensor, loop, host): (metrics, missed)}`` (Gauss-Seidel always runs)."""
    fmus = {key: cached_fmu(key) for key in FMU_SPECS}
    table = {}
    for step in steps:
        for sensor in sensors:
            for loop in LOOPS:
                spec = loop_spec(loop, step, stop, sensor, observer, controller)
                reference = measure(spec, run_spec(spec, "gauss-seidel", fmus))
                table[step, sensor, loop, "gauss-seidel"] = (reference, [])
                for host in hosts:
                    if host != "gauss-seidel":
                        # a loop flexlink refuses, a foreign master may abort on
                        ours = {"complete": False}
                        if reference["complete"]:
                            try:
                                ours = measure(spec, run_spec(spec, host, fmus))
                            except Exception:  # noqa: BLE001 - a foreign master's failed step
                                pass
                        table[step, sensor, loop, host] = (ours, failures(ours, reference))
    return table


def load(path: Path) -> dict:
    """The table of an earlier ``--json`` run (libcosim's log lines on the same stdout
    are skipped)."""
    text = next(line for line in reversed(path.read_text().splitlines())
                if line.startswith("[{"))
    return {(row["step"], row["sensor"], tuple(row["loop"]), row["host"]):
            (row["metrics"], row["missed"]) for row in json.loads(text)}


def figures(table: dict, step: float) -> dict:
    """Per host and sensor at ``step``: loops within all bands, and the worst deviation
    of each criterion from the Gauss-Seidel run (the export's README lines)."""
    out: dict = {"step": step, "stop": None, "hosts": {}}
    for (s, sensor, loop, host), (ours, missed) in table.items():
        if s != step or host == "gauss-seidel":
            continue
        reference = table[s, sensor, loop, "gauss-seidel"][0]
        entry = out["hosts"].setdefault(host, {}).setdefault(sensor, {
            "loops": 0, "within": 0, "failed": 0, "settling": 0.0, "peaks": 0.0,
            "final_angle": 0.0, "rest_ratio": [math.inf, 0.0], "missed": {}})
        entry["loops"] += 1
        entry["within"] += not missed
        for name in missed:
            entry["missed"][name] = entry["missed"].get(name, 0) + 1
        if not ours["complete"]:
            entry["failed"] += 1
            continue
        entry["settling"] = max(entry["settling"], abs(ours["settling_time"]
                                                       / reference["settling_time"] - 1.0))
        entry["peaks"] = max(entry["peaks"], *(abs(ours[k] / reference[k] - 1.0) for k in (
            "max_abs_tip_deflection", "max_abs_torque")))
        entry["final_angle"] = max(entry["final_angle"],
                                   abs(ours["final_angle"] - reference["final_angle"]))
        ratio = ours["rms_torque_at_rest"] / reference["rms_torque_at_rest"]
        entry["rest_ratio"] = [min(entry["rest_ratio"][0], ratio),
                               max(entry["rest_ratio"][1], ratio)]
    return out


def orders(step: float, stop: float, observer: dict | None = None) -> None:
    """Print the default loops on every step-then-pass order against Gauss-Seidel."""
    import itertools

    from flexlink.orchestrator.schedules import StepThenPass

    fmus = {key: cached_fmu(key) for key in FMU_SPECS}
    print(f"\n### step-then-pass orders, step {step * 1e3:g} ms\n")
    print("| loop | order | cell |\n|---|---|---|")
    for loop in (("fsmc", "observer", 2), ("fsmc", "true", 2)):
        spec = loop_spec(loop, step, stop, observer=observer)
        reference = measure(spec, run_spec(spec, "gauss-seidel", fmus))
        for order in itertools.permutations(("plant", "observer", "controller")):
            metrics = measure(spec, run_spec(spec, "step-then-pass", fmus, StepThenPass(order)))
            print(f"| {' '.join(map(str, loop))} | {', '.join(order)} | "
                  f"{cell(metrics, failures(metrics, reference))} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=float, nargs="+", default=[1e-3, 0.5e-3, 2e-3])
    parser.add_argument("--stop", type=float, default=5.0)
    parser.add_argument("--sensors", nargs="+", choices=SENSORS, default=list(SENSORS))
    parser.add_argument("--hosts", nargs="+", choices=HOSTS, default=list(HOSTS))
    parser.add_argument("--observer", nargs="*", metavar="NAME=VALUE", default=None,
                        help="observer parameters over the loop set's; values read as TOML")
    parser.add_argument("--controller", nargs="*", metavar="NAME=VALUE", default=None,
                        help="controller parameters over its defaults (e.g. "
                             "lag_correction=false); values read as TOML")
    parser.add_argument("--orders", action="store_true",
                        help="the default loops on each step-then-pass order instead")
    parser.add_argument("--json", action="store_true", help="print the table as JSON")
    parser.add_argument("--load", type=Path, metavar="FILE",
                        help="print (or --write-figures) the table of an earlier --json run "
                             "instead of running")
    parser.add_argument("--write-figures", action="store_true",
                        help=f"write the 1 ms figures per host to {FIGURES.name}")
    args = parser.parse_args()
    observer, controller = ({name: value for _, name, value in (
        parse_parameter_override(f"{role}.{text}") for text in given)} if given is not None
        else None for role, given in (("observer", args.observer),
                                      ("controller", args.controller)))
    if args.orders:
        orders(args.steps[0], args.stop, observer)
        return
    if args.write_figures and (observer or controller or 1e-3 not in args.steps or args.stop != 5.0
                               or set(args.hosts) != set(HOSTS)
                               or set(args.sensors) != set(SENSORS)):
        parser.error("--write-figures: the figures are of the defaults (1 ms among --steps, "
                     "--stop 5, every host and sensor, no --observer or --controller)")
    table = (load(args.load) if args.load
             else study(args.steps, args.stop, args.sensors, args.hosts, observer, controller))
    if args.load:  # what the file holds: its steps, sensors and hosts
        args.steps = sorted({step for step, *_ in table}, reverse=True)
        args.sensors = [s for s in SENSORS if any(key[1] == s for key in table)]
        args.hosts = [h for h in HOSTS if any(key[3] == h for key in table)]
    if args.write_figures:
        written = figures(table, 1e-3)
        written["stop"] = args.stop
        FIGURES.write_text(json.dumps(written, indent=1, sort_keys=True) + "\n")
    if args.json:
        print(json.dumps([{"step": step, "sensor": sensor, "loop": list(loop), "host": host,
                           "metrics": metrics, "missed": missed}
                          for (step, sensor, loop, host), (metrics, missed) in table.items()],
                         default=str))
        return
    hosts = [h for h in HOSTS if h == "gauss-seidel" or h in args.hosts]
    for step in args.steps:
        for sensor in args.sensors:
            print(f"\n### step {step * 1e3:g} ms, {sensor} sensor (settling s / max tip mm / "
                  "max torque N m / rms torque at rest N m)\n")
            print("| loop | " + " | ".join(hosts) + " |")
            print("|---|" + "---|" * len(hosts))
            held = {name: 0 for name in hosts[1:]}
            for loop in LOOPS:
                cells = []
                for name in hosts:
                    metrics, missed = table[step, sensor, loop, name]
                    cells.append(cell(metrics, missed))
                    if name != "gauss-seidel" and not missed:
                        held[name] += 1
                print(f"| {loop[0]} {loop[1]} {loop[2]} mode(s) | " + " | ".join(cells) + " |")
            print("\nwithin the bands of the Gauss-Seidel loop: "
                  + ", ".join(f"{name} {count}/{len(LOOPS)}" for name, count in held.items()))


if __name__ == "__main__":
    main()
