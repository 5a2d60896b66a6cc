"""The README of an export bundle: what is in it, which master it is for, how to run it.

Written with placeholders only (no path of the machine that exported it): the
two optional host lines come from
:data:`~flexlink.export.host.HOST_ENVIRONMENT_TEMPLATE`, and
``flexlink export --host-env`` prints the real ones where it runs.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..orchestrator.parameter_sets import LOOP_SET, validated_steps_text
from .host import HOST_ENVIRONMENT_TEMPLATE

__all__ = ["readme_text", "readme_text_fmi3", "measured_lines", "MASTER_TEXT", "NO_SSP_FMI3",
           "LOOP_FIGURES"]

#: What ``studies/master_lag.py --write-figures`` measured of the loop set on each host
#: (the 8 loops at 1 ms against flexlink's Gauss-Seidel run), which the README quotes.
LOOP_FIGURES = Path(__file__).with_name("loop_figures.json")
#: Each host of the figures, as the README names it.
_HOSTS = {
    "jacobi": "flexlink's Jacobi schedule (`flexlink cosim run --master jacobi`)",
    "step-then-pass": "flexlink's step-then-pass schedule (CoFmuPy's Gauss-Seidel, "
                      "`--master step-then-pass`)",
    "libcosim": "OSP libcosim (libcosimpy), this package's SSP",
    "fmpy-ssp": "fmpy's `simulate_ssp`, this package's SSP",
}
_SENSORS = {"ideal": "ideal sensor", "encoder": "12-bit encoder"}
_CRITERIA = {"settling": "settling", "tip": "max tip", "torque": "max torque",
             "angle": "final angle", "rest": "rest torque", "failed": "failed"}


def _sensor_text(sensor: str, entry: dict) -> str:
    """``ideal sensor: 8 of 8 within every band (settling ..., ...)``."""
    head = f"{_SENSORS[sensor]}: {entry['within']} of {entry['loops']} within every band"
    if entry["failed"] == entry["loops"]:
        return head + " (every run failed)"
    low, high = entry["rest_ratio"]
    if not (entry["settling"] or entry["peaks"] or entry["final_angle"]) and low == high == 1:
        return head + " (every figure the Gauss-Seidel run's)"
    missed = ", ".join(f"{_CRITERIA[k]} {n}" for k, n in sorted(entry["missed"].items()))
    return (f"{head} (settling within {100 * entry['settling']:.2g} %, peaks within "
            f"{100 * entry['peaks']:.2g} %, final angle within {entry['final_angle']:.2g} rad, "
            f"rest torque {low:.2g}-{high:.2g}x" + (f"; missed: {missed}" if missed else "")
            + ")")


def measured_lines(figures_path: Path = LOOP_FIGURES) -> list[str]:
    """One line per master: what the loop set did there (:data:`LOOP_FIGURES`)."""
    figures = json.loads(Path(figures_path).read_text())
    step, stop = figures["step"], figures["stop"]
    lines = [
        f"Measured with this package's loop set at {step * 1e3:g} ms, {stop:g} s: the 8 loops "
        "(CSMC/FSMC x estimated/true states x 1/2 plant modes), each against flexlink's "
        "Gauss-Seidel run of the same loop (bands: settling within 2 %, max |tip| and max "
        "|torque| within 10 %, final angle within 1e-3 rad, rms torque at rest within 2x; "
        "`studies/master_lag.py` in flexlink's sources):",
        "",
    ]
    for host, label in _HOSTS.items():
        entries = figures["hosts"].get(host, {})
        texts = [_sensor_text(sensor, entries[sensor]) for sensor in _SENSORS
                 if sensor in entries]
        lines.append(f"- **{label}**: " + "; ".join(texts) + ".")
    return lines

#: What each master schedule does, as the README says it.
MASTER_TEXT = {
    "jacobi": (
        "a **Jacobi** master: at each communication point every FMU steps with the inputs "
        "it got after the previous step, then all outputs are passed on. This is what "
        "OSP libcosim, fmpy's `simulate_ssp` and most other tools do by default; every "
        "stage with direct feedthrough (observer, controller) adds one step of delay to "
        "the loop. The time stamps the SSP wires (`plant.sample_time`, "
        "`observer.estimate_time`, `controller.tau_time`) show each FMU the lag it gets, "
        "and it compensates it; its parameter set is made for every master, so the same "
        "package also runs on Gauss-Seidel and step-then-pass masters (below)."
    ),
    "gauss-seidel": (
        "a **Gauss-Seidel** master: at each communication point the FMUs are visited in "
        "the order of their declared direct feedthrough (plant -> observer -> controller) "
        "and each gets the outputs already read at that point, so the torque over "
        "`t_k -> t_k+1` uses the states of `t_k`. This is flexlink's own master "
        "(`flexlink cosim run`). A Jacobi master (libcosim, fmpy's `simulate_ssp`) runs a "
        "different loop with this package: export with `--master jacobi` for it."
    ),
    "step-then-pass": (
        "a **step-then-pass** master: the FMUs step one after the other in the order of "
        "their declared direct feedthrough (plant -> observer -> controller), each passing "
        "its outputs on as soon as it has stepped (CoFmuPy's Gauss-Seidel, whose order "
        "within the loop may be another). The time stamps the SSP wires (`plant.sample_time`, "
        "`observer.estimate_time`) show the observer its measurement one step early, and it "
        "waits for that time: the loop is flexlink's Gauss-Seidel one. In another order "
        "the stamps show each FMU its lag too (`controller.tau_time`, `plant.torque_lead` "
        "for a torque applied a step early), and the loop runs."
    ),
}

_FMPY_SNIPPET = '''```python
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

# fmpy reads the SSP's parameter bindings but does not apply them: pass them on.
ssd = read_ssd("{ssp}")
typed = {{"Real": float, "Integer": int,
         "Boolean": lambda text: str(text).strip().lower() in ("true", "1")}}
bindings = ParameterSet(name="bindings", parameters=[
    Parameter(name=f"{{c.name}}.{{p.name}}", type=p.type, value=typed[p.type](p.value))
    for c in ssd.system.elements for b in c.parameterBindings
    for values in b.parameterValues for p in values.parameters])
result = simulate_ssp("{ssp}", stop_time={stop!r}, step_size={step!r}, parameter_set=bindings)
```'''


#: How to run one FMU as its reference run was made (either standard).
_FMPY_REFERENCE_RUN = [
    "```python",
    "from fmpy import simulate_fmu",
    "from fmpy.util import read_csv",
    "",
    "result = simulate_fmu(\"<Model>.fmu\", input=read_csv(\"<Model>_in.csv\"),",
    "                      stop_time=<StopTime>, output_interval=<StepSize>)",
    "```",
]


def _parameter_set_text(master: str, step: float, parameter_set) -> list[str]:
    if parameter_set is None:
        listed = validated_steps_text(master)
        return [f"**Not validated.** No parameter set is validated for the {master} master "
                f"at a step of {step:g} s (validated steps for {master}: {listed}). This "
                "package was written with `--force`: on that master the loop may not settle, "
                "or an FMU may stop it with an error. Only the observer's "
                "`communication_step` is bound."]
    if parameter_set.parameters:
        what = "; ".join(f"{role}: " + ", ".join(f"`{k}` = {v!r}" for k, v in values.items())
                         for role, values in parameter_set.parameters.items())
    else:
        what = "the FMUs' defaults"
    return [f"It binds the parameter set validated for that master and step ({what}; "
            f"evidence: {parameter_set.evidence}) and the observer's `communication_step`."]


def _measured_section(parameter_set) -> list[str]:
    """The measured lines, for a package of the loop set (whose figures they are)."""
    if parameter_set is None or parameter_set.parameters != LOOP_SET:
        return []
    return ["## Measured on each master", "", *measured_lines(), ""]


def readme_text(spec, models: dict[str, str], ssp_name: str, master: str,
                parameter_set) -> str:
    """The bundle's README for ``spec`` (parameters already bound) and ``master``.

    Parameters
    ----------
    spec : flexlink.orchestrator.system.SystemSpec
        The closed loop in the SSP.
    models : dict
        Model identifier per FMU key.
    ssp_name : str
        The SSP's file name.
    master : str
        The schedule the package is for.
    parameter_set : flexlink.orchestrator.parameter_sets.ParameterSet or None
        The set bound (``None``: forced without one).
    """
    step, stop = spec.step, spec.stop
    roles = ", ".join(f"`{n}` = {models[i.fmu]}" for n, i in spec.instances.items())
    lines = [
        "# flexlink export",
        "",
        "FMI 2.0 co-simulation FMUs of the single-link flexible arm of Chalhoub et al. (2006), "
        "the closed loop as an SSP 1.0 package and one reference run per FMU.",
        "",
        "| file | what |",
        "| --- | --- |",
        f"| `{ssp_name}` | the closed loop ({roles}): step {step!r} s, stop {stop!r} s |",
        *[f"| `{m}.fmu` | FMI 2.0 co-simulation FMU |" for m in sorted(models.values())],
        "| `<Model>_in.csv`, `<Model>_ref.csv`, `<Model>_ref.opt` | reference runs, FMI "
        "cross-check layout |",
        "| `flexlink-export.sha256` | what `flexlink export` wrote here "
        "(`sha256sum -c flexlink-export.sha256`) |",
        "",
        "## Which master this package is for",
        "",
        f"`{ssp_name}` is for {MASTER_TEXT[master]}",
        "",
        f"Communication step: **{step:g} s** (stop time {stop:g} s). "
        + _parameter_set_text(master, step, parameter_set)[0],
        "",
        *_measured_section(parameter_set),
        "## What every host needs",
        "",
        "The FMUs run Python code (`needsExecutionTool=\"true\"`): CPython 3.11 or newer, "
        "built with a shared libpython, with numpy, scipy and pythonfmu importable. Each FMU "
        "records the Python that built it and loads it itself, so a host that is not a Python "
        "process (libcosim's `cosim`, a C/C++ or vendor tool) runs them with no environment "
        "lines on the machine that exported them. The two lines below are optional "
        "overrides, for another Python or another machine:",
        "",
        "```sh",
        *HOST_ENVIRONMENT_TEMPLATE,
        "```",
        "",
        "`flexlink export --host-env` prints them for the machine it runs on. When no "
        "libpython can be loaded an FMU's `fmi2Instantiate` returns NULL and logs "
        "(fmi2Fatal) what it tried and what to set.",
        "",
        "## Running it",
        "",
        "OSP libcosim, command line (the step is in the SSP: `osp:FixedStepAlgorithm "
        "baseStepSize`; the parameter bindings are applied):",
        "",
        "```sh",
        f"cosim run {ssp_name} --end-time {stop!r} --output-dir <results-folder>",
        "```",
        "",
        "fmpy (`simulate_ssp` steps every FMU, then passes the outputs on, with "
        "`step_size` as the communication step; its connectors start at 0 and each row is "
        "labelled with the start of the step whose outputs it holds):",
        "",
        _FMPY_SNIPPET.format(ssp=ssp_name, stop=stop, step=step),
        "",
        f"Any other host: instantiate the FMUs in `{ssp_name}` (`resources/<Model>.fmu`) "
        "under the component names below, set the parameters of each component's "
        "`ParameterBindings` before initialization, connect as listed, and step all of them "
        f"at {step:g} s with the schedule above.",
        "",
        *_loop_tables(spec),
        "",
        "## Reference runs",
        "",
        "Each FMU on its own over its `DefaultExperiment`, in the convention of the FMI "
        "cross-check hosts (FMU Compliance Checker, Reference-FMUs' `fmusim`, "
        "`fmpy.simulate_fmu`): row 0 of `_ref.csv` holds the outputs after initialization "
        "with the inputs of row 0 of `_in.csv`; then at each `t_k` the inputs of `t_k` are "
        "set, `doStep(t_k, StepSize)` is called and the outputs after it are row `k+1`. "
        "Inputs are held over each step (`canInterpolateInputs=\"false\"`; the rows are the "
        "communication points, so linear interpolation gives the same values). Compare "
        "within `RelTol` times each signal's peak magnitude, e.g.",
        "",
        *_FMPY_REFERENCE_RUN,
        "",
    ]
    return "\n".join(lines)


#: Why an FMI 3.0 bundle has no SSP package, as its README says it.
NO_SSP_FMI3 = (
    "SSP 1.0, the version flexlink writes, predates FMI 3.0: its connector types "
    "(`ssc:Real`, `ssc:Integer`, ...) are FMI 2.0's. SSP 2.0 adds FMI 3.0 components "
    "(`Float64`, `Int32`, ... connectors). Neither SSP host flexlink checks runs FMI 3.0 "
    "FMUs: fmpy's `simulate_ssp` (fmpy 0.3) instantiates every FMU that is not FMI 1.0 "
    "as an FMI 2.0 one, and OSP libcosim (libcosimpy 0.0.6) does not load FMI 3.0 FMUs "
    "(adding one to an execution ends the process, inside libcosim, before any call to "
    "the FMU). For an SSP, export the FMI 2.0 FMUs (`flexlink export`, without "
    "`--fmi 3`); an FMI 3.0 host runs the loop from the tables below."
)


def readme_text_fmi3(spec, models: dict[str, str], master: str, parameter_set) -> str:
    """The README of an FMI 3.0 bundle: the FMUs, their reference runs and the loop.

    Parameters as :func:`readme_text` (there is no SSP).
    """
    step, stop = spec.step, spec.stop
    lines = [
        "# flexlink export (FMI 3.0)",
        "",
        "FMI 3.0 co-simulation FMUs of the single-link flexible arm of Chalhoub et al. (2006), "
        "built from the same variable tables and numerical cores as flexlink's FMI 2.0 FMUs "
        "(flexlink's master gives the same results with either), and one reference run per "
        "FMU.",
        "",
        "| file | what |",
        "| --- | --- |",
        *[f"| `{m}.fmu` | FMI 3.0 co-simulation FMU |" for m in sorted(models.values())],
        "| `<Model>_in.csv`, `<Model>_ref.csv`, `<Model>_ref.opt` | reference runs, FMI "
        "cross-check layout |",
        "| `flexlink-export.sha256` | what `flexlink export` wrote here "
        "(`sha256sum -c flexlink-export.sha256`) |",
        "",
        "## No SSP package",
        "",
        NO_SSP_FMI3,
        "",
        "## What every host needs",
        "",
        "The FMUs run Python code (`needsExecutionTool=\"true\"`): CPython 3.11 or newer, "
        "built with a shared libpython, with numpy and scipy importable. As the FMI 2.0 FMUs, "
        "each records the Python that built it and loads it itself, so a host that is not a "
        "Python process (a C/C++ or vendor tool) runs them with no environment lines on the "
        "machine that exported them. The two lines below are optional overrides, for another "
        "Python or another machine:",
        "",
        "```sh",
        *HOST_ENVIRONMENT_TEMPLATE,
        "```",
        "",
        "When no libpython can be loaded an FMU's `fmi3InstantiateCoSimulation` returns NULL "
        "and logs (fmi3Fatal) what it tried and what to set.",
        "",
        "## The closed loop",
        "",
        f"For {MASTER_TEXT[master]}",
        "",
        f"Communication step: **{step:g} s** (stop time {stop:g} s). "
        + _parameter_set_text(master, step, parameter_set)[0],
        "",
        "| component | FMU |",
        "| --- | --- |",
        *[f"| `{n}` | `{models[i.fmu]}.fmu` |" for n, i in spec.instances.items()],
        "",
        *_loop_tables(spec),
        "",
        "## Reference runs",
        "",
        "Each FMU on its own over its `DefaultExperiment`, in the convention of the FMI "
        "cross-check hosts (Reference-FMUs' `fmusim`, `fmpy.simulate_fmu`): row 0 of "
        "`_ref.csv` holds the outputs after initialization with the inputs of row 0 of "
        "`_in.csv`; then at each `t_k` the inputs of `t_k` are set, "
        "`fmi3DoStep(t_k, StepSize)` is called and the outputs after it are row `k+1`. "
        "Inputs are held over each step; the rows are the communication points. Compare "
        "within `RelTol` times each signal's peak magnitude, e.g.",
        "",
        *_FMPY_REFERENCE_RUN,
        "",
    ]
    return "\n".join(lines)


def _loop_tables(spec) -> list[str]:
    """The loop's connections and its components' parameters, as two Markdown tables."""
    return [
        "| from | to |",
        "| --- | --- |",
        *[f"| `{c.source}` | `{c.target}` |" for c in spec.connections],
        "",
        "| component | parameter | value |",
        "| --- | --- | --- |",
        *[f"| `{n}` | `{k}` | {v!r} |" for n, i in spec.instances.items()
          for k, v in i.parameters.items()],
    ]
