"""Time-stamped measurements for a current estimator: the lag the master gives, compensated.

How late the measurement reaches the observer depends on the master's schedule,
not on the observer: at the observer's time ``t_k`` the hub angle it holds may
be that of ``t_k`` (flexlink's Gauss-Seidel), of ``t_k-1`` (a Jacobi master
reading a sensor's output after its step) or already that of ``t_k+1`` (a master
that steps the plant and passes its outputs on before the observer steps). With
the time stamp the plant publishes (``sample_time``), :class:`MeasurementTimeline`
uses each measurement once, at the time it was taken:

- stamp = the observer's time (lag 0): the prediction is corrected with it, the
  estimate published is the corrected one (the current estimator);
- stamp later than the observer's time (lag -1): it waits until the observer
  reaches it; until then the estimate published is the one of the observer's time;
- stamp earlier and not used yet (lag 1 or 2): the prediction made for that time
  is corrected with it and predicted forward again, over the torques held since,
  to the observer's time (the same arithmetic as a correction on time: the
  estimate equals the on-time one);
- a stamp already used (the Jacobi master's measurement, still held when the
  outputs are read after the step): the estimate published is the prediction
  for the observer's time (the prediction-estimator form).

The estimate published is always for the observer's own time; it publishes that
time as its stamp, and the controller compensates the lag it sees in turn.

The core is :class:`~.luenberger.LuenbergerCore` or :class:`~.kalman.KalmanCore`
(``correct``, ``predict`` and the attributes of its :attr:`SNAPSHOT`); pure numpy,
no FMI.
"""

from __future__ import annotations

import math
from collections import deque
from operator import attrgetter

import numpy as np

__all__ = ["MeasurementTimeline", "MAX_LAG"]

#: The largest lag [steps] a measurement may arrive with and still be used.
MAX_LAG = 3


class MeasurementTimeline:
    """A current-estimator core driven by time-stamped measurements.

    Parameters
    ----------
    core : LuenbergerCore or KalmanCore
        Holding the prior at ``start``.
    start : float
        The observer's time at the start [s].
    """

    def __init__(self, core, start: float = 0.0) -> None:
        self.core = core
        self.time = float(start)
        #: Stamp of the latest measurement used (-inf: none yet).
        self.used = -math.inf
        #: Whether the core's estimate at :attr:`time` holds a measurement of that time.
        self.corrected = False
        #: ``(time, core state before the step, tau, h, startup)`` of the latest steps.
        self._steps: deque = deque(maxlen=MAX_LAG)
        self._snapshot = tuple(core.SNAPSHOT)
        self._get = attrgetter(*self._snapshot)  # one call per step on the hot path

    def _state(self) -> tuple:
        return self._get(self.core)

    def _restore(self, state: tuple) -> None:
        self.core.__dict__.update(zip(self._snapshot, state, strict=True))

    def lag(self, stamp: float, h: float) -> int:
        """Steps from the measurement's ``stamp`` to the observer's time (< 0: early)."""
        return round((self.time - stamp) / h)

    def estimate(self, theta: float, stamp: float, h: float) -> np.ndarray:
        """The estimate at the observer's time, given the measurement ``theta`` taken at
        ``stamp`` [s]; ``h`` [s]: the communication step (to count the lag in steps).

        A late measurement is used once; one more than :data:`MAX_LAG` steps late, or
        older than the latest used, is ignored. One of the observer's time corrects the
        prediction each time it is given (the latest value wins, as without stamps)."""
        core = self.core
        lag = round((self.time - stamp) / h)
        if lag == 0:  # again if set again: the correction follows the value, once per sample
            core.correct(theta)
            self.used, self.corrected = stamp, True
            return core.estimate
        if stamp - self.used > 0.5 * h:  # a measurement not used yet
            if 0 < lag <= len(self._steps):
                self._correct_late(theta, lag)
                self.used = stamp
        return core.estimate if self.corrected else core.prior

    def _correct_late(self, theta: float, lag: int) -> None:
        """Correct the prediction of ``lag`` steps ago, then predict forward again."""
        core = self.core
        steps = list(self._steps)[-lag:]
        self._restore(steps[0][1])
        core.correct(theta)
        redone = []
        for i, (t, _, tau, h, startup) in enumerate(steps):
            if i:  # the later steps start from a prediction: nothing to correct there
                core.estimate = core.prior
            redone.append((t, self._state(), tau, h, startup))
            core.predict(tau, h, startup)
        for _ in redone:
            self._steps.pop()
        self._steps.extend(redone)

    def predict(self, tau: float, h: float, startup: bool = False,
                end: float | None = None) -> None:
        """The step from the observer's time over ``h`` with ``tau`` held, to ``end``
        (default: the time plus ``h``; a master's own sum keeps the stamps equal)."""
        core = self.core
        if not self.corrected:
            core.estimate = core.prior
        time = self.time
        self._steps.append((time, self._get(core), tau, h, startup))  # _state(), inlined
        core.predict(tau, h, startup)
        self.time = time + h if end is None else float(end)
        self.corrected = False
