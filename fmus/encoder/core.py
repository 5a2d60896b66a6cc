"""The hub-angle sensor as a sampled measurement: quantisation, bias, noise, delay.

At each communication point ``t_k`` (sample ``k``: 0 at the start time, one more
per step) the sensor *acquires*

    ``a_k = Q(theta_k) + bias + noise_std * z(seed, k)``

where ``Q`` rounds to the nearest count of an encoder with ``N`` counts per
revolution, ``Q(theta) = q floor(theta / q + 1/2)`` with ``q = 2 pi / N``
(mid-tread: ``Q(theta) - theta`` lies in ``(-q/2, q/2]``, uniform over a moving
link, variance ``q^2/12``; the angle at rest, 0, reads 0); ``N = 0`` means no
quantisation. The noise
``z(seed, k)`` is the standard normal of :mod:`.noise`: a function of the seed
and the sample index only. The bias and the noise are added to the count's
angle (an offset and electrical noise of the read-out, not of the disc).

It *delivers* ``a_k`` at ``t_k`` (``delay_steps = 0``) or one step later
(``delay_steps = 1``: the output at ``t_k`` is ``a_(k-1)``, and ``a_0`` at the
start, as if the sensor had read the resting link before it). So the delayed
sensor's output is the undelayed one's shifted by one sample.
"""

from __future__ import annotations

import math

from .noise import standard_normal, stream_key

__all__ = ["EncoderCore", "resolution"]


def resolution(counts_per_revolution: int) -> float:
    """Angle of one count [rad], ``2 pi / N`` (0 for ``N = 0``: no quantisation)."""
    return 2.0 * math.pi / counts_per_revolution if counts_per_revolution else 0.0


class EncoderCore:
    """A quantising, noisy, possibly delayed angle sensor, sample by sample.

    Parameters
    ----------
    counts_per_revolution : int
        ``N >= 1`` counts per revolution, or 0 for no quantisation.
    noise_std : float
        Standard deviation of the additive Gaussian noise [rad], >= 0.
    seed : int
        The noise stream (same seed, same noise, bit for bit).
    bias : float
        Constant offset added to every measurement [rad].
    delay_steps : {0, 1}
        Samples between acquisition and delivery.

    Raises
    ------
    ValueError
        Naming the parameter, for a negative ``counts_per_revolution`` or
        ``noise_std``, a ``delay_steps`` other than 0 or 1, or a non-finite value.
    """

    def __init__(self, counts_per_revolution: int = 4096, noise_std: float = 0.0, seed: int = 0,
                 bias: float = 0.0, delay_steps: int = 0) -> None:
        problems = []
        if not (isinstance(counts_per_revolution, int) and counts_per_revolution >= 0):
            problems.append(f"counts_per_revolution = {counts_per_revolution!r}: must be a "
                            "positive number of counts, or 0 for no quantisation")
        if not (math.isfinite(noise_std) and noise_std >= 0.0):
            problems.append(f"noise_std = {noise_std!r}: must be >= 0 (a standard deviation)")
        if not math.isfinite(bias):
            problems.append(f"bias = {bias!r}: must be finite")
        if delay_steps not in (0, 1):
            problems.append(f"delay_steps = {delay_steps!r}: allowed are 0 and 1")
        if problems:
            raise ValueError("; ".join(problems))
        self.counts_per_revolution = int(counts_per_revolution)
        self.step_angle = resolution(self.counts_per_revolution)
        self.noise_std = float(noise_std)
        self.bias = float(bias)
        self.delay_steps = int(delay_steps)
        self._key = stream_key(int(seed))
        #: index of the current sample (0 at the start time)
        self.sample = 0
        self._held: float | None = None  # a_(k-1), delivered now (delay 1)

    def quantise(self, theta: float) -> float:
        """``Q(theta)``: the angle of the nearest count (``theta`` itself without counts)."""
        q = self.step_angle
        if not q:
            return theta
        return math.floor(theta / q + 0.5) * q

    def acquire(self, theta: float, k: int) -> float:
        """``a_k``: the measurement of ``theta`` taken at sample ``k``."""
        value = self.quantise(theta) + self.bias
        if self.noise_std:
            value += self.noise_std * standard_normal(self._key, k)
        return value

    def output(self, theta: float) -> float:
        """The measurement delivered at the current sample, whose true angle is ``theta``."""
        if self._held is not None:
            return self._held
        return self.acquire(theta, self.sample)

    def advance(self, theta: float) -> None:
        """Move to the next sample; ``theta`` is the true angle at the current one."""
        if self.delay_steps:
            self._held = self.acquire(theta, self.sample)
        self.sample += 1
