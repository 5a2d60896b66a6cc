"""Sampled-data Luenberger observer in current-estimator form (the default kind).

Design rule
-----------
The gain is designed on the one-mode *nominal* model linearised at 0 and
discretised exactly (zero-order hold) at the communication step ``h``:

* predict  ``xbar_k = Ad xhat_(k-1) + Bd tau_(k-1)``
* correct  ``xhat_k = xbar_k + L (theta_k - xbar_k[0])``

so the estimate at ``t_k`` already uses the measurement at ``t_k`` (direct
feedthrough from ``theta``) and the torque only through ``t_(k-1)``. The same
two steps give the prediction-estimator form when the prior ``xbar_(k+1)`` is
what is published (the FMU's ``prediction_estimator``): its error obeys
``Ad (I - L C)``, which has the eigenvalues of ``(I - L C) Ad``, so one gain
places both forms. ``L`` places
the eigenvalues of ``(I - L C) Ad`` at ``z = exp(s h)`` for continuous-time poles
``s`` given as parameters; it is recomputed (and cached) for every step size met.

Start-up stage
--------------
Until the controller switches on (``t_on``, 0.02 s) the plant is at rest and the
torque is zero, so nothing excites the unmodelled second mode and the estimate
may converge as fast as the model allows: the first corrections (samples before
``startup_time``) use the gain of the fast *start-up poles* ``STARTUP_POLES``
(``-600 +- 300j, -700, -800``), the later ones the robust gain; the estimate
is handed over as it stands. From the paper's initial estimate the error is
down to about 6e-5 m in ``q1`` at 0.02 s (instead of a kick of the estimate's
transient at the switch-on, which the old defaults turned into peaks up to 2.1x
those of the true-state loop).

Robust poles
------------
With the start-up stage the pole window is no longer narrow towards slow poles:
the "slower poles diverge" of model-facts.md was the switch-on kick (measured on
the four loops from the paper's initial estimate: peak ratios 1.22 with the old
poles ``-175 +- 303j, -250, -300``, 1.13 at ``-210 +- 214j``, 1.05 at ``-140 +-
143j, -200, -250``; ``-70 +- 71j, -100, -150`` still diverges). Faster poles
still destabilise the two-mode plant through spillover onto its second mode
(hub-free 1665 rad/s), which the one-mode design model lacks. Slower poles cost
noise: the estimate's noise reaches the torque through the equivalent control's
41 kN m per unit ``q1``, and the closed loop amplifies it more the slower the
observer (white measurement noise 1e-3 rad: torque RMS at rest 35, 48, 74 N m for
those three sets). The defaults ``DEFAULT_POLES``: the flexible pair at
``-196 +- 200j`` (280 rad/s, damping ratio 0.7), the rigid pair at -250 and
-300 rad/s: peaks at most 1.12x the true-state loop's, noise 1.45x the old poles'.

The remaining ~12 % is the nominal model itself (eq. 10 and 28 perturb the
coupling coefficients by 2-3 %): the same observer on the exact one-mode model
brings every ratio to 0.98-1.00 (the ``kalman`` kind is designed on the
test-bed model, :mod:`.kalman`).
"""

from __future__ import annotations

import numpy as np

from ...nominal import DesignModel, ZohPredictor
from ..step_size import per_step
from .design import C_THETA, check_poles, place_current_estimator

__all__ = ["LuenbergerCore", "DEFAULT_POLES", "STARTUP_POLES", "STARTUP_TIME", "LEGACY_POLES"]

#: Default continuous-time poles [rad/s] of the estimation error (robust stage).
DEFAULT_POLES = (complex(-196.0, 200.0), complex(-196.0, -200.0), -250.0, -300.0)
#: Default poles [rad/s] of the start-up stage (before the controller switches on).
STARTUP_POLES = (complex(-600.0, 300.0), complex(-600.0, -300.0), -700.0, -800.0)
#: Default end of the start-up stage [s]: the controllers' switch-on ``t_on``.
STARTUP_TIME = 0.02
#: The robust poles before the start-up stage existed (``startup_time = 0`` and these
#: reproduce those runs bit for bit).
LEGACY_POLES = (complex(-175.0, 303.0), complex(-175.0, -303.0), -250.0, -300.0)


class LuenbergerCore:
    """Current-estimator Luenberger observer over the nominal one-mode model.

    Parameters
    ----------
    poles : sequence of complex
        Continuous-time poles of the error dynamics (conjugate-closed, stable).
    initial_estimate : array_like
        ``[theta, q1, theta_dot, q1_dot]`` (q1: the paper's q21) *before* the
        first measurement (the prior ``xbar_0``; the estimate at the start time
        is corrected with the measurement at the start time like every other).
    design : DesignModel, optional
    startup_poles : sequence of complex, optional
        Poles of the start-up stage: the gain of a correction made with
        ``startup=True`` (see :meth:`start`, :meth:`predict`). Without them the
        start-up stage uses the robust poles.
    """

    #: What a correction and a prediction change (each replaced, never changed in
    #: place): a :class:`~.stamped.MeasurementTimeline` keeps and restores them.
    SNAPSHOT = ("prior", "estimate", "_gain")

    def __init__(self, poles=DEFAULT_POLES, initial_estimate=(0.1, 0.004, 0.2, 0.5),
                 design: DesignModel | None = None, startup_poles=None) -> None:
        self.poles = check_poles(poles, "luenberger poles")
        if len(self.poles) != 4:
            raise ValueError(f"luenberger poles: need 4, got {len(self.poles)}")
        self.startup_poles = self.poles if startup_poles is None else check_poles(
            startup_poles, "luenberger start-up poles")
        if len(self.startup_poles) != 4:
            raise ValueError(f"luenberger start-up poles: need 4, got {len(self.startup_poles)}")
        self.model = ZohPredictor(design)
        self.a, self.b = self.model.a, self.model.b
        x0 = np.asarray(initial_estimate, dtype=float)
        if x0.shape != (4,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"initial estimate = {initial_estimate!r}: need 4 finite numbers")
        self._cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._startup_gains: dict[float, np.ndarray] = {}
        self.prior = x0.copy()
        self.estimate = x0.copy()
        self.innovation = 0.0
        self._gain = None

    def matrices(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Ad, Bd, L)`` for the step ``h`` (computed once per step size)."""
        found = self._cache.get(h)
        if found is None:
            found = per_step(self._cache, h, self._make_matrices)
        return found

    def _make_matrices(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ad, bd = self.model.matrices(h)
        return ad, bd, place_current_estimator(ad, self.poles, h)

    def startup_gain(self, h: float) -> np.ndarray:
        """``L`` of the start-up poles for the step ``h`` (computed once per step size)."""
        found = self._startup_gains.get(h)
        if found is None:
            found = per_step(self._startup_gains, h, lambda step: place_current_estimator(
                self.matrices(step)[0], self.startup_poles, step))
        return found

    def _gain_for(self, h: float, startup: bool) -> np.ndarray:
        return self.startup_gain(h) if startup else self.matrices(h)[2]

    def start(self, h: float, startup: bool = False) -> None:
        """Fix the gain used for the first correction (the first step size); ``startup``:
        that of the start-up poles."""
        self._gain = self._gain_for(h, startup)

    def correct(self, theta: float) -> np.ndarray:
        """Correct the stored prediction with the measurement ``theta`` at the same time."""
        if self._gain is None:
            raise RuntimeError("call start(h) before the first correction")
        self.innovation = theta - self.prior[0]
        self.estimate = self.prior + self._gain * self.innovation
        return self.estimate

    def predict(self, tau: float, h: float, startup: bool = False) -> np.ndarray:
        """Predict ``h`` ahead from the current estimate with ``tau`` held; the next
        correction uses the start-up gain if ``startup``, else the robust one."""
        ad, bd, gain = self.matrices(h)
        # @, not ndarray.dot: dot releases the GIL whatever the size, and in a host that
        # steps FMUs on several threads (libcosim) each release wakes the others
        self.prior = ad @ self.estimate + bd * tau
        self._gain = self.startup_gain(h) if startup else gain
        return self.prior

    def error_matrix(self, h: float) -> np.ndarray:
        """``(I - L C) Ad``: the linear error dynamics per sample."""
        ad, _, gain = self.matrices(h)
        return (np.eye(4) - np.outer(gain, C_THETA)) @ ad
