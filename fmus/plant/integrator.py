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

Measured against the alternatives (``benchmarks/bench_integrators.py``: two-mode
plant, 1 s of :func:`flexlink.profiles.paper_like_torque` at a 1 ms communication
step, largest error against an rtol 1e-11 DOP853 solve; one run):

=================================  ==========  =============  ===========
method                             µs / step   theta [rad]    tip [m]
=================================  ==========  =============  ===========
``solve_ivp`` Radau, rtol 1e-9     27 952      3.5e-13        7.9e-13
``solve_ivp`` LSODA, rtol 1e-9     2 489       1.9e-10        4.3e-10
RK4, 10 substeps                   593         4.2e-7         9.6e-7
ETDRK4, 1 ms internal step         (half)      2.9e-7         6.6e-7
ETDRK4, 0.5 ms internal step       25.9        1.9e-8         4.4e-8
=================================  ==========  =============  ===========

scipy's integrators are accurate but cost milliseconds of Python overhead per
communication step; explicit RK4 needs many substeps for the 1665 rad/s mode.
ETDRK4 is exact for the linear part, so its error comes from the nonlinear
remainder, which on the two-mode plant carries the fast mode (the elastic forces
seen through the q-dependent hub inertia, Coriolis and centrifugal terms); it
converges at order 4-5 in the internal step. Freezing the linear part at the
current ``q^T M q`` (cached per quantised value) removed only a factor 4 of that
error, so it was not kept.

Internal steps are therefore at most :data:`MAX_INTERNAL_STEP` = 0.5 ms: a 1 ms
communication step takes two ETDRK4 steps, and longer steps are split into equal
substeps, so the accuracy does not depend on the step the master chooses.
"""

from __future__ import annotations

import math

import numpy as np

from ...physics import LinkModel
from ..matrix_exponential import expm
from ..step_size import per_step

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
    max_internal_step : float
        Longest ETDRK4 step [s]; longer steps are split into equal substeps.

    Notes
    -----
    :meth:`step` is a pure function of ``(x, tau, h)``: it keeps no state besides
    a cache of matrices per step length, so it can be used for save/restore and
    for several instances alike.
    """

    def __init__(self, model: LinkModel, max_internal_step: float = MAX_INTERNAL_STEP) -> None:
        if not max_internal_step > 0:
            raise ValueError(f"max_internal_step = {max_internal_step!r}: must be > 0")
        self.model = model
        self.max_internal_step = float(max_internal_step)
        n = model.n_coordinates
        self._n = n
        self._a, _ = model.linear_system()
        m0 = model.rest_mass_matrix
        #: ``M(0)^-1``, the inverse of the mass matrix at rest.
        self.rest_mass_inverse = np.linalg.inv(m0)
        self._u = self.rest_mass_inverse[:, 0].copy()
        self._nonlinear = self._build_nonlinear(model)
        self._cache: dict[float, tuple[_StepMatrices, int]] = {}

    def nonlinear_part(self, x: np.ndarray, tau: float) -> np.ndarray:
        """``N(x, tau)``: accelerations minus their linear part at rest.

        With ``M(q) = M0 + s e1 e1^T`` (``s = q^T M_q q``), Sherman-Morrison gives
        ``M(q)^-1 F = M0^-1 F - u s (u . F) / (1 + s u_1)``, ``u = M0^-1 e1``. The
        linear part ``M0^-1 [0, -K q]`` is dropped analytically rather than
        subtracted, so no large terms cancel.
        """
        return self._nonlinear(x.tolist(), tau)

    def _build_nonlinear(self, model: LinkModel):
        # Scalar code on Python floats: for 2 or 3 coordinates it is ~6x faster
        # than the same algebra on tiny numpy arrays (the step's hot path).
        mq = model.modal_mass.tolist()
        cen = (model.modal_mass - model.stiffening).tolist()
        k = np.diag(model.stiffness).tolist()
        mi = self.rest_mass_inverse.tolist()
        u = self._u.tolist()
        array = np.array
        if model.n_modes == 1:
            ((m11,),), ((c11,),), (k1,) = mq, cen, k
            (a00, a01), (a10, a11) = mi
            u0, u1 = u

            def nonlinear(x, tau):
                _, q, w, v = x
                mq0 = m11 * q
                s = q * mq0
                f0 = tau - 2.0 * w * mq0 * v
                g1 = w * w * c11 * q
                corr = s * (u0 * f0 + u1 * (g1 - k1 * q)) / (1.0 + s * u0)
                return array((a00 * f0 + a01 * g1 - u0 * corr, a10 * f0 + a11 * g1 - u1 * corr))

            return nonlinear
        (m11, m12), (m21, m22) = mq
        (c11, c12), (c21, c22) = cen
        k1, k2 = k
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = mi
        u0, u1, u2 = u

        def nonlinear(x, tau):
            _, q1, q2, w, v1, v2 = x
            mq1 = m11 * q1 + m12 * q2
            mq2 = m21 * q1 + m22 * q2
            s = q1 * mq1 + q2 * mq2
            w2 = w * w
            f0 = tau - 2.0 * w * (mq1 * v1 + mq2 * v2)
            g1 = w2 * (c11 * q1 + c12 * q2)
            g2 = w2 * (c21 * q1 + c22 * q2)
            corr = s * (u0 * f0 + u1 * (g1 - k1 * q1) + u2 * (g2 - k2 * q2)) / (1.0 + s * u0)
            return array((
                a00 * f0 + a01 * g1 + a02 * g2 - u0 * corr,
                a10 * f0 + a11 * g1 + a12 * g2 - u1 * corr,
                a20 * f0 + a21 * g1 + a22 * g2 - u2 * corr,
            ))

        return nonlinear

    def matrices(self, h: float) -> tuple[_StepMatrices, int]:
        """The matrix functions of one internal step and the number of substeps for ``h``.

        Computed once per step length (cached), for this stepper and for the
        compiled kernel (:mod:`flexlink.fmus.plant.kernel`) alike.
        """
        cached = self._cache.get(h)
        if cached is None:
            if len(self._cache) > 64:
                self._cache.clear()
            cached = per_step(self._cache, h, self._make_matrices)
        return cached

    def _make_matrices(self, h: float) -> tuple[_StepMatrices, int]:
        substeps = max(1, math.ceil(h / self.max_internal_step - 1e-9))
        return _StepMatrices(self._a, h / substeps, self._n), substeps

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
        mats, substeps = self.matrices(h)
        nl = self._nonlinear
        half_exp, half_phi1 = mats.half_exp, mats.half_phi1
        for _ in range(substeps):
            n_u = nl(x.tolist(), tau)
            ex = half_exp @ x
            a = ex + half_phi1 @ n_u
            n_a = nl(a.tolist(), tau)
            b = ex + half_phi1 @ n_a
            n_b = nl(b.tolist(), tau)
            c = half_exp @ a + half_phi1 @ (2.0 * n_b - n_u)
            n_c = nl(c.tolist(), tau)
            x = mats.full_exp @ x + mats.weights @ np.concatenate((n_u, n_a, n_b, n_c))
        return x
