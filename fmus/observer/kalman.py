"""Steady-state Kalman current estimator on the test-bed model (the ``kalman`` kind).

Model
-----
The link itself (:class:`flexlink.physics.LinkModel`, ``model_modes`` = 1 or 2
elastic modes, two by default: the test-bed), linearised at rest
(:meth:`~flexlink.physics.LinkModel.linear_system`: the dynamics do not depend on
the hub angle, and the stiffening is quadratic in the rate) and sampled with the
zero-order hold of :func:`flexlink.nominal.zoh`, the one definition the
Luenberger kind and the controllers' predictor use. State ``[theta, q_1 .. q_N,
theta_dot, q_1dot .. q_Ndot]``; the published estimates are the design model's
four, ``[theta, q1, theta_dot, q1_dot]`` (the first mode is the same coordinate in
both models: the same clamped-free eigenfunction).

Same timing as the Luenberger kind (current-estimator form):

* predict  ``xbar_k = Ad xhat_(k-1) + Bd tau_(k-1)``
* correct  ``xhat_k = xbar_k + M d(theta_k - xbar_k[0])``

``d`` is the identity, or behind an encoder (``measurement_resolution`` ``q > 0``)
after the start-up stage the count's dead zone: an encoder that reads ``theta_k``
says the angle is within ``q / 2`` of it, so a prediction inside that count is
not corrected, and one outside is corrected by the innovation beyond the count's
edge, ``d(r) = sign(r) max(|r| - q / 2, 0)`` (quantisation-aware: the filter
keeps its gain in motion and stops chasing the rounding error near rest, where it
is an offset that holds over many samples, not the white noise ``R`` counts).

Noise model
-----------
Measurement: ``theta_k`` plus white noise of variance

    ``R = measurement_noise_floor^2 + measurement_resolution^2 / 12 + measurement_noise_std^2``

(an encoder's rounding error is uniform over one count ``q``: variance ``q^2 / 12``;
its additive noise; and a floor, the part of the innovation that no sensor
removes: the model's own error, which keeps the ideal-sensor design from
trusting the measurement without limit). Process: white acceleration noise on
every coordinate, spectral densities ``process_noise_hub`` [rad^2/s^3] on the
hub and ``process_noise_modal`` [m^2/s^3] on each mode: what the linear model
leaves out (stiffening, the nonlinear inertia, a torque disturbance), discretised
exactly over the step (Van Loan, 1978): ``Qd = int_0^h e^(A s) G W G^T e^(A' s) ds``.

``M = P C' / (C P C' + R)`` with ``P`` the stabilising solution of the filter's
discrete algebraic Riccati equation, found here by the structure-preserving
doubling algorithm (quadratic convergence, numpy only: no scipy at start-up;
checked against ``scipy.linalg.solve_discrete_are`` in the tests).

Start-up stage
--------------
Until ``startup_time`` (the controller's switch-on) the gain is that of the
*time-varying* Kalman filter started from the prior covariance ``P0 =
diag(startup_std ...)^2``: the least-squares estimate from the samples so far,
which with an ideal sensor reaches the resting plant's state within a few
samples and with a noisy one averages the noise as well as the model allows.
After it, the steady-state gain.

Choice of the defaults (measured, paper's initial estimate, 1 ms, 5 s): with the
floor 1e-5 rad and both process noises 9e-6 (3e-3 squared), the four loops on an
ideal sensor are within 2 % of the true-state loops (peaks 1.00 on the two-mode
plant, 1.02 on the one-mode plant, whose model the default two-mode estimator
does not match); on the default job a 12-bit encoder (``measurement_resolution``
2 pi / 4096) gives a torque RMS at rest of 0.18 N m with the count's dead zone (3.2
without it; the Luenberger kind: 27.5)
and white noise of 1e-3 rad 1.4-2.7 N m (Luenberger: 48). Ten times more process
noise (or a ten times lower floor) makes the one-mode loop diverge (the model
mismatch); less raises the residual vibration at rest on noisy sensors (a slow
estimate of the hub-free elastic modes).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ...nominal import zoh
from ...physics import LinkModel, LinkParameters
from ..matrix_exponential import expm
from ..step_size import per_step

__all__ = ["KalmanCore", "model_modes_for", "nyquist_step", "measurement_variance",
           "process_noise_covariances", "riccati_doubling", "steady_state_gain"]

#: Iterations of the doubling algorithm: each squares the convergence factor, so 60
#: reach any radius below 1 - 1e-16 (they stop as soon as the solution settles).
_MAX_DOUBLINGS = 60


@functools.lru_cache(maxsize=2)
def nyquist_step(model_modes: int) -> float:
    """``pi / omega``: the step at which the model's fastest hub-free mode aliases to 0 [s]
    (1.886 ms with two modes, 7.9 ms with one)."""
    return math.pi / float(LinkModel(LinkParameters(n_modes=model_modes))
                           .free_hub_frequencies().max())


def model_modes_for(step: float, model_modes: int = 0) -> int:
    """The elastic modes of the Kalman kind's model at the communication ``step`` [s].

    ``model_modes`` if given (1 or 2); 0: the most modes the step resolves, that is
    two below :func:`nyquist_step` of the two-mode model, else one. The model is
    designed for the step it runs at: at 2 ms the second mode (1665 rad/s hub-free)
    aliases, and a model that has it would estimate it from samples that cannot show it.
    """
    if model_modes:
        return model_modes
    return 2 if step < nyquist_step(2) else 1


def measurement_variance(floor: float, resolution: float, noise_std: float) -> float:
    """``R = floor^2 + resolution^2 / 12 + noise_std^2`` [rad^2]."""
    return floor * floor + resolution * resolution / 12.0 + noise_std * noise_std


def process_noise_covariances(a: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``Qd`` per unit spectral density on the hub and on the modal accelerations.

    For the state ``[coordinates, rates]`` of ``a`` (``n`` coordinates, the first the
    hub angle): white noise on the hub's acceleration, and on every modal
    acceleration, independent. ``Qd`` is linear in the densities, so the FMU's
    ``Qd = w_hub Qd_hub + w_modal Qd_modal`` needs only these two exponentials
    (shipped for the default step, whatever the densities).
    """
    size = a.shape[0]
    n = size // 2
    out = []
    for columns in ([n], list(range(n + 1, size))):
        g = np.zeros((size, len(columns)))
        for j, col in enumerate(columns):
            g[col, j] = 1.0
        big = np.zeros((2 * size, 2 * size))
        big[:size, :size] = -a * h
        big[:size, size:] = (g @ g.T) * h
        big[size:, size:] = a.T * h
        e = expm(big)
        q = e[size:, size:].T @ e[:size, size:]
        out.append(0.5 * (q + q.T))
    return out[0], out[1]


def riccati_doubling(a: np.ndarray, g: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Stabilising solution of ``X = a' X (I + g X)^-1 a + q`` (doubling algorithm).

    ``g = b r^-1 b'`` and ``q`` symmetric positive semi-definite; that is the DARE
    ``X = a' X a - a' X b (r + b' X b)^-1 b' X a + q``. Structure-preserving
    doubling (Chu, Fan and Lin, Linear Algebra Appl. 396, 2005): ``a_k``, ``g_k``,
    ``h_k`` with ``h_k -> X`` quadratically.

    Raises
    ------
    ValueError
        If it does not settle (the pair is not stabilisable or detectable).
    """
    n = a.shape[0]
    eye = np.eye(n)
    ak, gk, hk = a.copy(), g.copy(), q.copy()
    for _ in range(_MAX_DOUBLINGS):
        w = np.linalg.solve(eye + gk @ hk, np.column_stack([ak, gk]))
        w_a, w_g = w[:, :n], w[:, n:]
        h_next = hk + ak.T @ hk @ w_a
        gk = gk + ak @ w_g @ ak.T
        ak = ak @ w_a
        done = np.max(np.abs(h_next - hk)) <= 1e-15 * max(1.0, np.max(np.abs(h_next)))
        hk = 0.5 * (h_next + h_next.T)
        gk = 0.5 * (gk + gk.T)
        if done:
            if not np.all(np.isfinite(hk)):
                break
            return hk
    raise ValueError("the Kalman filter's Riccati equation has no stabilising solution "
                     "(is there process noise on every mode, and a measurement variance > 0?)")


def steady_state_gain(ad: np.ndarray, c: np.ndarray, qd: np.ndarray, r: float):
    """Gain ``M`` of the steady-state current estimator, and the prior covariance ``P``.

    ``P`` solves ``P = Ad P Ad' - Ad P c' (c P c' + r)^-1 c P Ad' + Qd``; ``M = P c' /
    (c P c' + r)``. The error obeys ``e_k = (I - M c)(Ad e_(k-1) + w) - M v``.
    """
    p = riccati_doubling(ad.T, np.outer(c, c) / r, qd)
    pc = p @ c
    return pc / (c @ pc + r), p


class KalmanCore:
    """Kalman current estimator over the test-bed model, with its start-up stage.

    Parameters
    ----------
    model_modes : {1, 2}
        Elastic modes of the model (the link's, at the paper's parameters).
    measurement_var : float
        ``R`` [rad^2] (:func:`measurement_variance`), > 0.
    process_noise : (float, float)
        Spectral densities on the hub [rad^2/s^3] and on each mode [m^2/s^3]; the
        modal one > 0 (the elastic modes are undamped: without noise on them
        their estimate never converges).
    startup_std : (float, float, float, float)
        Standard deviations of the prior's error in ``theta`` [rad], each modal
        coordinate [m], ``theta_dot`` [rad/s], each modal rate [m/s]: ``P0``.
    initial_estimate : array_like
        ``[theta, q1, theta_dot, q1_dot]`` before the first measurement (the other
        modes' prior is 0).
    params : LinkParameters, optional
        The link the model is made of (the paper's by default).
    resolution : float
        The encoder's count angle ``q`` [rad] (``measurement_resolution``): the dead zone
        of the correction after the start-up stage is ``q / 2``; 0: none.
    """

    #: What a correction and a prediction change (each replaced, never changed in
    #: place): a :class:`~.stamped.MeasurementTimeline` keeps and restores them.
    SNAPSHOT = ("prior", "estimate", "_gain", "_p_prior", "_p_post", "_startup")

    def __init__(self, model_modes: int = 2, measurement_var: float = 1e-10,
                 process_noise=(9e-6, 9e-6), startup_std=(0.1, 0.01, 1.0, 1.0),
                 initial_estimate=(0.1, 0.004, 0.2, 0.5),
                 params: LinkParameters | None = None, resolution: float = 0.0) -> None:
        problems = []
        if not (math.isfinite(resolution) and resolution >= 0.0):
            problems.append(f"measurement_resolution = {resolution!r}: must be >= 0")
        if model_modes not in (1, 2):
            problems.append(f"model_modes = {model_modes!r}: allowed are 1 and 2")
        if not (math.isfinite(measurement_var) and measurement_var > 0.0):
            problems.append(f"measurement variance = {measurement_var!r}: must be > 0")
        hub, modal = (float(v) for v in process_noise)
        if not (math.isfinite(hub) and hub >= 0.0):
            problems.append(f"process_noise_hub = {hub!r}: must be >= 0")
        if not (math.isfinite(modal) and modal > 0.0):
            problems.append(f"process_noise_modal = {modal!r}: must be > 0")
        stds = [float(v) for v in startup_std]
        if len(stds) != 4 or not all(math.isfinite(v) and v > 0.0 for v in stds):
            problems.append(f"start-up standard deviations = {startup_std!r}: need 4, each > 0")
        x0 = np.asarray(initial_estimate, dtype=float)
        if x0.shape != (4,) or not np.all(np.isfinite(x0)):
            problems.append(f"initial estimate = {initial_estimate!r}: need 4 finite numbers")
        if problems:
            raise ValueError("; ".join(problems))
        link = LinkModel((params or LinkParameters()).replace(n_modes=model_modes))
        self.a, self.b = link.linear_system()
        size = self.a.shape[0]
        n = size // 2
        #: positions of the published estimates [theta, q1, theta_dot, q1_dot]
        self.index = (0, 1, n, n + 1)
        self.c = np.zeros(size)
        self.c[0] = 1.0
        self.r = float(measurement_var)
        #: Half the encoder's count: the correction's dead zone after the start-up stage.
        self.dead_zone = 0.5 * float(resolution)
        self.noise = (hub, modal)
        coordinate_std = [stds[0]] + [stds[1]] * (n - 1)
        rate_std = [stds[2]] + [stds[3]] * (n - 1)
        self._p_prior = np.diag(np.square(coordinate_std + rate_std))
        self._p_post = self._p_prior
        self.prior = np.zeros(size)
        self.prior[list(self.index)] = x0
        self.estimate = self.prior.copy()
        self.innovation = 0.0
        self._cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._startup = False
        self._gain: np.ndarray | None = None

    def matrices(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(Ad, Bd, Qd, M)`` for the step ``h`` (computed once per step size)."""
        found = self._cache.get(h)
        if found is None:
            found = per_step(self._cache, h, self._make_matrices)
        return found

    def _make_matrices(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        ad, bd = zoh(self.a, self.b, h)
        q_hub, q_modal = process_noise_covariances(self.a, h)
        qd = self.noise[0] * q_hub + self.noise[1] * q_modal
        gain, _ = steady_state_gain(ad, self.c, qd, self.r)
        return ad, bd, qd, gain

    def error_matrix(self, h: float) -> np.ndarray:
        """``(I - M C) Ad``: the steady-state error dynamics per sample."""
        ad, _, _, gain = self.matrices(h)
        return (np.eye(len(self.c)) - np.outer(gain, self.c)) @ ad

    def start(self, h: float, startup: bool = False) -> None:
        """Set up the first correction: the time-varying gain from ``P0`` (``startup``) or
        the steady-state gain of the step ``h``."""
        self._gain = self.matrices(h)[3]
        self._startup = startup

    def correct(self, theta: float) -> np.ndarray:
        """Correct the stored prediction with ``theta`` at the same time; the estimate of the
        full model state. (Idempotent within a sample: the start-up covariance update
        starts from the stored prior covariance each time.)"""
        if self._gain is None:
            raise RuntimeError("call start(h) before the first correction")
        self.innovation = innovation = theta - self.prior[0]
        if self._startup:
            p = self._p_prior
            pc = p @ self.c
            gain = pc / (pc[0] + self.r)
            keep = np.eye(len(gain)) - np.outer(gain, self.c)
            self._p_post = keep @ p @ keep.T + np.outer(gain, gain) * self.r  # Joseph form
        else:
            gain = self._gain
            zone = self.dead_zone
            if zone:  # the prediction within the count the encoder reads: no correction
                innovation = (innovation - zone if innovation > zone
                              else innovation + zone if innovation < -zone else 0.0)
        self.estimate = self.prior + gain * innovation
        return self.estimate

    def published(self, state: np.ndarray) -> list[float]:
        """The design model's four states ``[theta, q1, theta_dot, q1_dot]`` of ``state``."""
        i0, i1, i2, i3 = self.index
        return [float(state[i0]), float(state[i1]), float(state[i2]), float(state[i3])]

    def predict(self, tau: float, h: float, startup: bool = False) -> np.ndarray:
        """Predict ``h`` ahead with ``tau`` held; the next correction is a start-up one
        if ``startup``."""
        ad, bd, qd, gain = self.matrices(h)
        # @, not ndarray.dot: dot releases the GIL whatever the size, and in a host that
        # steps FMUs on several threads (libcosim) each release wakes the others
        self.prior = ad @ self.estimate + bd * tau
        if startup:
            self._p_prior = ad @ self._p_post @ ad.T + qd
        self._startup = startup
        self._gain = gain
        return self.prior
