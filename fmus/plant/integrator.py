"""One communication step of the link dynamics with the torque held (zero-order hold).

Why an exponential integrator
-----------------------------
The link is mildly stiff: with the hub free, the linearised elastic modes sit at
277 and 1665 rad/s (two modes), so at a 1 ms communication step ``h omega`` reaches
1.67. The nonlinear terms (Coriolis ``2 thetadot q^T M qdot``, centrifugal
``thetadot^2 (M - K_g) q`` and the ``q^T M q`` in the hub inertia) are small next to
the linear elastic forces: at the paper's peak rates they are below 1e-3 of them.

So the state equation is split as ``x' = A x + N(x, tau)``, with ``A`` the model
linearised at rest and ``N`` everything else (torque included), and integrated
with the fourth-order exponential Runge-Kutta method of Cox and Matthews
(ETDRK4). The linear part, which carries the stiffness, is propagated exactly by
``exp(A h)``; the Runge-Kutta part only sees the small, smooth remainder. All
matrix functions (``exp(A h)``, ``exp(A h / 2)`` and the phi-functions, computed
together from one augmented matrix exponential) depend only on ``h`` and are
cached, so a step costs four evaluations of ``N`` and a handful of small
matrix-vector products, with no Newton iteration and no step-size control.

Measured against the alternatives on the two-mode plant with the paper's torque
profile (``benchmarks/bench_plant.py`` and ``tests/fmus/plant/test_integrator.py``):

* a warm-started ``scipy.integrate.solve_ivp`` (``Radau`` or ``LSODA``, rtol 1e-9)
  per 1 ms step costs 1-4 ms of Python overhead per step: 10-40x over budget;
* explicit RK4 needs about 10 substeps per ms to keep the 1665 rad/s mode's phase
  error below 1e-6 m of tip deflection over 5 s (40 right-hand sides per step);
* ETDRK4 is exact for the linear part, so its error comes from the nonlinear
  remainder, which on the two-mode plant carries the 1665 rad/s mode (the elastic
  forces seen through the q-dependent hub inertia, Coriolis and centrifugal
  terms). Over 1 s of the paper-like torque profile
  (:func:`flexlink.profiles.paper_like_torque`) the largest error against an
  rtol 1e-11 solution is, per internal step: 1 ms: 2.9e-7 rad in theta and
  6.6e-7 m in tip deflection; 0.5 ms: 1.9e-8 rad (the method converges at
  order 4-5). With one mode, 1 ms already gives about 1e-9 rad.
* Freezing the linear part at the current ``q^T M q`` (cached per quantised
  value) removed only a factor 4 of that error, so it was not kept.

Internal steps are therefore at most :data:`MAX_INTERNAL_STEP` = 0.5 ms: a 1 ms
communication step takes two ETDRK4 steps, and longer steps are split into equal
substeps, so the accuracy does not depend on the step the master chooses.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from ...physics import LinkModel

__all__ = ["ZohStepper", "MAX_INTERNAL_STEP"]

#: Longest internal step [s]; longer communication steps are split.
MAX_INTERNAL_STEP = 0.5e-3


class _StepMatrices:
    """Matrix functions of ``A h`` for one internal step ``h``."""

    __slots__ = ("half_exp", "half_phi1", "full_exp", "weights")

    def __init__(self, a: np.ndarray, h: float, n_coords: int) -> None:
        n = a.shape[0]
        # exp of [[A h, I, 0, 0], [0, 0, I, 0], [0, 0, 0, I], [0, 0, 0, 0]] holds
        # exp(Ah), phi1(Ah), phi2(Ah), phi3(Ah) in its first block row.
        def phis(scale: float, order: int) -> list[np.ndarray]:
            big = np.zeros(((order + 1) * n, (order + 1) * n))
            big[:n, :n] = a * scale
            for k in range(order):
                big[k * n : (k + 1) * n, (k + 1) * n : (k + 2) * n] = np.eye(n)
            e = expm(big)
            return [e[:n, k * n : (k + 1) * n] for k in range(order + 1)]

        e_half, phi1_half = phis(0.5 * h, 1)
        e_full, phi1, phi2, phi3 = phis(h, 3)
        vel = slice(n_coords, n)
        # N(x) is zero in the position rows: keep only the velocity columns.
        self.half_exp = e_half
        self.half_phi1 = 0.5 * h * phi1_half[:, vel]
        self.full_exp = e_full
        w_u = h * (phi1 - 3.0 * phi2 + 4.0 * phi3)
        w_ab = h * (2.0 * phi2 - 4.0 * phi3)
        w_c = h * (4.0 * phi3 - phi2)
        self.weights = np.hstack((w_u[:, vel], w_ab[:, vel], w_ab[:, vel], w_c[:, vel]))


class ZohStepper:
    """Advance the link state over a step with the torque held constant.

    Parameters
    ----------
    model : LinkModel
        The physics core.

    Notes
    -----
    :meth:`step` is a pure function of ``(x, tau, h)``: it keeps no state besides
    a cache of matrices per step length, so it can be used for save/restore and
    for several instances alike.
    """

    def __init__(self, model: LinkModel) -> None:
        self.model = model
        n = model.n_coordinates
        self._n = n
        self._a, _ = model.linear_system()
        m0 = model.rest_mass_matrix
        self._m0_inv = np.linalg.inv(m0)
        # Sherman-Morrison: M(q) = M0 + (q^T M_q q) e1 e1^T.
        self._u = self._m0_inv[:, 0].copy()
        self._modal_mass = model.modal_mass
        self._centrifugal = model.modal_mass - model.stiffening
        self._stiffness = model.stiffness
        # Linear elastic acceleration: A[n:, 1:n] q.
        self._a_elastic = self._a[n:, 1:n].copy()
        self._cache: dict[float, tuple[_StepMatrices, int]] = {}

    def nonlinear_part(self, x: np.ndarray, tau: float) -> np.ndarray:
        """``N(x, tau)``: accelerations minus their linear part at rest."""
        n = self._n
        q = x[1:n]
        thetadot = x[n]
        qdot = x[n + 1 :]
        mq = self._modal_mass @ q
        s = q @ mq
        forces = np.empty(n)
        forces[0] = tau - 2.0 * thetadot * (mq @ qdot)
        forces[1:] = (thetadot * thetadot) * (self._centrifugal @ q) - self._stiffness @ q
        u = self._u
        acc = self._m0_inv @ forces
        acc -= u * (s * (u @ forces) / (1.0 + s * u[0]))
        acc -= self._a_elastic @ q
        return acc

    def _matrices(self, h: float) -> tuple[_StepMatrices, int]:
        cached = self._cache.get(h)
        if cached is None:
            substeps = max(1, math.ceil(h / MAX_INTERNAL_STEP - 1e-9))
            cached = (_StepMatrices(self._a, h / substeps, self._n), substeps)
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[h] = cached
        return cached

    def step(self, x: np.ndarray, tau: float, h: float) -> np.ndarray:
        """Return the state after ``h`` seconds with torque ``tau`` held.

        Parameters
        ----------
        x : numpy.ndarray
            State at the start of the step.
        tau : float
            Hub torque [N m], constant over the step.
        h : float
            Step length [s], > 0.
        """
        mats, substeps = self._matrices(h)
        nl = self.nonlinear_part
        for _ in range(substeps):
            n_u = nl(x, tau)
            ex = mats.half_exp @ x
            a = ex + mats.half_phi1 @ n_u
            n_a = nl(a, tau)
            b = ex + mats.half_phi1 @ n_a
            n_b = nl(b, tau)
            c = mats.half_exp @ a + mats.half_phi1 @ (2.0 * n_b - n_u)
            n_c = nl(c, tau)
            x = mats.full_exp @ x + mats.weights @ np.concatenate((n_u, n_a, n_b, n_c))
        return x
