"""The observers (section 4), written again without flexlink.

Design model: the one-mode nominal model ``x = [theta, q21, theta', q21']`` with
``f3 = ghat_r1 + b1 tau`` (eq. 10) and ``f4 = ghat_r2 + b2 tau`` (eq. 28), exact ``b1``,
``b2`` from :mod:`tests.independent.link`. Linearised at 0 by hand: every term of eq. 10
and eq. 28 carries a factor ``x2``, so only ``d/dx2`` survives, ``770000/6`` and
``-930000/6``.

Luenberger current estimator (the project's documented design): ``Ad, Bd`` by
``scipy.signal.cont2discrete`` (zero-order hold), ``L`` by ``scipy.signal.place_poles``
on the pair ``(Ad, C Ad)`` so that ``eig((I - L C) Ad) = exp(s h)``; the recursion
``xbar_k = Ad xhat_(k-1) + Bd tau_(k-1)``, ``xhat_k = xbar_k + L (theta_k - xbar_k[0])``;
the start-up stage (issue 15): corrections at sample times ``t < startup_time`` use the
gain of the start-up poles.

Kalman current estimator on the test-bed model (issue 15): the link linearised at rest
from the constants of :mod:`tests.independent.link` (``M0 = [[J0, c'], [c, Mq]]``,
stiffness ``diag(0, K)``), ZOH by ``cont2discrete``, white acceleration noise
discretised by quadrature, the gain from ``scipy.linalg.solve_discrete_are``; the
start-up stage is the time-varying Kalman recursion from ``P0``.

Sliding-mode observer (eq. 29-30, 37-39) with the project's documented integration:
semi-implicit Euler over ``ceil(h / internal_step)`` equal substeps, rates first.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.signal import cont2discrete, place_poles

from .control import g_hat_r1
from .link import Link

_ONE_MODE = Link(n_modes=1)

#: The paper's published gain of the sliding-mode observer (section 5).
PUBLISHED_KBAR = (46.0, 55.606, 155791.0, 188164.0)


def g_hat_r2(x2: float, x3: float, x4: float) -> float:
    """Eq. 28 as printed."""
    return -x2 * (650000.0 * x2**2 + 60.0 * x2 * x3**2 - 780.0 * x4 + 80.0 * x3 + 930000.0) \
        / (300.0 * x2**2 + 6.0)


def linear_model() -> tuple[np.ndarray, np.ndarray]:
    b1, b2 = _ONE_MODE.one_mode_b(0.0)
    a = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0],
                  [0.0, 770000.0 / 6.0, 0.0, 0.0], [0.0, -930000.0 / 6.0, 0.0, 0.0]])
    return a, np.array([0.0, 0.0, b1, b2])


@lru_cache(maxsize=16)
def _discrete(h: float) -> tuple[np.ndarray, np.ndarray]:
    a, b = linear_model()
    ad, bd, *_ = cont2discrete((a, b[:, None], np.eye(4), np.zeros((4, 1))), h, method="zoh")
    return ad, bd.ravel()


def discrete(h: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Ad, Bd)`` of the zero-order-hold discretisation at the step ``h``."""
    ad, bd = _discrete(float(h))
    return ad.copy(), bd.copy()


def current_estimator_gain(poles, h: float) -> np.ndarray:
    return _gain(tuple(complex(p) for p in poles), float(h)).copy()


@lru_cache(maxsize=64)
def _gain(poles, h: float) -> np.ndarray:
    """``L`` with ``eig((I - L C) Ad) = exp(poles h)``."""
    ad, _ = discrete(h)
    c_ad = ad[0:1, :]
    z = np.exp(np.asarray(poles, dtype=complex) * h)
    return place_poles(ad.T, c_ad.T, z).gain_matrix.T.ravel()


def continuous_gain(poles) -> np.ndarray:
    """``kbar`` with ``eig(A - kbar C) = poles`` (the sliding-mode observer's placed gain)."""
    a, _ = linear_model()
    c = np.array([[1.0, 0.0, 0.0, 0.0]])
    return place_poles(a.T, c.T, np.asarray(poles, dtype=float)).gain_matrix.T.ravel()


#: The documented defaults (issue 15): robust and start-up poles [1/s], start-up length.
DEFAULT_POLES = (-196 + 200j, -196 - 200j, -250.0, -300.0)
STARTUP_POLES = (-600 + 300j, -600 - 300j, -700.0, -800.0)
STARTUP_TIME = 0.02


class Luenberger:
    """The current estimator; ``gain(h)`` is recomputed for every step length; before
    ``startup_time`` the gain of ``startup_poles``."""

    def __init__(self, poles, prior, first_step: float, startup_poles=STARTUP_POLES,
                 startup_time: float = 0.0) -> None:
        self.poles = tuple(poles)
        self.startup_poles = tuple(startup_poles)
        self.startup_time = startup_time
        self.prior = np.asarray(prior, dtype=float)
        self.time = 0.0
        self.gain = self._gain_at(0.0, first_step)
        self.estimate = self.prior.copy()
        self.innovation = 0.0

    def _gain_at(self, t: float, h: float) -> np.ndarray:
        poles = self.startup_poles if t < self.startup_time - 1e-9 else self.poles
        return current_estimator_gain(poles, h)

    def correct(self, theta: float) -> np.ndarray:
        self.innovation = theta - self.prior[0]
        self.estimate = self.prior + self.gain * self.innovation
        return self.estimate

    def predict(self, tau: float, h: float) -> None:
        ad, bd = discrete(h)
        self.prior = ad @ self.estimate + bd * tau
        self.time += h
        self.gain = self._gain_at(self.time, h)


class SlidingModeObserver:
    """Eq. 30 with the switching gains of eq. 37-38 and the eq. 39 terms."""

    def __init__(self, kbar=PUBLISHED_KBAR, eq39=(10.0, 10.0, 10.0), eta_ob=0.1,
                 e3_bound=0.5, e4_guess=0.5, df3_bound=100.0, df4_bound=100.0,
                 internal_step=5e-6, estimate=(0.1, 0.004, 0.2, 0.5)) -> None:
        self.kbar = tuple(float(v) for v in kbar)
        self.eq39 = tuple(float(v) for v in eq39)
        self.eta_ob, self.e3 = eta_ob, e3_bound
        self.ratios = (e4_guess / e3_bound, df3_bound / e3_bound, df4_bound / e3_bound)
        self.internal_step = internal_step
        self.estimate = np.asarray(estimate, dtype=float)
        self.innovation = 0.0

    def correct(self, theta: float) -> np.ndarray:
        self.innovation = theta - self.estimate[0]
        return self.estimate

    def predict(self, theta: float, tau: float, h: float) -> None:
        n = max(1, math.ceil(h / self.internal_step - 1e-9))
        dt = h / n
        x1, x2, x3, x4 = self.estimate
        k1b, k2b, k3b, k4b = self.kbar
        c2, c3, c4 = self.eq39
        r2, r3, r4 = self.ratios
        for _ in range(n):
            err = x1 - theta                                          # eq. 29
            sign = math.copysign(1.0, err) if err != 0.0 else 0.0
            k1 = self.eta_ob + abs(k1b * err) + self.e3               # eq. 37
            b1, b2 = _ONE_MODE.one_mode_b(x2)
            f3 = g_hat_r1(x2, x3, x4) + b1 * tau
            f4 = g_hat_r2(x2, x3, x4) + b2 * tau
            x3_new = x3 + dt * (f3 - k3b * err - k1 * r3 * sign - c3 * x3)   # eq. 30c, 39b
            x4_new = x4 + dt * (f4 - k4b * err - k1 * r4 * sign - c4 * x4)   # eq. 30d, 39c
            x1 = x1 + dt * (x3_new - k1b * err - k1 * sign)                  # eq. 30a
            x2 = x2 + dt * (x4_new - k2b * err - k1 * r2 * sign - c2 * x2)   # eq. 30b, 39a
            x3, x4 = x3_new, x4_new
        self.estimate = np.array([x1, x2, x3, x4])


# ------------------------------------------------------------------- Kalman kind
def test_bed_model(n_modes: int) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the link linearised at rest, from the independent constants."""
    from .link import Link

    cst = Link(n_modes=n_modes).constants
    n = n_modes + 1
    m0 = np.zeros((n, n))
    m0[0, 0] = cst["J0"]
    m0[0, 1:] = m0[1:, 0] = cst["c"]
    m0[1:, 1:] = cst["Mq"]
    k = np.zeros((n, n))
    k[1:, 1:] = cst["K"]
    m_inv = np.linalg.inv(m0)
    a = np.zeros((2 * n, 2 * n))
    a[:n, n:] = np.eye(n)
    a[n:, :n] = -m_inv @ k
    b = np.concatenate([np.zeros(n), m_inv[:, 0]])
    return a, b


def kalman_design(n_modes: int, r: float, hub: float, modal: float, h: float):
    """``(Ad, Bd, Qd, M)``: the steady-state current-estimator gain of that noise model."""
    from scipy.integrate import quad_vec
    from scipy.linalg import expm, solve_discrete_are

    a, b = test_bed_model(n_modes)
    size = a.shape[0]
    n = size // 2
    ad, bd, *_ = cont2discrete((a, b[:, None], np.eye(size), np.zeros((size, 1))), h,
                               method="zoh")
    w = np.zeros((size, size))
    w[n, n] = hub
    for i in range(n + 1, size):
        w[i, i] = modal
    qd, _ = quad_vec(lambda s: expm(a * s) @ w @ expm(a * s).T, 0.0, h, epsrel=1e-12)
    c = np.zeros(size)
    c[0] = 1.0
    p = solve_discrete_are(ad.T, c[:, None], qd, np.array([[r]]))
    return ad, bd.ravel(), qd, p @ c / (c @ p @ c + r)


def time_varying_gains(ad, qd, r: float, p0: np.ndarray, count: int) -> list[np.ndarray]:
    """The first ``count`` gains of the time-varying Kalman recursion from ``P0``."""
    c = np.zeros(ad.shape[0])
    c[0] = 1.0
    gains, p = [], p0
    for _ in range(count):
        m = p @ c / (c @ p @ c + r)
        gains.append(m)
        p = ad @ (p - np.outer(m, c @ p)) @ ad.T + qd
    return gains
