"""The plant core: the link model and its zero-order-hold stepper, without FMI.

The Python stepping here is the reference. With a compiled kernel
(:mod:`flexlink.fmus.plant.kernel`) the same step, limit check and signals run in
C, on matrices computed by the same Python code.
"""

from __future__ import annotations

import math

import numpy as np

from ...physics import LinkModel, LinkParameters
from ..step_size import per_step
from .integrator import ZohStepper
from .kernel import PlantKernel, new_buffers

__all__ = ["PlantCore", "OUTPUT_NAMES", "VELOCITY_LIMIT"]

#: Largest rate (rad/s or m/s) accepted before the state is declared diverged.
VELOCITY_LIMIT = 1.0e4

#: Output signals in the order :meth:`PlantCore.outputs` returns them.
OUTPUT_NAMES = (
    "theta", "q1", "q2", "theta_dot", "q1_dot", "q2_dot",
    "tip_deflection", "tip_x", "tip_y",
)


class PlantCore:
    """The flexible link advanced one communication step at a time.

    Parameters
    ----------
    params : LinkParameters
        Physical parameters (``n_modes`` 1 or 2).
    initial_state : array_like
        ``[theta, q1, q2, thetadot, q1dot, q2dot]``; with one mode the q2 entries
        must be zero.
    kernel : PlantKernel, optional
        Step with this compiled kernel (from
        :func:`~flexlink.fmus.plant.kernel.load_kernel`); without it, in Python
        (the reference).
    """

    def __init__(self, params: LinkParameters, initial_state,
                 kernel: PlantKernel | None = None) -> None:
        self.model = LinkModel(params)
        self.stepper = ZohStepper(self.model)
        full = np.asarray(initial_state, dtype=float)
        if full.shape != (6,) or not np.all(np.isfinite(full)):
            raise ValueError(f"initial_state = {initial_state!r}: need 6 finite numbers")
        if self.model.n_modes == 1:
            if full[2] != 0.0 or full[5] != 0.0:
                raise ValueError(
                    "q2_start and q2_dot_start must be 0 with n_modes = 1, "
                    f"got {float(full[2])!r} and {float(full[5])!r}"
                )
            self._state = full[[0, 1, 3, 4]].copy()
        else:
            self._state = full.copy()
        self._kernel = kernel
        if kernel is not None:
            # The state and the signals live in ctypes buffers that the kernel
            # writes (an FMU state copies them with the core).
            self._model = kernel.model(self.model, self.stepper, VELOCITY_LIMIT)
            self._steps: dict = {}
            self._buffer, self._signals = new_buffers()
            self._buffer[: self.model.n_states] = self._state.tolist()
            kernel.signals(self._model, self._buffer, self._signals)

    @property
    def uses_compiled_kernel(self) -> bool:
        """True when the compiled kernel steps this core."""
        return self._kernel is not None

    @property
    def state(self) -> np.ndarray:
        """The state ``[theta, q, thetadot, qdot]`` (a copy with the kernel)."""
        if self._kernel is not None:
            return np.array(self._buffer[: self.model.n_states])
        return self._state

    def step(self, tau: float, h: float) -> None:
        """Advance by ``h`` with ``tau`` held.

        Raises
        ------
        FloatingPointError
            If the new state is not finite or beyond the model's limits; the
            state stays at the last good one.
        """
        if self._kernel is not None:
            self._compiled_step(tau, h)
            return
        with np.errstate(all="ignore"):  # a blow-up is reported below, not warned
            new = self.stepper.step(self._state, tau, h)
        n = self.model.n_coordinates
        # Beyond these the assumed-modes model means nothing (a deflection
        # longer than the beam) and T + U overflows: report, do not go on.
        limit = np.concatenate((np.full(n, np.inf), np.full(n, VELOCITY_LIMIT)))
        limit[1:n] = self.model.params.length
        if not (np.all(np.isfinite(new)) and np.all(np.abs(new) <= limit)):
            self._diverged(tau, h)
        self._state = new

    def _compiled_step(self, tau: float, h: float) -> None:
        step = self._steps.get(h)
        if step is None:
            if len(self._steps) > 64:
                self._steps.clear()
            step = per_step(self._steps, h,
                            lambda s: self._kernel.step_matrices(self.stepper, s))
        if self._kernel.step(self._model, step, tau, self._buffer, self._signals):
            self._diverged(tau, h)

    def _diverged(self, tau: float, h: float) -> None:
        raise FloatingPointError(
            f"the plant state diverged (tau = {tau!r} N m over {h!r} s): "
            f"last finite state {self.full_state()}")

    def full_state(self) -> tuple[float, ...]:
        """``(theta, q1, q2, thetadot, q1dot, q2dot)`` with zeros for absent modes."""
        if self._kernel is not None:
            return tuple(self._signals[:6])
        x = self._state.tolist()
        if self.model.n_modes == 1:
            return (x[0], x[1], 0.0, x[2], x[3], 0.0)
        return tuple(x)

    def outputs(self) -> tuple[float, ...]:
        """The signals of :data:`OUTPUT_NAMES` at the current state."""
        if self._kernel is not None:
            return tuple(self._signals[:9])
        m = self.model
        theta, q1, q2, thetadot, q1dot, q2dot = self.full_state()
        w = m.tip_deflection(self._state[1 : m.n_coordinates])
        length = m.params.length
        c, s = math.cos(theta), math.sin(theta)
        return (theta, q1, q2, thetadot, q1dot, q2dot, w, length * c - w * s, length * s + w * c)

    def energy(self) -> float:
        """Mechanical energy ``T + U`` of the current state [J]."""
        if self._kernel is not None:
            return self._signals[9]  # computed with the step
        return self.model.energy(self._state)
