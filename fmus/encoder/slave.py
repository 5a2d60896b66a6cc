"""The encoder FMU: the measured hub angle from the true one (quantised, noisy, delayed).

It sits between the plant and the observer (``plant.theta -> sensor.theta``,
``sensor.theta_measured -> observer.theta``); :mod:`.core` is the measurement
model. ``theta_measured`` declares the ``theta`` feedthrough whatever
``delay_steps`` is (with a delay it does not use the current input; declaring it
costs nothing on a Gauss-Seidel master and keeps the model description fixed).

Time stamps: ``measured_time`` passes on the ``theta_time`` of the sample it
delivers (the plant's ``sample_time``, one step older with ``delay_steps = 1``), so
the observer sees how late the measurement reaches it on any master.

The noise of sample ``k`` is a function of ``seed`` and ``k`` only (:mod:`.noise`):
the same seed gives the same outputs bit for bit, whatever the master reads or
sets between steps, after ``fmi2Reset``, and after restoring an FMU state.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from ..skeleton import FmuError, ParameterProblem, TableSlave, Variable
from .core import EncoderCore

__all__ = ["FlexlinkEncoder", "VARIABLES", "check_parameters", "MAX_COUNTS"]

#: Largest resolution accepted: 2**30 counts per revolution (6e-9 rad; the finest
#: encoders have about 2**26).
MAX_COUNTS = 2**30
_INT32_MAX = 2**31 - 1

VARIABLES = (
    Variable("theta", "input", 0.0, "True hub angle at the communication point", "rad"),
    Variable("theta_time", "input", -1.0,
             "Time stamp of theta: the time it is for (the plant's sample_time); negative: "
             "none", "s"),
    Variable("theta_measured", "output", 0.0,
             "Measured hub angle: quantised, plus bias and noise, delivered after delay_steps",
             "rad", depends_on=("theta",)),
    Variable("measured_time", "output", -1.0,
             "Time stamp of theta_measured: the time its true angle was taken (theta_time "
             "of the sample it delivers)", "s", depends_on=("theta_time",)),
    Variable("counts_per_revolution", "parameter", 4096,
             "Encoder counts per revolution N (resolution 2 pi / N; 0: no quantisation)",
             type="Integer", min=0, max=MAX_COUNTS),
    Variable("noise_std", "parameter", 0.0,
             "Standard deviation of the additive Gaussian noise (>= 0)", "rad", min=0.0,
             max=1.0),
    Variable("seed", "parameter", 0, "Seed of the noise stream (same seed, same noise)",
             type="Integer", min=0, max=_INT32_MAX),
    # an offset beyond half a turn is another zero of the encoder
    Variable("bias", "parameter", 0.0, "Constant offset added to the measurement", "rad",
             min=-math.pi, max=math.pi),
    Variable("delay_steps", "parameter", 0,
             "Communication steps between acquisition and delivery (0 or 1)", type="Integer",
             min=0, max=1),
)


def check_parameters(values: Mapping[str, Any]) -> list[ParameterProblem]:
    """The encoder's validator: what the ranges say, in the words of a sensor."""
    problems = []
    counts = values.get("counts_per_revolution")
    if isinstance(counts, int) and not isinstance(counts, bool) and counts < 0:
        problems.append(ParameterProblem(
            "counts_per_revolution", counts,
            "must be a positive number of counts per revolution, or 0 for no quantisation"))
    std = values.get("noise_std")
    if isinstance(std, float) and std < 0.0:
        problems.append(ParameterProblem("noise_std", std, "must be >= 0 (a standard deviation)"))
    return problems


class FlexlinkEncoder(TableSlave):
    """Incremental-encoder model of the hub-angle measurement."""

    VARIABLES = VARIABLES
    description = (
        "Hub-angle sensor of the single flexible link: an encoder with N counts per "
        "revolution (or none), additive Gaussian noise reproducible from a seed, a bias and "
        "an optional one-step delay"
    )
    check_parameters = staticmethod(check_parameters)

    def build_core(self) -> None:
        try:
            self.core = EncoderCore(int(self.counts_per_revolution), float(self.noise_std),
                                    int(self.seed), float(self.bias), int(self.delay_steps))
        except ValueError as exc:
            raise FmuError(str(exc)) from None

    def on_inputs_changed(self, names: list[str]) -> None:
        if not math.isfinite(self.theta):
            raise FmuError(f"input theta = {self.theta!r} at t = {self.time:.9g} s: "
                           "must be finite")

    #: ``theta_time`` of the sample a delayed encoder holds.
    _held_time = -1.0

    @property
    def measured_time(self) -> float:
        """The stamp of the measurement delivered: that of the input it was acquired from."""
        core = getattr(self, "core", None)
        return self._held_time if core is not None and core._held is not None \
            else self.theta_time

    def refresh_outputs(self) -> None:
        self.theta_measured = self.core.output(self.theta)

    def step(self, current_time: float, step_size: float) -> None:
        if self.core.delay_steps:
            self._held_time = self.theta_time
        self.core.advance(self.theta)
