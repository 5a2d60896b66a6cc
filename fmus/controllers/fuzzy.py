"""Mamdani fuzzy inference systems of the FSMC (Chalhoub et al. 2006, Figs. 2-3, Tables 1-2).

Both fuzzy systems of the paper have one input with five linguistic terms
(NLarge, NSmall, Zero, PSmall, PLarge), two output terms and five rules, one
per input term. They are Mamdani systems: a rule fires its output set clipped
(``min``) at the grade of its input term, the clipped sets are aggregated with
``max``, and the crisp output is the centroid of the aggregate.

The paper gives the membership functions only as figures, without numbers, so
the breakpoints here are parameters:

- input terms: a *Ruspini partition* defined by five increasing centres
  ``c0 < c1 < c2 < c3 < c4``: NLarge is 1 left of ``c0`` and falls linearly to 0
  at ``c1``; NSmall, Zero, PSmall are triangles ``(c[i-1], c[i], c[i+1])``;
  PLarge rises from 0 at ``c3`` to 1 at ``c4`` and stays 1 beyond. The grades sum
  to one everywhere, so at least one rule always fires.
- output terms: triangles ``(a, b, c)`` with ``a <= b <= c`` and ``a < c``
  (``a == b`` or ``b == c`` gives a right triangle). The two output sets must not
  overlap (``c`` of the lower set ``<=`` ``a`` of the upper one); then the
  centroid of the ``max``-aggregate is exactly the area-weighted mean of the
  centroids of the clipped sets, computed here in closed form (no grid), which
  keeps one evaluation at a few microseconds.

The tests check the closed form against a brute-force centroid on a fine grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = [
    "TERMS",
    "MamdaniFis",
    "input_grades",
    "partition",
    "clipped_triangle_moments",
    "fis_problems",
    "default_eta_fis",
    "default_alpha_fis",
    "ETA_INPUT_CENTRES",
    "ETA_SMALL",
    "ETA_LARGE",
    "ALPHA_INPUT_CENTRES",
    "ALPHA_ZERO",
    "ALPHA_LARGE",
]

#: The five input terms, in order.
TERMS = ("NLarge", "NSmall", "Zero", "PSmall", "PLarge")

#: Default eta-FIS input centres on the normalised error e_n = (theta_d - theta)/theta_d.
#: Fitted (Nelder-Mead on the one-mode closed loop, true states, F3 = 7.5) to the
#: paper's FSMC figures: 4.08 mm, 87.4 N m, settling with the CSMC (2.7 s).
ETA_INPUT_CENTRES = (-0.98, -0.78, 0.018, 0.845, 0.997)
#: Default eta-FIS output "small" (right triangle a, b, c; centroid 1.2).
ETA_SMALL = (0.27, 0.27, 3.06)
#: Default eta-FIS output "large" (right triangle a, b, c; centroid 42).
ETA_LARGE = (40.59, 42.705, 42.705)
#: Default alpha-FIS input centres on s_n = (s0 - s)/s0.
ALPHA_INPUT_CENTRES = (-1.0, -0.5, 0.0, 0.5, 1.0)
#: Default alpha-FIS output "zero" (symmetric triangle, centroid 0).
ALPHA_ZERO = (-2.0, 0.0, 2.0)
#: Default alpha-FIS output "large" (negative: alpha <= 0; centroid -40).
ALPHA_LARGE = (-50.0, -50.0, -20.0)


def partition(x: float, centres: Sequence[float]) -> tuple[int, float, float]:
    """The Ruspini partition on ``centres`` at ``x``, as the two terms that may fire.

    Returns
    -------
    i, lower, upper : int, float, float
        The grades of terms ``i`` and ``i + 1`` (``0 <= i <= 3``); every other
        term's grade is 0. :func:`input_grades` spells out all five.
    """
    c0, c1, c2, c3, c4 = centres
    if x <= c0:
        return 0, 1.0, 0.0
    if x >= c4:
        return 3, 0.0, 1.0
    if x < c1:
        r = (x - c0) / (c1 - c0)
        return 0, 1.0 - r, r
    if x < c2:
        r = (x - c1) / (c2 - c1)
        return 1, 1.0 - r, r
    if x < c3:
        r = (x - c2) / (c3 - c2)
        return 2, 1.0 - r, r
    r = (x - c3) / (c4 - c3)
    return 3, 1.0 - r, r


def input_grades(x: float, centres: Sequence[float]) -> tuple[float, ...]:
    """Grades of the five input terms at ``x`` (Ruspini partition on ``centres``).

    Parameters
    ----------
    x : float
        Crisp input.
    centres : sequence of 5 floats
        Strictly increasing term centres ``c0 .. c4``.

    Returns
    -------
    tuple of 5 floats
        Grades of NLarge, NSmall, Zero, PSmall, PLarge; they sum to 1.
    """
    i, lower, upper = partition(x, centres)
    g = [0.0, 0.0, 0.0, 0.0, 0.0]
    g[i], g[i + 1] = lower, upper
    return tuple(g)


def clipped_triangle_moments(tri: Sequence[float], level: float) -> tuple[float, float]:
    """Area and first moment of the triangle ``(a, b, c)`` clipped at ``level``.

    Parameters
    ----------
    tri : sequence of 3 floats
        ``a <= b <= c`` with ``a < c``; the peak (grade 1) is at ``b``.
    level : float
        Clipping level in ``[0, 1]``.

    Returns
    -------
    area, moment : float
        ``int mu dx`` and ``int x mu dx`` of ``min(level, mu(x))``.
    """
    if level <= 0.0:
        return 0.0, 0.0
    a, b, c = tri
    h = 1.0 if level > 1.0 else level  # min(level, 1.0)
    x1 = a + h * (b - a)
    x2 = c - h * (c - b)
    # Polygon (a, 0) - (x1, h) - (x2, h) - (c, 0): exact integrals of a
    # piecewise-linear function, segment by segment.
    area = 0.5 * h * (x1 - a) + h * (x2 - x1) + 0.5 * h * (c - x2)
    moment = (
        h * (x1 - a) * (a + 2.0 * x1) / 6.0
        + 0.5 * h * (x2 * x2 - x1 * x1)
        + h * (c - x2) * (2.0 * x2 + c) / 6.0
    )
    return area, moment


@dataclass(frozen=True)
class MamdaniFis:
    """One-input Mamdani system: five input terms, two output triangles, five rules.

    Parameters
    ----------
    centres : tuple of 5 floats
        Input term centres (see :func:`input_grades`).
    outputs : tuple of two triangles
        Output sets ``(a, b, c)``, the lower one first, not overlapping.
    rules : tuple of 5 ints
        For each input term (NLarge .. PLarge), the index (0 or 1) of its output set.
    name : str
        Used in error messages (e.g. ``"eta"``).
    """

    centres: tuple[float, float, float, float, float]
    outputs: tuple[tuple[float, float, float], tuple[float, float, float]]
    rules: tuple[int, int, int, int, int]
    name: str = "fis"

    def __post_init__(self) -> None:
        problems = []
        c = self.centres
        if len(c) != 5 or not all(math.isfinite(v) for v in c):
            problems.append(f"{self.name} input centres {c!r}: need 5 finite numbers")
        for label, tri in zip(("lower", "upper"), self.outputs, strict=True):
            if len(tri) != 3 or not all(math.isfinite(v) for v in tri):
                problems.append(f"{self.name} {label} output set {tri!r}: need 3 finite numbers")
        if not problems:
            problems += [f"{self.name} {text}" for _, text in fis_problems(c, self.outputs)]
        if len(self.rules) != 5 or any(r not in (0, 1) for r in self.rules):
            problems.append(f"{self.name} rules {self.rules!r}: need 5 entries, each 0 or 1")
        if problems:
            raise ValueError("; ".join(problems))

    def firing(self, x: float) -> tuple[float, float]:
        """Firing levels of the two output sets at input ``x`` (``max`` over rules)."""
        # Only the two terms of the partition can fire: the max over the others' zeros
        # changes nothing.
        i, lower, upper = partition(x, self.centres)
        levels = [0.0, 0.0]
        out = self.rules[i]
        if lower > levels[out]:
            levels[out] = lower
        out = self.rules[i + 1]
        if upper > levels[out]:
            levels[out] = upper
        return levels[0], levels[1]

    def __call__(self, x: float) -> float:
        """Crisp output: centroid of the aggregated output set at input ``x``."""
        f0, f1 = self.firing(x)
        a0, m0 = clipped_triangle_moments(self.outputs[0], f0)
        a1, m1 = clipped_triangle_moments(self.outputs[1], f1)
        return (m0 + m1) / (a0 + a1)


def fis_problems(centres: Sequence[float],
                 outputs: Sequence[Sequence[float]]) -> list[tuple[int, str]]:
    """Every rule that five finite input centres and two finite output sets break.

    Returns ``(index, text)`` pairs, empty when the definition is valid. ``index``
    points into the flat definition ``(*centres, *outputs[0], *outputs[1])`` at
    the value that breaks the rule (the FSMC FMU names its parameter with it).
    Rules: centres strictly increasing; each set ``a <= b <= c`` and ``a < c``;
    the lower set (``outputs[0]``) ends where, or before, the upper one starts.
    """
    found = []
    for i in range(1, 5):
        if not centres[i] > centres[i - 1]:
            found.append((i, f"input centres {tuple(centres)!r}: must be strictly increasing "
                             f"(c{i} is not above c{i - 1} = {centres[i - 1]!r})"))
    shaped = True
    for k, (label, tri) in enumerate(zip(("lower", "upper"), outputs, strict=True)):
        a, b, c = tri
        bad = 1 if not a <= b else (2 if not (b <= c and a < c) else None)
        if bad is not None:
            shaped = False
            found.append((5 + 3 * k + bad, f"{label} output set {tuple(tri)!r}: need "
                                           "a <= b <= c and a < c"))
    if shaped and outputs[0][2] > outputs[1][0]:
        found.append((7, f"output sets {tuple(outputs[0])!r} and {tuple(outputs[1])!r} "
                         "overlap: the lower set must end where (or before) the upper one "
                         "starts"))
    return found


def default_eta_fis(
    centres: Sequence[float] = ETA_INPUT_CENTRES,
    small: Sequence[float] = ETA_SMALL,
    large: Sequence[float] = ETA_LARGE,
) -> MamdaniFis:
    """The eta-FIS (Table 1): NLarge, Zero, PLarge -> small; NSmall, PSmall -> large.

    Input: the normalised hub-angle error ``e_n = (theta_d - theta) / theta_d``.
    """
    return MamdaniFis(tuple(centres), (tuple(small), tuple(large)), (0, 1, 0, 1, 0), "eta")


def default_alpha_fis(
    centres: Sequence[float] = ALPHA_INPUT_CENTRES,
    zero: Sequence[float] = ALPHA_ZERO,
    large: Sequence[float] = ALPHA_LARGE,
) -> MamdaniFis:
    """The alpha-FIS (Table 2): NLarge, Zero, PLarge -> zero; NSmall, PSmall -> large.

    Input: the normalised sliding variable ``s_n = (s0 - s) / s0``. ``alpha <= 0``
    (eq. 26), so "large" is a large *negative* value: it is the lower output set.
    """
    return MamdaniFis(tuple(centres), (tuple(large), tuple(zero)), (1, 0, 1, 0, 1), "alpha")
