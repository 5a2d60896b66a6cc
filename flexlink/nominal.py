"""The design model of the controllers and the observer (Chalhoub et al. 2006).

Controllers and observer are designed on the one-mode model ``x_r = [theta, q21,
thetadot, q21dot]`` (eq. 8). The torque gains ``b1`` and ``b2`` are taken as fully
known: they are computed here from the physics core (:class:`LinkModel` with one
mode), never retyped from Appendix A. The drift terms are the paper's *nominal*
functions ``ghat_r1`` (eq. 10) and ``ghat_r2`` (eq. 28), deliberately perturbed
versions of the exact ones; they are used as printed (eq. 10's ``-70 x3`` term
included, see model-facts.md).

This module is the one definition of those functions for the FMUs, the reference
runner and the tests.
"""

from __future__ import annotations

from .physics import LinkModel, LinkParameters

__all__ = ["DesignModel", "g_hat_r1", "g_hat_r2"]


def g_hat_r1(theta: float, q: float, theta_dot: float, q_dot: float) -> float:
    """Nominal hub-acceleration drift, eq. 10 [rad/s^2]."""
    return -q * (700.0 * theta_dot * q_dot - 70.0 * theta_dot - 770_000.0) / (300.0 * q * q + 6.0)


def g_hat_r2(theta: float, q: float, theta_dot: float, q_dot: float) -> float:
    """Nominal modal-acceleration drift, eq. 28 [m/s^2]."""
    return -q * (
        650_000.0 * q * q + 60.0 * q * theta_dot**2 - 780.0 * q_dot + 80.0 * theta_dot + 930_000.0
    ) / (300.0 * q * q + 6.0)


class DesignModel:
    """The one-mode design model: exact ``b1``, ``b2`` and the nominal drifts.

    Parameters
    ----------
    params : LinkParameters, optional
        Physical parameters; ``n_modes`` is forced to 1. The paper's by default.

    Notes
    -----
    With one mode ``M(q) = [[J0 + m q^2, c], [c, m]]``, so
    ``b = M(q)^-1 e1 = [m, -c] / (m^2 q^2 + m J0 - c^2)``; the constants come from
    :class:`~flexlink.physics.LinkModel` and the closed form is checked against
    :meth:`~flexlink.physics.LinkModel.input_gain` in the tests.
    """

    def __init__(self, params: LinkParameters | None = None) -> None:
        params = (params or LinkParameters()).replace(n_modes=1)
        self.link = LinkModel(params)
        self._m = float(self.link.modal_mass[0, 0])
        self._c = float(self.link.coupling[0])
        self._d0 = self._m * self.link.hub_inertia - self._c * self._c

    def b1(self, q: float) -> float:
        """Torque gain of the hub acceleration, ``b1(q)`` [rad/(s^2 N m)]."""
        return self._m / (self._m * self._m * q * q + self._d0)

    def b2(self, q: float) -> float:
        """Torque gain of the modal acceleration, ``b2(q)`` [m/(s^2 N m)]."""
        return -self._c / (self._m * self._m * q * q + self._d0)

    g_hat_r1 = staticmethod(g_hat_r1)
    g_hat_r2 = staticmethod(g_hat_r2)
