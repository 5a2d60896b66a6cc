"""The observer FMU: estimates [theta, q1, theta_dot, q1_dot] from the hub angle.

(``q1`` is the first modal coordinate, the paper's q21.)

Three kinds (parameter ``kind``):

* ``luenberger`` (default): sampled-data current estimator on the one-mode
  nominal model (:mod:`.luenberger`); poles ``flex_pole_re +- j flex_pole_im``,
  ``rigid_pole_1``, ``rigid_pole_2`` [rad/s].
* ``kalman``: steady-state Kalman current estimator on the test-bed model (the
  link itself, ``model_modes`` elastic modes; :mod:`.kalman`), measurement noise
  from the sensor (``measurement_resolution``, ``measurement_noise_std``, a
  ``measurement_noise_floor``), process noise ``process_noise_hub`` and
  ``process_noise_modal``. It publishes the same four estimates.
* ``sliding-mode``: the paper's observer, eq. 29-30 and 37-39 (:mod:`.sliding`),
  integrated with ``internal_step``.

Start-up stage (``luenberger`` and ``kalman``): corrections at sample times before
``startup_time`` (default 0.02 s, the controllers' ``t_on``: the plant is at rest
and nothing drives it) use the stage's own gain: the Luenberger kind that of the
``startup_*_pole*`` poles, the Kalman kind that of the time-varying Kalman filter
from the prior covariance ``startup_std_*``; later ones the robust gain. The
estimate is handed over as it stands. ``startup_time = 0``: no start-up stage.

Timing (current-estimator form): the outputs at ``t_k`` use ``theta`` at ``t_k``
(after setting ``theta`` they follow it, no ``doStep`` needed) and ``tau`` only
through ``t_(k-1)``: ``doStep(t_k, h)`` predicts ``t_k + h`` from the estimate
at ``t_k`` and the torque held over the step. The prediction is corrected once
per sample, with the ``theta`` of that sample, when the outputs are needed. All outputs declare the
``theta`` feedthrough; for the sliding-mode kind only ``innovation`` actually
uses it (its states are integrated with ``theta`` held from the previous point).
The start estimate parameters are the *prior* at the start time: the Luenberger
kind corrects it with the measurement at the start time, using the gain of the
step ``communication_step`` (later corrections use the gain of the step taken).

Prediction-estimator form (``prediction_estimator = true``, Luenberger kind; for
a master that passes outputs on only after every FMU stepped, e.g. a Jacobi
one): ``theta`` at ``t_k`` corrects the estimate as above (only ``innovation``
shows it), and after ``doStep`` the four estimates are the prediction for
``t_k+1`` from that corrected estimate and the torque held: no correction with
the stale ``theta``. At the start they are the prior. The declared feedthrough
from ``theta`` is then a superset for the estimates. (The sliding-mode kind's
estimates are of that form already.)

Time stamps (Luenberger and Kalman kinds): with ``theta_time`` connected to the
plant's ``sample_time`` the observer sees how late (or early) the master hands it
each measurement and uses it at the time it was taken
(:class:`~.stamped.MeasurementTimeline`): on flexlink's Gauss-Seidel master that is
the current estimator above, on a Jacobi master the prediction form, on a
step-then-pass master the current estimator again (the measurement of ``t_k+1``
that arrives before ``doStep(t_k)`` waits for ``t_k+1``), all with the same
parameters; ``prediction_estimator`` is then not used. The estimates are always
for the observer's time, published as ``estimate_time``. With ``tau_time`` (the
controller's) and ``torque_lead`` (the plant's) connected, the prediction over a
step uses the torque the plant holds over it, also when the master has already
handed the observer the next one.

Errors (``fmi2Error``, message names the time and the variable): a non-finite
``theta`` or ``tau``; an estimate leaving the divergence bound
:data:`DIVERGENCE_BOUND` (|theta_hat| 100 rad, |q1_hat| 1 m, |theta_dot_hat|
1e3 rad/s, |q1_dot_hat| 1e3 m/s: far beyond anything the link does; a 1 m modal
coordinate is a 2 m tip deflection). The outputs keep their last finite values.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from ..skeleton import (
    FmuError,
    ParameterProblem,
    TableSlave,
    Variable,
    strictly_above,
    strictly_below,
)
from .kalman import KalmanCore, measurement_variance, model_modes_for, nyquist_step
from .luenberger import DEFAULT_POLES, STARTUP_POLES, STARTUP_TIME, LuenbergerCore
from .sliding import KBARS, SlidingModeCore, SwitchingBounds
from .stamped import MeasurementTimeline

__all__ = ["FlexlinkObserver", "FlexlinkKalmanObserver", "VARIABLES", "KALMAN_VARIABLES",
           "DIVERGENCE_BOUND", "ESTIMATE_NAMES", "KINDS", "check_parameters",
           "check_kalman_parameters"]

_FEEDTHROUGH = ("theta", "theta_time")

#: Output names of the four estimates, in state order.
ESTIMATE_NAMES = ("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat")

#: Largest magnitude an estimate may reach before the FMU reports divergence.
DIVERGENCE_BOUND = (100.0, 1.0, 1.0e3, 1.0e3)

#: Values of the ``kind`` parameter.
KINDS = ("luenberger", "kalman", "sliding-mode")

#: Error poles [1/s]: each < 0 (the validator), the flexible pair's real part too.
_POLES = ("flex_pole_re", "rigid_pole_1", "rigid_pole_2",
          "startup_flex_pole_re", "startup_rigid_pole_1", "startup_rigid_pole_2",
          "smo_pole_1", "smo_pole_2", "smo_pole_3", "smo_pole_4")
#: Kalman parameters that must be strictly positive (the validator).
_POSITIVE = ("measurement_noise_floor", "process_noise_modal", "startup_std_theta",
             "startup_std_q", "startup_std_theta_dot", "startup_std_q_dot")
#: A sample at ``t`` is in the start-up stage if ``t < startup_time - _TIME_TOL``: the
#: same partition of sample times as the controllers' switch-on (``t >= t_on - tol``).
_TIME_TOL = 1e-9
_B_THETA, _B_Q1, _B_THETA_DOT, _B_Q1_DOT = DIVERGENCE_BOUND

VARIABLES = (
    Variable("theta", "input", 0.0, "Measured hub angle at the communication point", "rad"),
    Variable("tau", "input", 0.0, "Applied hub torque, held over the communication step",
             "N.m"),
    Variable("theta_time", "input", -1.0,
             "Time stamp of theta: the time it was taken (the plant's sample_time); "
             "negative: none (theta is then taken as of the observer's time)", "s"),
    Variable("tau_time", "input", -1.0,
             "Time stamp of tau: the time the controller made it for (its tau_time); "
             "negative: none (tau is taken as held over the coming step)", "s"),
    Variable("torque_lead", "input", 0.0,
             "How early the plant applies the torque (its torque_lead): the torque held over "
             "t -> t + h is the one made for t + torque_lead", "s"),
    Variable("theta_hat", "output", 0.1, "Estimated hub angle", "rad", depends_on=_FEEDTHROUGH),
    Variable("q1_hat", "output", 0.004, "Estimated modal coordinate q1 (the paper's q21)", "m",
             depends_on=_FEEDTHROUGH),
    Variable("theta_dot_hat", "output", 0.2, "Estimated hub rate", "rad/s",
             depends_on=_FEEDTHROUGH),
    Variable("q1_dot_hat", "output", 0.5, "Estimated rate of q1", "m/s",
             depends_on=_FEEDTHROUGH),
    # beside the estimates: a master copies the five to the controller as one run
    Variable("estimate_time", "output", 0.0,
             "Time stamp of the estimates: the time they are for (the observer's time)", "s",
             depends_on=()),
    Variable("innovation", "output", 0.0, "Measured minus predicted hub angle", "rad",
             depends_on=_FEEDTHROUGH),
    Variable("kind", "parameter", "luenberger",
             "Observer kind: 'luenberger' (default), 'kalman' (on the test-bed model) or "
             "'sliding-mode' (the paper's)", type="String"),
    # A prior estimate beyond the divergence bound would be an error at once.
    Variable("theta_hat_start", "parameter", 0.1, "Prior estimate of theta at the start", "rad",
             min=-_B_THETA, max=_B_THETA),
    Variable("q1_hat_start", "parameter", 0.004, "Prior estimate of q1 at the start", "m",
             min=-_B_Q1, max=_B_Q1),
    Variable("theta_dot_hat_start", "parameter", 0.2, "Prior estimate of theta_dot", "rad/s",
             min=-_B_THETA_DOT, max=_B_THETA_DOT),
    Variable("q1_dot_hat_start", "parameter", 0.5, "Prior estimate of q1_dot", "m/s",
             min=-_B_Q1_DOT, max=_B_Q1_DOT),
    Variable("flex_pole_re", "parameter", DEFAULT_POLES[0].real,
             "Luenberger: real part of the flexible error pole pair (< 0)", "1/s", max=0.0),
    Variable("flex_pole_im", "parameter", DEFAULT_POLES[0].imag,
             "Luenberger: imaginary part of the flexible pair (0: a double real pole)", "1/s",
             min=0.0),
    Variable("rigid_pole_1", "parameter", DEFAULT_POLES[2].real,
             "Luenberger: first rigid error pole (< 0)", "1/s", max=0.0),
    Variable("rigid_pole_2", "parameter", DEFAULT_POLES[3].real,
             "Luenberger: second rigid error pole (< 0)", "1/s", max=0.0),
    Variable("startup_time", "parameter", STARTUP_TIME,
             "Luenberger and Kalman: corrections before this time (the controller's t_on) "
             "use the start-up stage's gain; 0: no start-up stage", "s", min=0.0),
    Variable("startup_flex_pole_re", "parameter", STARTUP_POLES[0].real,
             "Luenberger start-up stage: real part of the flexible pole pair (< 0)", "1/s",
             max=0.0),
    Variable("startup_flex_pole_im", "parameter", STARTUP_POLES[0].imag,
             "Luenberger start-up stage: imaginary part of the flexible pair", "1/s", min=0.0),
    Variable("startup_rigid_pole_1", "parameter", STARTUP_POLES[2].real,
             "Luenberger start-up stage: first rigid pole (< 0)", "1/s", max=0.0),
    Variable("startup_rigid_pole_2", "parameter", STARTUP_POLES[3].real,
             "Luenberger start-up stage: second rigid pole (< 0)", "1/s", max=0.0),
    Variable("model_modes", "parameter", 0,
             "Kalman: elastic modes of the test-bed model (the link, linearised at rest); 0: "
             "as many as communication_step resolves (2 below 1.886 ms, else 1)",
             type="Integer", min=0, max=2),
    Variable("measurement_resolution", "parameter", 0.0,
             "Kalman: the sensor's count angle q, 2 pi / counts (0: none); variance q^2/12, and "
             "no correction of a prediction within q/2 of the reading after the start-up stage",
             "rad", min=0.0, max=math.pi),
    Variable("measurement_noise_std", "parameter", 0.0,
             "Kalman: standard deviation of the sensor's noise", "rad", min=0.0, max=1.0),
    Variable("measurement_noise_floor", "parameter", 1e-5,
             "Kalman: innovation no sensor removes (the model's error), in the measurement "
             "variance with the sensor's (> 0)", "rad", min=0.0, max=1.0),
    Variable("process_noise_hub", "parameter", 9e-6,
             "Kalman: spectral density of white hub-acceleration noise", "rad2/s3", min=0.0),
    Variable("process_noise_modal", "parameter", 9e-6,
             "Kalman: spectral density of white noise on each modal acceleration (> 0)",
             "m2/s3", min=0.0),
    Variable("startup_std_theta", "parameter", 0.1,
             "Kalman start-up stage: standard deviation of the prior's theta error (> 0)",
             "rad", min=0.0),
    Variable("startup_std_q", "parameter", 0.01,
             "Kalman start-up stage: standard deviation of each modal coordinate's prior "
             "error (> 0)", "m", min=0.0),
    Variable("startup_std_theta_dot", "parameter", 1.0,
             "Kalman start-up stage: standard deviation of the prior's theta_dot error (> 0)",
             "rad/s", min=0.0),
    Variable("startup_std_q_dot", "parameter", 1.0,
             "Kalman start-up stage: standard deviation of each modal rate's prior error "
             "(> 0)", "m/s", min=0.0),
    # A sampled-data design: above the Nyquist step of its model's flexible mode
    # (hub-free, 398 rad/s: pi / 398 = 7.9 ms) the discrete model aliases it.
    Variable("communication_step", "parameter", 1e-3,
             "Luenberger and Kalman: step whose gain corrects the start estimate (> 0)", "s",
             min=0.0, max=7.8e-3),
    Variable("prediction_estimator", "parameter", False,
             "Luenberger and Kalman: publish the prediction for t_k+1 after doStep (theta_k "
             "corrects the estimate when set) instead of the estimate corrected with theta "
             "at t_k",
             type="Boolean"),
    Variable("kbar", "parameter", "published",
             "Sliding-mode: Luenberger part 'published' or 'placed' (at smo_pole_1..4)",
             type="String"),
    Variable("smo_pole_1", "parameter", -10.0, "Sliding-mode: first placed pole (< 0)", "1/s",
             max=0.0),
    Variable("smo_pole_2", "parameter", -11.0, "Sliding-mode: second placed pole (< 0)", "1/s",
             max=0.0),
    Variable("smo_pole_3", "parameter", -12.0, "Sliding-mode: third placed pole (< 0)", "1/s",
             max=0.0),
    Variable("smo_pole_4", "parameter", -13.0, "Sliding-mode: fourth placed pole (< 0)", "1/s",
             max=0.0),
    Variable("eq39_terms", "parameter", True,
             "Sliding-mode: include the -k_i xhat_i terms of eq. 39", type="Boolean"),
    # damping gains of eq. 39: a negative one would feed the estimate back unstably
    Variable("eq39_gain_2", "parameter", 10.0, "Sliding-mode: eq. 39a gain", "1/s", min=0.0),
    Variable("eq39_gain_3", "parameter", 10.0, "Sliding-mode: eq. 39b gain", "1/s", min=0.0),
    Variable("eq39_gain_4", "parameter", 10.0, "Sliding-mode: eq. 39c gain", "1/s", min=0.0),
    # bounds and margins of eq. 37-38 are magnitudes; e3_bound divides (> 0)
    Variable("eta_ob", "parameter", 0.1, "Sliding-mode: reaching margin of eq. 37", "rad/s",
             min=0.0),
    Variable("e3_bound", "parameter", 0.5,
             "Sliding-mode: desired bound of the theta_dot error (eq. 37-38, > 0)", "rad/s",
             min=0.0),
    Variable("e4_guess", "parameter", 0.5,
             "Sliding-mode: guessed max q1_dot error (eq. 38a)", "m/s", min=0.0),
    Variable("df3_bound", "parameter", 100.0,
             "Sliding-mode: bound on the f3 model uncertainty (eq. 38b)", "rad/s2", min=0.0),
    Variable("df4_bound", "parameter", 100.0,
             "Sliding-mode: bound on the f4 model uncertainty (eq. 38c)", "m/s2", min=0.0),
    Variable("internal_step", "parameter", 5e-6,
             "Sliding-mode: largest internal integration step (> 0)", "s", min=0.0),
)


def _choices(choices) -> str:
    return "allowed are " + ", ".join(repr(c) for c in choices[:-1]) + f" and {choices[-1]!r}"


def check_parameters(values: Mapping[str, Any]) -> list[ParameterProblem]:
    """The observer's validator: the String choices, stable poles, strictly positive steps
    and noises, and the Kalman kind's step below its model's Nyquist step."""
    problems = [ParameterProblem(name, values.get(name), _choices(choices))
                for name, choices in (("kind", KINDS), ("kbar", KBARS))
                if values.get(name) not in choices]
    problems += strictly_below(values, _POLES, 0.0, "an error pole needs a negative real part")
    problems += strictly_above(values, ("communication_step", "e3_bound", "internal_step"), 0.0)
    problems += strictly_above(values, _POSITIVE, 0.0)
    step, modes = values.get("communication_step"), values.get("model_modes")
    if (values.get("kind") == "kalman" and modes in (0, 1, 2) and isinstance(step, float)
            and step > 0.0 and step >= nyquist_step(modes := model_modes_for(step, modes))):
        problems.append(ParameterProblem(
            "communication_step", step,
            f"must be < {nyquist_step(modes):.4g} s for the kalman kind with model_modes = "
            f"{modes} (the model's fastest elastic mode aliases at that step)"))
    return problems


def _pole_set(re: float, im: float, rigid_1: float, rigid_2: float) -> tuple:
    re, im = float(re), float(im)
    return (complex(re, im), complex(re, -im), float(rigid_1), float(rigid_2))


class FlexlinkObserver(TableSlave):
    """State observer for the single flexible link (Chalhoub et al. 2006, section 4)."""

    VARIABLES = VARIABLES
    description = (
        "State observer of the single flexible link from the hub angle: sampled-data "
        "Luenberger current estimator (default) with a start-up stage, a Kalman current "
        "estimator on the test-bed model, or the sliding-mode observer of Chalhoub et al., "
        "J. Sound Vib. 291 (2006) 437-461, section 4"
    )
    check_parameters = staticmethod(check_parameters)

    @property
    def estimate_time(self) -> float:
        """The estimates' time stamp: the observer's own time."""
        return self.time

    def _in_startup(self, t: float) -> bool:
        return t < self.startup_time - _TIME_TOL

    def build_core(self) -> None:
        start = [float(getattr(self, n + "_start")) for n in ESTIMATE_NAMES]
        self._predicting = self.kind != "sliding-mode" and bool(self.prediction_estimator)
        self._full_state = self.kind == "kalman"  # publishes 4 of the model's states
        try:
            if self.kind == "luenberger":
                self.core = LuenbergerCore(
                    _pole_set(self.flex_pole_re, self.flex_pole_im, self.rigid_pole_1,
                              self.rigid_pole_2), start,
                    startup_poles=_pole_set(self.startup_flex_pole_re, self.startup_flex_pole_im,
                                            self.startup_rigid_pole_1,
                                            self.startup_rigid_pole_2))
                self.core.start(float(self.communication_step), self._in_startup(self.time))
            elif self.kind == "kalman":
                self.core = KalmanCore(
                    model_modes_for(float(self.communication_step), int(self.model_modes)),
                    measurement_variance(float(self.measurement_noise_floor),
                                         float(self.measurement_resolution),
                                         float(self.measurement_noise_std)),
                    (float(self.process_noise_hub), float(self.process_noise_modal)),
                    (float(self.startup_std_theta), float(self.startup_std_q),
                     float(self.startup_std_theta_dot), float(self.startup_std_q_dot)),
                    start, resolution=float(self.measurement_resolution))
                self.core.start(float(self.communication_step), self._in_startup(self.time))
            else:
                bounds = SwitchingBounds(self.eta_ob, self.e3_bound, self.e4_guess,
                                         self.df3_bound, self.df4_bound)
                self.core = SlidingModeCore(
                    kbar=self.kbar,
                    poles=[self.smo_pole_1, self.smo_pole_2, self.smo_pole_3, self.smo_pole_4],
                    eq39=bool(self.eq39_terms),
                    feedback_gains=(self.eq39_gain_2, self.eq39_gain_3, self.eq39_gain_4),
                    bounds=bounds, initial_estimate=start,
                    internal_step=float(self.internal_step),
                )
        except ValueError as exc:
            raise FmuError(str(exc)) from None
        self._timeline = (MeasurementTimeline(self.core, self.time)
                          if isinstance(self.core, (LuenbergerCore, KalmanCore)) else None)
        #: ``(tau_time, tau)`` received at the step before.
        self._previous_torque = (-1.0, 0.0)
        self._step = float(self.communication_step)

    def on_inputs_changed(self, names: list[str]) -> None:
        # A bad measurement is an error at once; the correction with a good one
        # waits until the outputs are needed (one correction per sample).
        if "theta" in names and not math.isfinite(self.theta):
            raise FmuError(f"input theta = {self.theta!r}: must be finite")

    def refresh_outputs(self) -> None:
        """Correct the prediction at t_k with theta at t_k; publish the corrected
        estimate (current-estimator form) or the prediction itself (prediction form)."""
        core = self.core
        if self.theta_time >= 0.0 and self._timeline is not None:
            # the lag this master gives the measurement, compensated (see .stamped)
            estimate = self._timeline.estimate(self.theta, self.theta_time, self._step)
        else:
            estimate = core.correct(self.theta)
            if self._predicting:
                estimate = core.prior
        # plain floats on the hot path
        estimate = core.published(estimate) if self._full_state else estimate.tolist()
        self._check_bound(estimate, self.time)
        self.theta_hat, self.q1_hat, self.theta_dot_hat, self.q1_dot_hat = estimate
        self.innovation = float(core.innovation)

    def step(self, current_time: float, step_size: float) -> None:
        core = self.core
        self._step = step_size
        if self._timeline is not None and self.theta_time >= 0.0:
            end = current_time + step_size
            self._timeline.predict(self._torque_held(current_time, step_size), step_size,
                                   end < self.startup_time - _TIME_TOL, end)  # _in_startup
        elif isinstance(core, (LuenbergerCore, KalmanCore)):  # checked once corrected
            core.predict(self.tau, step_size, self._in_startup(current_time + step_size))
        else:
            # The sliding-mode kind integrates the estimate itself: a divergence
            # is reported by the step that diverged.
            estimate = core.predict(self.theta, self.tau, step_size)
            self._check_bound(estimate.tolist(), current_time + step_size)

    def _torque_held(self, t: float, h: float) -> float:
        """The torque the plant holds over ``t -> t + h``: the one made for ``t`` plus the
        plant's lead, the current input or the one before (a master that steps the
        controller before the observer hands it the next one already); without a stamp,
        the input."""
        tau, stamp = self.tau, self.tau_time
        if stamp < 0.0:
            return tau
        lead = self.torque_lead
        wanted = t + round(lead / h) * h if lead else t
        previous, self._previous_torque = self._previous_torque, (stamp, tau)
        if abs(stamp - wanted) < 0.5 * h or abs(previous[0] - wanted) >= 0.5 * h:
            return tau
        return previous[1]

    @staticmethod
    def _check_bound(estimate: list[float], t: float) -> None:
        """The divergence guard (every kind): an estimate beyond its bound is an error."""
        th, q1, thd, q1d = estimate
        if (abs(th) <= _B_THETA and abs(q1) <= _B_Q1 and abs(thd) <= _B_THETA_DOT
                and abs(q1d) <= _B_Q1_DOT):  # one unrolled test, also false for NaN
            return
        for name, value, bound in zip(ESTIMATE_NAMES, estimate, DIVERGENCE_BOUND, strict=True):
            if not abs(value) <= bound:
                raise FmuError(f"estimate {name} = {value:.6g} at t = {t:.9g} s left the "
                               f"divergence bound {bound:g}: the observer diverged")


#: The parameters of the other kinds (and the choice of kind): not in the Kalman FMU.
_NOT_KALMAN = frozenset({"kind", "flex_pole_re", "flex_pole_im", "rigid_pole_1",
                         "rigid_pole_2", "startup_flex_pole_re", "startup_flex_pole_im",
                         "startup_rigid_pole_1", "startup_rigid_pole_2", "kbar", "smo_pole_1",
                         "smo_pole_2", "smo_pole_3", "smo_pole_4", "eq39_terms", "eq39_gain_2",
                         "eq39_gain_3", "eq39_gain_4", "eta_ob", "e3_bound", "e4_guess",
                         "df3_bound", "df4_bound", "internal_step"})

#: The Kalman observer FMU's variables: the observer's, less the other kinds' parameters.
KALMAN_VARIABLES = tuple(v for v in VARIABLES if v.name not in _NOT_KALMAN)


def check_kalman_parameters(values: Mapping[str, Any]) -> list[ParameterProblem]:
    """The Kalman observer's validator: the observer's, for its one kind."""
    return check_parameters({**values, "kind": "kalman", "kbar": KBARS[0]})


class FlexlinkKalmanObserver(FlexlinkObserver):
    """The observer of the Kalman kind only: all its parameters are numbers.

    The same slave as :class:`FlexlinkObserver` with ``kind = "kalman"``, bit for
    bit, without the String ``kind`` to set: the observer of a loop for masters
    that set no String parameter (fmpy's ``simulate_ssp``; CoFmuPy sets every
    parameter as a Real). ``flexlink export`` puts it in the SSP for an observer of
    the Kalman kind.
    """

    VARIABLES = KALMAN_VARIABLES
    description = (
        "State observer of the single flexible link from the hub angle: steady-state Kalman "
        "current estimator on the test-bed model (the link, linearised at rest), with a "
        "start-up stage and time-stamped measurements (flexlink; after Chalhoub et al., "
        "J. Sound Vib. 291 (2006) 437-461, section 4)"
    )
    check_parameters = staticmethod(check_kalman_parameters)
    #: Not a variable: the one kind of this FMU.
    kind = "kalman"
