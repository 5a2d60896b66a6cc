"""Summary metrics of a closed-loop run (closed-loop.md, "Summary metrics").

Each metric is computed by a running reducer fed block by block, so a run of
any length is summarised in constant memory (:class:`Summary`, an observer);
:func:`settling_time` and :func:`summarise` feed the same reducers one block
holding the whole signal. There is one definition of each metric.
"""

from __future__ import annotations

import math

import numpy as np

from .observers import Observer

__all__ = ["settling_time", "summarise", "Summary", "SettlingTime", "ESTIMATED_STATES",
           "REST_FROM", "RunningRms", "settling_verdict", "SETTLED", "NEVER_SETTLED",
           "TOO_SHORT"]

#: From this time on the arm of the paper's runs is at rest (theta within 2 % of
#: theta_d from about 2.7 s; the last 1.5 s of the 5 s runs): the "at rest" RMS
#: metrics measure what the loop does to a resting link (chatter, vibration).
REST_FROM = 3.5

#: What a run's ``settling`` says (``summary.json``): the hub angle settled (the
#: settling time is given), it ran past :data:`REST_FROM` and still ended outside the
#: band, or it ended outside the band before :data:`REST_FROM`, when the paper's arm
#: may still be on its way (no verdict is possible).
SETTLED, NEVER_SETTLED, TOO_SHORT = "settled", "never settled", "too short to tell"

#: observer output -> the plant output it estimates.
ESTIMATED_STATES = {
    "theta_hat": "theta",
    "q1_hat": "q1",
    "theta_dot_hat": "theta_dot",
    "q1_dot_hat": "q1_dot",
}


class SettlingTime:
    """First time after which ``|y - target| <= band |target|`` holds to the end.

    Feed it with :meth:`update` in time order; :attr:`value` is ``None`` while the
    signal is outside the band at the latest point (or before any point).
    """

    def __init__(self, target: float, band: float = 0.02) -> None:
        self.target = target
        self.tolerance = band * abs(target)
        self.value: float | None = None

    def update(self, t: np.ndarray, y: np.ndarray) -> None:
        """Add the next points ``(t, y)``."""
        if len(t) == 0:
            return
        outside = np.abs(y - self.target) > self.tolerance
        if outside.any():
            last = int(np.nonzero(outside)[0][-1])
            self.value = float(t[last + 1]) if last < len(t) - 1 else None
        elif self.value is None:  # nothing before, or the previous block ended outside
            self.value = float(t[0])


def settling_time(t: np.ndarray, y: np.ndarray, target: float, band: float = 0.02) -> float | None:
    """First time after which ``|y - target| <= band |target|`` holds to the end.

    Returns ``None`` when the signal never settles within the run (or ends
    outside the band).
    """
    reducer = SettlingTime(target, band)
    reducer.update(t, y)
    return reducer.value


def settling_verdict(settling: float | None, final_time: float | None,
                     rest_from: float = REST_FROM) -> str:
    """Why a run has the settling time it has: :data:`SETTLED` (it has one),
    :data:`NEVER_SETTLED` (the run reached ``rest_from``, by when the paper's arm is at
    rest, and ended outside the band) or :data:`TOO_SHORT` (it ended outside the band
    before ``rest_from``, or reached no point).

    The settling criterion holds "to the end of the run", so a run that ends outside
    the band has no settling time either way; what tells a loop that does not settle
    from one cut short is whether the run lasted as long as the paper's arm needs to
    come to rest (:data:`REST_FROM`, the window of the at-rest metrics).
    """
    if settling is not None:
        return SETTLED
    if final_time is None or final_time <= rest_from:
        return TOO_SHORT
    return NEVER_SETTLED


class RunningRms:
    """Root mean square of the points strictly after ``start``, fed in time order."""

    def __init__(self, start: float) -> None:
        self.start = start
        self._squares = 0.0
        self._count = 0

    def update(self, t: np.ndarray, y: np.ndarray) -> None:
        late = y[t > self.start]
        self._squares += float(np.dot(late, late))
        self._count += len(late)

    @property
    def value(self) -> float | None:
        """``None`` before any point after ``start``."""
        return math.sqrt(self._squares / self._count) if self._count else None


def _max_abs(current: float | None, values: np.ndarray) -> float | None:
    """Running ``max |x|``; NaN anywhere stays NaN (an undefined metric)."""
    if len(values) == 0:
        return current
    new = float(np.max(np.abs(values)))
    if current is None:
        return new
    if math.isnan(current) or math.isnan(new):
        return math.nan
    return max(current, new)


def _finite_or_none(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


class Summary(Observer):
    """The summary metrics of a run, computed as it goes (SI units).

    Parameters
    ----------
    roles : dict
        ``{"plant": instance, "controller": instance, "observer": instance}``;
        a missing role leaves its metrics ``None``.
    theta_d : float or None
        Hub-angle set-point [rad]; without one (or 0) there is no settling
        time or overshoot.
    skip : float
        Estimation errors are taken after this time [s].
    rest_from : float
        The at-rest RMS values are taken after this time [s] (:data:`REST_FROM`).

    Attributes
    ----------
    metrics : dict
        After :meth:`finish` (or :meth:`result`): ``settling_time`` [s],
        ``overshoot`` [% of theta_d], ``max_abs_tip_deflection`` [m],
        ``max_abs_torque`` [N m], ``max_abs_estimation_error`` (per state, after
        ``skip``), ``rms_torque_at_rest`` [N m] and ``rms_tip_deflection_at_rest``
        [m] (after ``rest_from``; ``None`` for a run that ends before),
        ``final_time`` [s], and ``settling``: :func:`settling_verdict` of the
        settling time (``None`` without a set-point).
    """

    def __init__(self, roles: dict[str, str], theta_d: float | None, skip: float = 0.1,
                 rest_from: float = REST_FROM) -> None:
        self.roles = roles
        self.theta_d = theta_d
        self.skip = skip
        self.rest_from = rest_from
        self.metrics: dict = {}

    def start(self, columns, grid=None):
        col = {c: i for i, c in enumerate(columns)}
        plant, controller, observer = (self.roles.get(r) for r in
                                       ("plant", "controller", "observer"))
        self._theta = col.get(f"{plant}.theta") if plant else None
        self._tip = col.get(f"{plant}.tip_deflection") if plant else None
        self._tau = col.get(f"{controller}.tau") if controller else None
        self._errors = None
        if plant and observer:
            self._errors = {true: (col[f"{observer}.{est}"], col[f"{plant}.{true}"])
                            for est, true in ESTIMATED_STATES.items()
                            if f"{observer}.{est}" in col and f"{plant}.{true}" in col}
        self._settling = SettlingTime(self.theta_d) if self.theta_d else None
        self._excess: float | None = None
        self._tip_max = self._tau_max = None
        self._tip_rms, self._tau_rms = RunningRms(self.rest_from), RunningRms(self.rest_from)
        self._error_max = {state: None for state in (self._errors or {})}
        self._final = None

    def block(self, times, values):
        if len(times) == 0:
            return
        self._final = float(times[-1])
        if self._theta is None:
            return
        theta = values[:, self._theta]
        if self._settling is not None:
            self._settling.update(times, theta)
            excess = float(np.max((theta - self.theta_d) * math.copysign(1.0, self.theta_d)))
            self._excess = excess if self._excess is None else max(self._excess, excess)
        if self._tip is not None:
            self._tip_max = _max_abs(self._tip_max, values[:, self._tip])
            self._tip_rms.update(times, values[:, self._tip])
        if self._tau is not None:
            self._tau_max = _max_abs(self._tau_max, values[:, self._tau])
            self._tau_rms.update(times, values[:, self._tau])
        if self._errors:
            late = times > self.skip
            if late.any():
                for state, (est, true) in self._errors.items():
                    diff = values[late, est] - values[late, true]
                    self._error_max[state] = _max_abs(self._error_max[state], diff)

    def finish(self, result=None):
        self.metrics = self.result()

    def result(self) -> dict:
        """The metrics so far, as a JSON-ready mapping."""
        summary: dict = {
            "settling_time": None, "overshoot": None, "max_abs_tip_deflection": None,
            "max_abs_torque": None, "max_abs_estimation_error": None,
            "rms_torque_at_rest": None, "rms_tip_deflection_at_rest": None,
            "final_time": self._final, "settling": None,
        }
        if self._theta is None or self._final is None:
            return summary
        if self._settling is not None:
            summary["settling_time"] = self._settling.value
            summary["settling"] = settling_verdict(self._settling.value, self._final,
                                                   self.rest_from)
            summary["overshoot"] = max(0.0, self._excess) / abs(self.theta_d) * 100.0
        summary["max_abs_tip_deflection"] = self._tip_max
        summary["max_abs_torque"] = self._tau_max
        if self._tau is not None:
            summary["rms_torque_at_rest"] = self._tau_rms.value
        if self._tip is not None:
            summary["rms_tip_deflection_at_rest"] = self._tip_rms.value
        if self._errors is not None:
            summary["max_abs_estimation_error"] = {
                state: _finite_or_none(value) for state, value in self._error_max.items()}
        return summary


def summarise(result, roles: dict[str, str], theta_d: float | None, skip: float = 0.1,
              rest_from: float = REST_FROM) -> dict:
    """The summary of a recorded run (see :class:`Summary`).

    Parameters
    ----------
    result : RunResult
        The run, with its values.
    roles : dict
        ``{"plant": instance, "controller": instance, "observer": instance}``.
    theta_d : float or None
        Hub-angle set-point [rad].
    skip : float
        Estimation errors are taken after this time [s].
    rest_from : float
        The at-rest RMS values are taken after this time [s].
    """
    summary = Summary(roles, theta_d, skip, rest_from)
    summary.start(result.columns)
    summary.block(result.time, result.values)
    return summary.result()
