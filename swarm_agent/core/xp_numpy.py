"""The step's back-end on numpy arrays of shape ``(n,)``: a team (the in-process simulator).

:data:`.kernel.VECTOR`; the same names as :mod:`.xp_float`, on numpy columns.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
from numpy import all, any, copysign, cos, isfinite, log, maximum, minimum, sin, sqrt, where
from numpy import arctan2 as atan2
from numpy import logical_and as both

from .fuzzy import pair_gains

__all__ = ["all", "any", "atan2", "both", "clip", "copysign", "cos", "exp", "finite", "fuzzy", "invalid",
           "isfinite", "log", "maximum", "minimum", "rule_sums", "sin", "sqrt", "where"]


def exp(x: Any) -> Any:
    """``e^x``, the argument capped at 700 (as :func:`.xp_float.exp`)."""
    return np.exp(np.minimum(x, 700.0))


def clip(x: Any, lo: Any, hi: Any) -> Any:
    """``minimum(maximum(x, lo), hi)``."""
    return np.minimum(np.maximum(x, lo), hi)


def finite(values: tuple[Any, ...]) -> Any:
    """Where every value is finite."""
    return np.isfinite(values).all(axis=0)


def invalid(bad: Any, a: Any, b: Any) -> Any:
    """``bad``, or ``a`` or ``b`` not finite."""
    return bad | ~(np.isfinite(a) & np.isfinite(b))


#: Robots per product of :func:`rule_sums` (small products keep OpenBLAS on one thread).
_BLOCK = 256


def rule_sums(m: Any, de: Any, pair: Any, il: Any, ir: Any) -> Any:
    """:func:`.xp_float.rule_sums` of a team: (36, n), each wheel cell's robots in one product.

    Each robot's 64 candidate rules' weights, in the float host's order and association,
    are contracted with its cell's table ``pair[il, ir]``: the robots sorted by cell (a
    stable sort), each cell's robots are one column range, and each system's 18 outputs
    there products of its (32, 18) block with their weights (9 cells at most, in blocks of
    :data:`_BLOCK` robots).
    """
    M, D = np.array(m), np.array(de)  # (12, n), (4, n)
    n = D.shape[1]
    cell = 3 * il + ir
    order = np.argsort(cell, kind="stable")
    M, D = M[:, order], D[:, order]
    w = np.empty((64, n))
    for k, s in enumerate((0, 6)):
        ab = (M[s:s + 2, None] * M[s + 2:s + 4][None]).reshape(4, n)
        abc = (ab[:, None] * M[s + 4:s + 6][None]).reshape(8, n)
        w[32 * k:32 * k + 32] = (abc[:, None] * D[None]).reshape(32, n)
    g = np.empty((36, n))
    start = 0
    for c, count in enumerate(np.bincount(cell, minlength=9).tolist()):
        if count:
            t = pair[c // 3, c % 3]
            t2, t3 = np.ascontiguousarray(t[:32, :18].T), np.ascontiguousarray(t[32:, 18:].T)
            for i in range(start, start + count, _BLOCK):
                cols = slice(i, min(i + _BLOCK, start + count))
                g[:18, cols] = t2 @ w[:32, cols]
                g[18:, cols] = t3 @ w[32:, cols]
            start += count
    out = np.empty((36, n))
    out[:, order] = g
    return out


def fuzzy(rb: Any, e2: Any, e3: Any, vl: Any, vr: Any) -> tuple[Any, Any]:
    """Both TS systems of ``rb`` on columns (before the clip to the gain bounds)."""
    t = rb.tables()
    if t is None:  # systems on two wheel universes: the definition
        return rb.evaluate(e2, e3, vl, vr)
    return pair_gains(sys.modules[__name__], t, e2, e3, vl, vr)
