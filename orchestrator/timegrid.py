"""The communication points of a fixed-step experiment, and the one check of step and stop.

``t_k = k * step`` for ``k = 0 .. n``; when ``stop`` is not a multiple of the
step, a shorter last step lands exactly on ``stop``. Every part of flexlink that
walks the points (the master, the reference runner, export's reference runs,
the sweep) uses :class:`TimeGrid`, and every place that accepts a step and a
stop time checks them with :func:`experiment_problems`.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import shown

__all__ = [
    "TimeGrid",
    "communication_points",
    "step_length",
    "experiment_problems",
    "MIN_STEP",
    "MAX_POINTS",
]

#: The smallest communication step accepted [s]. Below it the FMUs' own time
#: arithmetic (and a float's resolution of ``t`` after a few seconds) breaks down.
MIN_STEP = 1e-7

#: The most communication points an experiment may have (``stop / step``): far beyond
#: what any run's results could hold (``--max-output`` refuses much less), it keeps
#: the point count a machine integer and the check itself bounded.
MAX_POINTS = 10**9

#: Relative slack when deciding whether ``stop`` is a multiple of ``step``.
_SLACK = 1e-9


class TimeGrid:
    """The communication points ``0, h, 2h, ..., stop``.

    Parameters
    ----------
    step : float
        Communication step ``h`` [s], finite and > 0.
    stop : float
        Stop time [s], finite and >= ``step``.

    Notes
    -----
    Point ``k`` is ``k * step`` computed in floating point exactly as
    ``numpy.arange(n + 1) * step`` computes it, so a grid walked point by point
    and the array of :meth:`times` agree bit for bit; the last point is ``stop``.
    """

    __slots__ = ("step", "stop", "n_regular", "n_points")

    def __init__(self, step: float, stop: float) -> None:
        self.step = float(step)
        self.stop = float(stop)
        self.n_regular = math.floor(self.stop / self.step + _SLACK)
        last = self.n_regular * self.step
        self.n_points = self.n_regular + 1 + (1 if self.stop - last > _SLACK * self.step else 0)

    def __len__(self) -> int:
        return self.n_points

    def time(self, k: int) -> float:
        """``t_k`` [s]; the last point is the stop time exactly (``n * step`` may round
        past it: 3 * 0.1 is 0.30000000000000004, beyond the FMUs' stopTime)."""
        return self.stop if k == self.n_points - 1 else k * self.step

    def step_from(self, k: int) -> float:
        """The step ``t_k -> t_k+1``: exactly ``step`` (the FMUs cache per step length),
        except the shorter last step that lands on the stop time."""
        if k + 1 <= self.n_regular:
            return self.step
        return self.stop - self.n_regular * self.step

    def times(self, start: int = 0, end: int | None = None) -> np.ndarray:
        """``t_start .. t_end-1`` as an array."""
        end = self.n_points if end is None else end
        out = np.arange(start, end) * self.step
        if end == self.n_points and end > start:
            out[-1] = self.stop
        return out


def communication_points(step: float, stop: float) -> np.ndarray:
    """``t_k = k * step`` up to ``stop``; a shorter last step lands on ``stop``."""
    return TimeGrid(step, stop).times()


def step_length(times: np.ndarray, k: int, step: float) -> float:
    """The step from ``times[k]``: exactly ``step``, except a shorter last step."""
    h = float(times[k + 1] - times[k])
    return step if abs(h - step) <= _SLACK * step else h


def experiment_problems(step, stop, *, step_name: str = "step",
                        stop_name: str = "stop") -> list[str]:
    """Every problem of a communication step and a stop time, as sentences.

    Parameters
    ----------
    step, stop
        The values as given (anything: a non-number is a problem too).
    step_name, stop_name : str
        How the user wrote them (``--step``, ``experiment.step``), for the message.

    Returns
    -------
    list of str
        Empty when both are usable: finite numbers, ``MIN_STEP <= step <= stop``.
    """
    problems = []
    values = {}

    def named(name: str, value) -> str:  # options read "--step 0.0", fields "step = 0.0"
        return f"{name} {value}" if name.startswith("--") else f"{name} = {value}"

    for name, value in ((step_name, step), (stop_name, stop)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            problems.append(f"{named(name, shown(value))}: must be a number")
            continue
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not (math.isfinite(number) and number > 0):
            problems.append(f"{named(name, shown(value))}: must be a finite number > 0")
            continue
        values[name] = number
    h, t_end = values.get(step_name), values.get(stop_name)
    if h is not None and h < MIN_STEP:
        problems.append(f"{named(step_name, repr(h))}: must be at least {MIN_STEP:g} s")
    elif h is not None and t_end is not None and t_end / h > MAX_POINTS:
        problems.append(f"{named(stop_name, repr(t_end))} with {named(step_name, repr(h))}: "
                        f"{t_end / h:.3g} communication points, above the {MAX_POINTS:.0e} an "
                        f"experiment may have; shorten {stop_name} or lengthen {step_name}")
    if h is not None and t_end is not None and h > t_end:
        problems.append(f"{named(step_name, repr(h))}: must not exceed "
                        f"{named(stop_name, repr(t_end))}")
    return problems
