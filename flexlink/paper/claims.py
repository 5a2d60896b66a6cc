"""The paper's printed results, flexlink's values beside them, and what is known of each gap.

Each :class:`Row` sets one number the paper prints (section 5: settling time,
peak tip deflection, peak torque) or one claim it makes in words ("the same
settling time", "no deterioration ... with the observer", the observer's
errors "within an acceptable range" by 0.02 s) beside the value flexlink's runs
give, with the relative deviation and a sentence saying what is known about
it. Values come from the runs' ``summary.json`` (the same numbers ``flexlink
cosim run --json`` prints); the ratios divide two of them; the observer's
convergence time and the values after 0.1 s are computed from ``results.csv``
(the rows say which).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field

import numpy as np

from .cases import Case
from .run_data import RunData

__all__ = ["Row", "compare", "convergence_time", "CONVERGENCE_BAND", "ESTIMATES",
           "PRINTED_SETTLING", "PRINTED_PEAKS"]

Runs = Mapping[Case, RunData]

#: The observer has converged on a state when its error stays within this fraction of
#: the error's largest value (its initial transient): the 2 % criterion of the settling
#: time, applied to the decay of the estimation error.
CONVERGENCE_BAND = 0.02
#: Plant state -> the observer output that estimates it (with the unit of both).
ESTIMATES = {"theta": ("theta_hat", "rad"), "q1": ("q1_hat", "m"),
             "theta_dot": ("theta_dot_hat", "rad/s"), "q1_dot": ("q1_dot_hat", "m/s")}
#: Where the paper's controller switches on, and so where its observer must have converged.
_PAPER_SWITCH_ON = 0.02
#: The paper's printed results (section 5), true-state runs: 2 % settling time [s] of
#: the CSMC on the one-mode plant, and per (controller, plant modes) the absolute
#: maximum tip deflection [mm] and torque [N m].
PRINTED_SETTLING = 2.7
PRINTED_PEAKS = {("csmc", 1): (10.8, 232.0), ("fsmc", 1): (4.08, 87.4),
                 ("csmc", 2): (14.4, 305.0), ("fsmc", 2): (3.36, 71.0)}


@dataclass
class Row:
    """One line of the report's table.

    Attributes
    ----------
    claim : str
        What the paper states, and where.
    case : str
        The flexlink run(s) the value comes from.
    paper : float
        The paper's number, in ``unit`` (1 for "the same" and "no deterioration").
    paper_text : str
        The paper's number as printed.
    value : float or None
        flexlink's, in ``unit``; ``None`` when a run did not complete.
    unit : str
    source : str
        Which files and fields give ``value``.
    inputs : list
        ``[case name, summary.json key]`` pairs whose values give ``value`` (one: the
        value, scaled to ``unit``; two: their ratio); empty for a value computed from
        ``results.csv``.
    scale : float
        ``value = scale * summary value`` (one input).
    known : str
        What is known about the deviation, and what flexlink does differently.
    """

    claim: str
    case: str
    paper: float
    paper_text: str
    value: float | None
    unit: str
    source: str
    inputs: list = field(default_factory=list)
    scale: float = 1.0
    known: str = ""

    @property
    def deviation(self) -> float | None:
        """``value / paper - 1``."""
        if self.value is None or not math.isfinite(self.value):
            return None
        return self.value / self.paper - 1.0

    def to_dict(self) -> dict:
        return {**asdict(self), "deviation": self.deviation}


def convergence_time(time: np.ndarray, error: np.ndarray, tolerance: float) -> float | None:
    """First time after which ``|error| <= tolerance`` holds to the end of the run.

    Returns ``None`` when the error ends outside the tolerance.
    """
    outside = np.nonzero(np.abs(error) > tolerance)[0]
    if len(outside) == 0:
        return float(time[0])
    last = int(outside[-1])
    return float(time[last + 1]) if last + 1 < len(time) else None


def _convergence(run: RunData) -> dict[str, float | None]:
    """Per state, the observer's convergence time (:data:`CONVERGENCE_BAND`)."""
    found = {}
    for state, (estimate, _) in ESTIMATES.items():
        error = run.signal("observer", estimate) - run.signal("plant", state)
        found[state] = convergence_time(run.time, error,
                                        CONVERGENCE_BAND * float(np.max(np.abs(error))))
    return found


def _error_at(run: RunData, t: float) -> dict[str, float]:
    k = int(np.searchsorted(run.time, t - 1e-12))
    return {state: float(run.signal("observer", est)[k] - run.signal("plant", state)[k])
            for state, (est, _) in ESTIMATES.items()}


def _late_peak(run: RunData, role: str, variable: str, after: float = 0.1) -> float:
    late = run.time > after
    return float(np.max(np.abs(run.signal(role, variable)[late])))


def _peak_time(run: RunData, role: str, variable: str) -> float:
    return float(run.time[int(np.argmax(np.abs(run.signal(role, variable))))])


def _summary(runs: Runs, case: Case, key: str) -> float | None:
    run = runs.get(case)
    if run is None or run.status != "complete":
        return None
    value = run.summary.get(key)
    return None if value is None else float(value)


def _modes(n: int) -> str:
    return f"{n} mode{'s' if n != 1 else ''}"


def _pct(x: float) -> str:
    return f"{100 * x:+.0f} %"


_CSMC_CHOICES = ("Reproduced with flexlink's choices for what the paper does not print "
                 "(see *Unprinted constants*): theta_d = pi/2 rad and F3 = 12.5 are the "
                 "values that give 2.7 s, 10.8 mm and 232 N m together (pi/4 or 1 rad "
                 "cannot), and E = 71.70 GPa with rho A from the radii gives every "
                 "coefficient of Appendix A within 0.1 %.")
_FSMC_FIT = ("Agreement by construction (see *Fuzzy breakpoints*): the eta-FIS breakpoints "
             "and F3 = 7.5 were fitted on this loop to the paper's 4.08 mm, 87.4 N m and "
             "settling with the CSMC (with the CSMC's F3 = 12.5 no eta-FIS does better "
             "than about 6.4 mm / 138 N m).")
_FIT_RESIDUAL = ("The project's notes report 4.06 mm / 87 N m for their fit; the breakpoints "
                 "flexlink implements give {value}, within the 10 % band its tests assert; "
                 "why the two differ is not recorded.")
_OBSERVER = "flexlink runs its default Luenberger observer (see *Observer*)"


def _value_row(runs: Runs, claim: str, case: Case, key: str, scale: float, unit: str,
               paper: float, paper_text: str, known: Callable[[float], str]) -> Row:
    raw = _summary(runs, case, key)
    value = None if raw is None else scale * raw
    return Row(claim, case.label, paper, paper_text, value, unit,
               f"summary.json of {case.name}: {key}", [[case.name, key]], scale,
               known(value) if value is not None else f"the run did not complete "
               f"({runs[case].status if case in runs else 'missing'})")


def _ratio_row(runs: Runs, claim: str, top: Case, bottom: Case, key: str, paper_text: str,
               known: Callable[[float], str]) -> Row:
    a, b = _summary(runs, top, key), _summary(runs, bottom, key)
    value = None if a is None or b is None or b == 0 else a / b
    return Row(claim, f"{top.label} / {bottom.label}", 1.0, paper_text, value, "ratio",
               f"summary.json: {key} of {top.name} / of {bottom.name}",
               [[top.name, key], [bottom.name, key]], 1.0,
               known(value) if value is not None else "a run did not complete")


def _settling_rows(runs: Runs) -> list[Row]:
    csmc_true, csmc_obs = Case("csmc", "true", 1), Case("csmc", "observer", 1)
    rows = [
        _value_row(runs, "2 % settling time of theta, CSMC (section 5, Fig. 9a)", csmc_true,
                   "settling_time", 1.0, "s", PRINTED_SETTLING,
                   f"{PRINTED_SETTLING:g} s",
                   lambda v: f"{_CSMC_CHOICES} The paper prints the value to two digits "
                             "(\"approximately 2.7 s\")."),
        _value_row(runs, "2 % settling time of theta, CSMC, \"with or without the observer\" "
                         "(Fig. 9a)", csmc_obs, "settling_time", 1.0, "s", PRINTED_SETTLING,
                   f"{PRINTED_SETTLING:g} s",
                   lambda v: _earlier(runs, csmc_true, v)),
    ]
    for states in ("true", "observer"):
        fsmc, csmc = Case("fsmc", states, 1), Case("csmc", states, 1)
        rows.append(_ratio_row(
            runs, f"FSMC and CSMC settle at \"the same settling time\" (Fig. 9), "
                  f"{'true states' if states == 'true' else 'with the observer'}",
            fsmc, csmc, "settling_time", "1 (the same)",
            lambda v: f"The FSMC settles {100 * abs(v - 1):.1f} % "
                      f"{'later' if v >= 1 else 'earlier'} than the CSMC. {_FSMC_FIT}"))
    return rows


def _earlier(runs: Runs, true: Case, value: float) -> str:
    reference = _summary(runs, true, "settling_time")
    if reference is None:
        return "the paper prints one value with and without the observer"
    return (f"On the estimates the loop settles {reference - value:.3f} s earlier than on "
            "the true states; the paper prints one value for both.")


def _peak_rows(runs: Runs, modes: int) -> list[Row]:
    figures = {1: ("Fig. 10", "Fig. 11"), 2: ("Fig. 13", "Fig. 14")}[modes]
    rows = []
    for index, (key, scale, unit, name) in enumerate(
            (("max_abs_tip_deflection", 1e3, "mm", "max |tip deflection|"),
             ("max_abs_torque", 1.0, "N m", "max |torque|"))):
        for controller in ("csmc", "fsmc"):
            paper = PRINTED_PEAKS[controller, modes][index]
            case = Case(controller, "true", modes)
            rows.append(_value_row(
                runs, f"{name}, {controller.upper()}, {_modes(modes)} (section 5, "
                      f"{figures[index]})", case, key, scale, unit, paper,
                f"{paper:g} {unit}",
                lambda v, c=controller, k=key, s=scale, i=index: _peak_known(
                    runs, c, modes, k, s, i, v)))
    return rows


def _peak_known(runs: Runs, controller: str, modes: int, key: str, scale: float, index: int,
                value: float) -> str:
    if modes == 1:
        if controller == "csmc":
            return _CSMC_CHOICES
        unit = "mm" if index == 0 else "N m"
        return f"{_FSMC_FIT} " + _FIT_RESIDUAL.format(value=f"{value:.4g} {unit}")
    one = _summary(runs, Case(controller, "true", 1), key)
    printed_one = PRINTED_PEAKS[controller, 1][index]
    printed_two = PRINTED_PEAKS[controller, 2][index]
    ours = "n/a" if one is None else _pct(value / (scale * one) - 1)
    what = ("The paper's second mode has \"an adverse effect\" on the CSMC"
            if controller == "csmc" else "The paper's second mode has \"a favourable effect\" "
                                         "on the FSMC")
    return (f"Not reproduced, cause not known (see *Two-mode plant*). {what} "
            f"({_pct(printed_two / printed_one - 1)} from the one-mode plant); flexlink's "
            f"second mode changes it by {ours}.")


def _observer_rows(runs: Runs, modes: int) -> list[Row]:
    rows = []
    for key, role, variable, name in (("max_abs_tip_deflection", "plant", "tip_deflection",
                                       "max |tip deflection|"),
                                      ("max_abs_torque", "controller", "tau", "max |torque|")):
        for controller in ("csmc", "fsmc"):
            top, bottom = Case(controller, "observer", modes), Case(controller, "true", modes)
            claim = (f"\"no deterioration\" with the observer: {name}, {controller.upper()}, "
                     f"{_modes(modes)} ({'Figs. 9-11' if modes == 1 else 'Figs. 12-14'})")
            rows.append(_ratio_row(
                runs, claim, top, bottom, key, "<= 1",
                lambda v, t=top, b=bottom, r=role, x=variable: _deterioration_known(
                    runs[t], runs[b], r, x)))
    return rows


def _deterioration_known(observed: RunData, true: RunData, role: str, variable: str) -> str:
    when = _peak_time(observed, role, variable)
    late = _late_peak(observed, role, variable) / _late_peak(true, role, variable)
    phase = ("at the switch-on (0.02 s)" if when < 0.1 else "in the approach to theta_d")
    return (f"{_OBSERVER}. The peak with it is at t = {when:.3f} s, {phase}; after 0.1 s the "
            f"ratio is {late:.2f}. The observer's start-up stage has converged before the "
            "controller switches on; what remains is its nominal design model (eq. 10 and "
            "28 perturb the coupling coefficients by 2-3 %), README, \"The observer\".")


def _convergence_rows(runs: Runs) -> list[Row]:
    rows = []
    for controller in ("csmc", "fsmc"):
        case = Case(controller, "observer", 1)
        run = runs.get(case)
        value, known = None, "the run did not complete"
        if run is not None and run.status == "complete":
            times = _convergence(run)
            slowest = max(times, key=lambda s: math.inf if times[s] is None else times[s])
            value = times[slowest]
            errors = _error_at(run, _PAPER_SWITCH_ON)
            at = ", ".join(f"{state} {abs(e):.2g} {ESTIMATES[state][1]}"
                           for state, e in errors.items())
            known = (f"{_OBSERVER}. Until the controller switches on (the plant at rest, "
                     "its second mode not excited) it runs a start-up stage with fast error "
                     "poles (670-800 rad/s), then hands its estimate to the robust poles "
                     "(250-300 rad/s, as fast as the two-mode plant allows). Slowest state: "
                     f"{slowest} (per state: "
                     + ", ".join(f"{s} {'never' if t is None else f'{t:.3f} s'}"
                                 for s, t in times.items())
                     + f"); at 0.02 s the errors are {at}. The paper's sliding-mode "
                     "observer as published is off by 0.025 rad, 0.78 m, 3.9 rad/s and "
                     "3.6 m/s at 0.02 s (README).")
        rows.append(Row(
            f"observer errors \"within an acceptable range\" by 0.02 s, when the controller "
            f"switches on (section 5, Figs. 4-8), {controller.upper()}", case.label,
            _PAPER_SWITCH_ON, "0.02 s", value, "s",
            f"results.csv of {case.name}: last time an estimation error exceeds "
            f"{100 * CONVERGENCE_BAND:g} % of its largest value", [], 1.0, known))
    return rows


def compare(runs: Runs) -> list[Row]:
    """Every row of the report's table, in the order of the paper's section 5.

    Parameters
    ----------
    runs : mapping
        :class:`~flexlink.paper.cases.Case` -> its run (a missing or incomplete run
        gives rows without a value).
    """
    rows = _settling_rows(runs) + _peak_rows(runs, 1) + _peak_rows(runs, 2)
    present = [m for m in (1, 2) if all(Case(c, s, m) in runs for c in ("csmc", "fsmc")
                                        for s in ("true", "observer"))]
    for modes in present:
        rows += _observer_rows(runs, modes)
    return rows + _convergence_rows(runs)
