"""Counter-based Gaussian noise: sample ``k`` of stream ``seed`` is a pure function of both.

The encoder's measurement noise must be reproducible bit for bit and must not
depend on how a master drives the FMU: how often it reads the outputs or sets
the inputs within a sample, whether it restores a saved FMU state and steps
again, how long the run is, or which other instances run beside it. A
generator with hidden state advanced per call would tie the noise to the call
sequence; here nothing is advanced. The noise of sample ``k`` (the ``k``-th
communication point: ``k = 0`` at the start time, one more per ``fmi2DoStep``)
is computed from ``(seed, k)`` alone:

* two 64-bit words from SplitMix64 in counter form, ``mix(key + (j + 1) gamma)``
  for ``j = 2k, 2k + 1`` (Steele, Lea and Flood, "Fast splittable pseudorandom
  number generators", OOPSLA 2014: ``mix`` is their finaliser, ``gamma`` the
  golden-ratio increment; the sequence over ``j`` is SplitMix64 itself, which
  passes TestU01's BigCrush);
* two uniforms from their top 53 bits, ``u1`` in ``(0, 1]`` and ``u2`` in ``[0, 1)``;
* the Box-Muller transform ``sqrt(-2 ln u1) cos(2 pi u2)`` (its cosine branch only).

The stream key is ``mix(seed)``, so nearby seeds give unrelated streams. Pure
Python integers and ``math``: about 1 us per sample, no numpy state to copy.
"""

from __future__ import annotations

import math

__all__ = ["stream_key", "standard_normal"]

_MASK = (1 << 64) - 1
_GAMMA = 0x9E3779B97F4A7C15
_TWO_PI = 2.0 * math.pi
_ULP53 = 2.0 ** -53


def _mix(z: int) -> int:
    """SplitMix64's finaliser (a bijection of 64-bit words with full avalanche)."""
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return z ^ (z >> 31)


def stream_key(seed: int) -> int:
    """The key of the noise stream ``seed`` (any integer; taken modulo 2**64)."""
    return _mix(seed & _MASK)


def standard_normal(key: int, k: int) -> float:
    """Sample ``k >= 0`` of the standard normal stream ``key`` (:func:`stream_key`)."""
    j = 2 * k + 1
    a = _mix((key + j * _GAMMA) & _MASK)
    b = _mix((key + (j + 1) * _GAMMA) & _MASK)
    u1 = ((a >> 11) + 1) * _ULP53  # (0, 1]: the logarithm stays finite
    u2 = (b >> 11) * _ULP53
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(_TWO_PI * u2)
