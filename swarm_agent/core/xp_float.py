"""The step's back-end on Python floats and :mod:`math`: one robot (the agent).

:mod:`.kernel`'s text calls ``xp.where``, ``xp.maximum`` ... on a back-end; this module is
that back-end for one robot (:data:`.kernel.SCALAR`), :mod:`.xp_numpy` for a team's numpy
columns, and :data:`.jit.COMPILED` the same functions compiled. ``where`` evaluates both of
its arguments on every back-end (they are Python arguments), so the text guards each one.
"""

from __future__ import annotations

import math
import sys
from math import atan2, copysign, cos, isfinite, log, sin, sqrt
from operator import mul
from typing import Any

from .fuzzy import pair_gains

__all__ = ["all", "any", "atan2", "both", "clip", "copysign", "cos", "exp", "finite", "fuzzy", "invalid",
           "isfinite", "log", "maximum", "minimum", "rule_sums", "sin", "sqrt", "where"]


def exp(x: float) -> float:
    """``e^x``, the argument capped at 700 (numpy's inf where math would raise)."""
    return math.exp(x if x < 700.0 else 700.0)


def where(c: Any, a: Any, b: Any) -> Any:
    """``a`` where ``c``, else ``b``."""
    return a if c else b


def maximum(a: Any, b: Any) -> Any:
    """The larger of ``a`` and ``b`` (``b`` where ``a`` is NaN)."""
    return a if a >= b else b


def minimum(a: Any, b: Any) -> Any:
    """The smaller of ``a`` and ``b`` (``b`` where ``a`` is NaN)."""
    return a if a <= b else b


def clip(x: Any, lo: Any, hi: Any) -> Any:
    """``minimum(maximum(x, lo), hi)``."""
    m = x if x >= lo else lo
    return m if m <= hi else hi


def both(a: Any, b: Any) -> Any:
    """``a and b``."""
    return a and b


#: ``any`` and ``all`` of one robot's condition: its truth.
any = all = bool


def finite(values: tuple[float, ...]) -> bool:
    """Whether every value is finite (the first that is not answers)."""
    for v in values:  # noqa: SIM110 - a loop numba compiles too (no generator)
        if not isfinite(v):
            return False
    return True


def invalid(bad: bool, a: float, b: float) -> bool:
    """``bad``, or ``a`` or ``b`` not finite."""
    return bad or not (math.isfinite(a) and math.isfinite(b))


def rule_sums(m: Any, de: Any, pair: Any, il: int, ir: int) -> Any:
    """The 36 sums ``w @ M`` of one robot's 64 candidate rules (both TS systems).

    ``m`` holds the 12 error grades (two per input, sigma2's three inputs then sigma3's),
    ``de`` the four joint wheel grades, ``pair[il][ir]`` the columns of the wheel cell's
    block-diagonal (64, 36) table, per system its 18 on its 32 rules only, or 6 where its
    three outputs share their coefficients (then their sums repeat); the weight of rule
    ``(a, b, c, j)`` of a system is ``m_a m_b m_c de_j``, in that order
    (:func:`.fuzzy.pair_gains`; :mod:`.jit` compiles the same sums as loops).
    """
    w: list[float] = []
    for s in (0, 6):
        for ab in (m[s] * m[s + 2], m[s] * m[s + 3], m[s + 1] * m[s + 2], m[s + 1] * m[s + 3]):
            for c in (m[s + 4], m[s + 5]):
                abc = ab * c
                w += (abc * de[0], abc * de[1], abc * de[2], abc * de[3])
    ca, cb = pair[il][ir]
    wa, wb = w[:32], w[32:]
    sa = [sum(map(mul, wa, c)) for c in ca]
    sb = [sum(map(mul, wb, c)) for c in cb]
    return sa * (18 // len(ca)) + sb * (18 // len(cb))


def fuzzy(rb: Any, e2: Any, e3: Any, vl: Any, vr: Any) -> tuple[Any, Any]:
    """Both TS systems of ``rb`` (before the clip to the gain bounds)."""
    t = rb._float_tables
    if t is None:  # systems on two wheel universes: the definition, on one-row columns
        import numpy as np

        g2, g3 = rb.evaluate(*(tuple(np.array([v]) for v in e) for e in (e2, e3)),
                             np.array([vl]), np.array([vr]))
        return tuple(float(g[0]) for g in g2), tuple(float(g[0]) for g in g3)
    return pair_gains(sys.modules[__name__], t, e2, e3, vl, vr)
