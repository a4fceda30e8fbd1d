"""Takagi-Sugeno fuzzy adaptation of the task gains, section 4 of the seed paper.

Five inputs (three task errors and the two wheel speeds), triangular memberships with two
sets {N, P} for each error and four {VN, N, P, VP} for each wheel speed, product t-norm,
2 * 2 * 2 * 4 * 4 = 128 rules, and first-order consequents, one per output gain:

    lambda_k = c_k1 x_1 + ... + c_k5 x_5 + c_k6

The consequents use the inputs clipped to their universes and divided by the universe's
half-width (``x / U``), which keeps the least-squares identification well conditioned; the
coefficients of the raw inputs are ``c / U``. The rule base lives in a data file
(``swarm_agent/core/data/rulebase.json``, written by ``swarm fuzzy identify``); this module
only evaluates it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    Array = NDArray[np.float64]
else:
    Array = Any

__all__ = ["ERROR_SETS", "N_RULES", "WHEEL_SETS", "FuzzySystem", "PairTables", "RuleBase", "memberships",
           "pair_gains"]

ERROR_SETS = ("N", "P")
WHEEL_SETS = ("VN", "N", "P", "VP")
N_RULES = 2 * 2 * 2 * 4 * 4


def _nested_lists(c: Any) -> Any:
    """Coefficients (an ndarray or nested tuples) as nested lists of Python floats."""
    return c.tolist() if hasattr(c, "tolist") else [[list(o) for o in r] for r in c]


def _rules_18(c: Any) -> list[tuple[float, ...]]:
    """The ``(128, 3, 6)`` coefficients as 128 rows of 18 Python floats, checked.

    Raises
    ------
    ValueError
        If ``c`` is not of shape ``(128, 3, 6)`` or holds a non-finite value.
    """
    if hasattr(c, "tolist"):  # an ndarray (numpy need not be loaded to tell)
        if c.shape != (N_RULES, 3, 6):
            raise ValueError(f"coefficients must have shape (128, 3, 6), got {c.shape}")
        c = c.tolist()
    try:
        shaped = len(c) == N_RULES and all(len(r) == 3 and all(len(o) == 6 for o in r) for r in c)
    except TypeError:
        shaped = False
    if not shaped:
        raise ValueError("coefficients must have shape (128, 3, 6)")
    rows = [tuple(float(v) for o in r for v in o) for r in c]
    if not all(math.isfinite(v) for r in rows for v in r):
        raise ValueError("coefficients must be finite")
    return rows


def _linspace(lo: float, hi: float, n: int) -> list[float]:
    """``numpy.linspace(lo, hi, n).tolist()``: ``lo + k * step``, the last exactly ``hi``."""
    step = (hi - lo) / (n - 1)
    return [lo + k * step for k in range(n - 1)] + [hi]


def memberships(x: Array, universe: float, n_sets: int) -> Array:
    """Triangular memberships of a uniform partition of ``[-universe, universe]``.

    Parameters
    ----------
    x : ndarray of shape (n,)
        Input values; clipped to the universe.
    universe : float
        Half-width ``U`` of the universe of discourse.
    n_sets : int
        Number of sets; their peaks are evenly spaced from ``-U`` to ``U``.

    Returns
    -------
    ndarray of shape (n, n_sets)
        Grades in [0, 1]; each row sums to 1.
    """
    import numpy as np

    xc = np.clip(np.nan_to_num(np.asarray(x, dtype=float)), -universe, universe)
    peaks = np.linspace(-universe, universe, n_sets)
    width = peaks[1] - peaks[0]
    return np.maximum(0.0, 1.0 - np.abs(xc[:, None] - peaks[None, :]) / width)


def clip_input(xp: Any, v: Any, u: float) -> Any:
    """An input clipped to its universe ``[-u, u]``, NaN read as 0."""
    return xp.where(v == v, xp.clip(v, -u, u), 0.0)


def error_grades(xp: Any, v: Any, u: float, p0: float, p1: float, wd: float) -> tuple[Any, Any, Any]:
    """An error input on two sets: ``v`` clipped to ``[-u, u]`` (NaN read as 0), its two grades.

    The two peaks are the universe's ends (``p0 = -u``, ``p1 = u``, ``wd = p1 - p0``), so
    ``|v - p| <= wd`` for either peak, also in floating point (rounding is monotone): both
    grades lie in [0, 1] and need no clamp at 0, unlike a wheel input's (:func:`wheel_grades`).
    """
    v = clip_input(xp, v, u)
    return v, 1.0 - abs(v - p0) / wd, 1.0 - abs(v - p1) / wd


def wheel_grades(xp: Any, v: Any, u: float, pw: Any, ww: float) -> tuple[Any, Any, Any, Any]:
    """A wheel input on four sets (peaks ``pw``): clipped ``v``, the interval it is in, its two grades."""
    v = clip_input(xp, v, u)
    i = xp.where(v < pw[1], 0, xp.where(v < pw[2], 1, 2))
    return (v, i, xp.maximum(1.0 - abs(v - pw[i]) / ww, 0.0),
            xp.maximum(1.0 - abs(v - pw[i + 1]) / ww, 0.0))


def pair_gains(xp: Any, t: Any, e2: Any, e3: Any, vl: Any, vr: Any) -> Any:
    r"""Both TS systems from the paired tables ``t`` (:class:`PairTables`): the one evaluator.

    Returns ``(lambda2, lambda3)`` before the clip to the gain bounds, for one robot (floats,
    or compiled) or a team (numpy columns). With triangular sets on a uniform partition at
    most two sets of each input fire, so 32 of each system's 128 rules: the wheel cell
    ``(il, ir)`` picks them, and the back-end's ``xp.rule_sums`` contracts the candidate
    rules' weights with the cell's table (:func:`.xp_float.rule_sums`, one product; a loop
    compiled by :mod:`.jit`; :func:`.xp_numpy.rule_sums`, one product per occupied cell).
    Same values as :meth:`FuzzySystem.evaluate` up to the order of summation.

    Notes
    -----
    .. math:: \lambda_k = \frac{\sum_r w_r (c_{r,k}^T [x / U, 1])}{\sum_r w_r}, \quad
              \sum_r w_r = 1
    """
    pair, pw, wu, ww, U, PK, WD = t
    vl, il, d0, d1 = wheel_grades(xp, vl, wu, pw, ww)
    vr, ir, f0, f1 = wheel_grades(xp, vr, wu, pw, ww)
    de = (d0 * f0, d0 * f1, d1 * f0, d1 * f1)
    v0, m0, m1 = error_grades(xp, e2[0], U[0], PK[0][0], PK[0][1], WD[0])
    v1, m2, m3 = error_grades(xp, e2[1], U[1], PK[1][0], PK[1][1], WD[1])
    v2, m4, m5 = error_grades(xp, e2[2], U[2], PK[2][0], PK[2][1], WD[2])
    v3, m6, m7 = error_grades(xp, e3[0], U[3], PK[3][0], PK[3][1], WD[3])
    v4, m8, m9 = error_grades(xp, e3[1], U[4], PK[4][0], PK[4][1], WD[4])
    v5, m10, m11 = error_grades(xp, e3[2], U[5], PK[5][0], PK[5][1], WD[5])
    o = xp.rule_sums((m0, m1, m2, m3, m4, m5, m6, m7, m8, m9, m10, m11), de, pair, il, ir)
    x0, x1, x2, x3, x4, x5 = v0 / U[0], v1 / U[1], v2 / U[2], v3 / U[3], v4 / U[4], v5 / U[5]
    xl, xr = vl / wu, vr / wu
    return ((o[0] * x0 + o[1] * x1 + o[2] * x2 + o[3] * xl + o[4] * xr + o[5],
             o[6] * x0 + o[7] * x1 + o[8] * x2 + o[9] * xl + o[10] * xr + o[11],
             o[12] * x0 + o[13] * x1 + o[14] * x2 + o[15] * xl + o[16] * xr + o[17]),
            (o[18] * x3 + o[19] * x4 + o[20] * x5 + o[21] * xl + o[22] * xr + o[23],
             o[24] * x3 + o[25] * x4 + o[26] * x5 + o[27] * xl + o[28] * xr + o[29],
             o[30] * x3 + o[31] * x4 + o[32] * x5 + o[33] * xl + o[34] * xr + o[35]))


@dataclass(frozen=True)
class FuzzySystem:
    """One TS system: 5 inputs, 3 outputs, 128 rules.

    Attributes
    ----------
    error_universe : tuple of 3 floats
        Half-widths of the error inputs' universes (m, m, rad).
    wheel_universe : float
        Half-width of the wheel speeds' universe, m/s.
    coefficients : ndarray of shape (128, 3, 6)
        Consequent coefficients of each rule and output, on the normalised inputs.
    """

    error_universe: tuple[float, float, float]
    wheel_universe: float
    coefficients: Array
    # Tables of the fast evaluators, filled in __post_init__ (not compared, not shown).
    _U: list[float] = field(init=False, repr=False, compare=False)
    _peaks: list[list[float]] = field(init=False, repr=False, compare=False)
    _widths: list[float] = field(init=False, repr=False, compare=False)
    _blocks: list[list[tuple[tuple[float, ...], ...]]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Plain Python on purpose: an agent loads its rule base without numpy (an ndarray
        # given stays one, a JSON list becomes nested tuples; both are read the same way).
        flat = _rules_18(self.coefficients)
        if not hasattr(self.coefficients, "tolist"):
            object.__setattr__(self, "coefficients", tuple(
                (r[0:6], r[6:12], r[12:18]) for r in flat))
        if len(self.error_universe) != 3 or min(self.error_universe) <= 0.0 or self.wheel_universe <= 0.0:
            raise ValueError("universes must be positive")
        # Tables of the fast evaluators (not fields: equality and repr ignore them).
        U = [float(u) for u in self.error_universe] + [float(self.wheel_universe)] * 2
        peaks = [_linspace(-u, u, 2 if k < 3 else 4) for k, u in enumerate(U)]
        # blocks[i][j]: the 32 rules that can fire when the wheel inputs lie in the i-th and
        # j-th interval of their partitions, rows in the order (e0, e1, e2, vL, vR).
        blocks = [[tuple(flat[(((a * 2 + b) * 2 + c) * 4 + d) * 4 + e]
                         for a in (0, 1) for b in (0, 1) for c in (0, 1)
                         for d in (i, i + 1) for e in (j, j + 1))
                   for j in range(3)] for i in range(3)]
        object.__setattr__(self, "_U", U)
        object.__setattr__(self, "_peaks", peaks)
        object.__setattr__(self, "_widths", [p[1] - p[0] for p in peaks])
        object.__setattr__(self, "_blocks", blocks)

    def regressors(self, errors: Array, wheels: Array) -> tuple[Array, Array]:
        """Firing strengths and normalised regressors.

        Parameters
        ----------
        errors : ndarray of shape (n, 3)
            Task errors ``sigma_tilde``.
        wheels : ndarray of shape (n, 2)
            Current wheel speeds ``[v_L, v_R]``, m/s.

        Returns
        -------
        w : ndarray of shape (n, 128)
            Rule firing strengths (product t-norm); rows sum to 1.
        x1 : ndarray of shape (n, 6)
            Clipped, normalised inputs and a trailing 1.
        """
        import numpy as np

        U = np.array([*self.error_universe, self.wheel_universe, self.wheel_universe])
        x = np.concatenate([errors, wheels], axis=1)
        xn = np.clip(np.nan_to_num(x), -U, U) / U
        m = [memberships(x[:, k], U[k], 2 if k < 3 else 4) for k in range(5)]
        w = np.einsum("na,nb,nc,nd,ne->nabcde", *m).reshape(x.shape[0], N_RULES)
        return w, np.concatenate([xn, np.ones((x.shape[0], 1))], axis=1)

    def evaluate(self, errors: Array, wheels: Array) -> Array:
        """Infer the three gains, weighted-average TS defuzzification.

        Parameters
        ----------
        errors : ndarray of shape (n, 3)
            Task errors.
        wheels : ndarray of shape (n, 2)
            Current wheel speeds, m/s.

        Returns
        -------
        ndarray of shape (n, 3)
            ``[lambda_x, lambda_y, lambda_theta]`` before clipping to the gain bounds.
        """
        import numpy as np

        w, x1 = self.regressors(errors, wheels)
        return np.einsum("nr,rkj,nj->nk", w, np.asarray(self.coefficients, dtype=float), x1)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready description."""
        return {
            "error_universe": list(self.error_universe),
            "wheel_universe": self.wheel_universe,
            "coefficients": _nested_lists(self.coefficients),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FuzzySystem:
        """Build from :meth:`to_dict`'s output."""
        eu = tuple(float(v) for v in data["error_universe"])
        if len(eu) != 3:
            raise ValueError("error_universe must have 3 entries")
        return cls(
            error_universe=(eu[0], eu[1], eu[2]),
            wheel_universe=float(data["wheel_universe"]),
            coefficients=data["coefficients"],
        )


class PairTables(NamedTuple):
    """Read-only tables of a :class:`RuleBase` whose systems share one wheel universe.

    Attributes
    ----------
    pair : ndarray of shape (3, 3, 64, 36)
        ``pair[i, j]``: the block-diagonal table of both systems' 32 candidate rules for the
        wheel-speed cells ``i`` (v_L) and ``j`` (v_R).
    wheel_peaks : ndarray of shape (4,)
        Peaks of the wheel-speed sets {VN, N, P, VP}.
    wheel_universe, wheel_width : float
        Half-width of the wheel universe and the distance between its peaks.
    error_universes, error_peaks, error_widths : ndarray of shape (6,), (6, 2), (6,)
        Per error input (sigma2's three, then sigma3's): universe, {N, P} peaks, width.
    """

    pair: Array
    wheel_peaks: Array
    wheel_universe: float
    wheel_width: float
    error_universes: Array
    error_peaks: Array
    error_widths: Array


@dataclass(frozen=True)
class RuleBase:
    """The two TS systems: ``lambda2`` (tracking) and ``lambda3`` (synchronization)."""

    lambda2: FuzzySystem
    lambda3: FuzzySystem
    meta: dict[str, Any]
    _tables: PairTables | None = field(default=None, init=False, repr=False, compare=False)
    _float_tables: PairTables | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a, b = self.lambda2, self.lambda3
        tab = None
        if a.wheel_universe == b.wheel_universe:
            # Python floats for one robot (plain Python: no numpy in an agent). pair[i][j]:
            # per system, the columns of its 32 candidate rules for the wheel cell (i, j)
            # (the block-diagonal (64, 36) table of tables()): 18, or 6 where the system's
            # three outputs have the same coefficients (the shipped rule base's), their
            # sums then the same numbers (:func:`.xp_float.rule_sums` repeats them).
            def columns(s: FuzzySystem, i: int, j: int) -> tuple[tuple[float, ...], ...]:
                cols = tuple(zip(*s._blocks[i][j], strict=True))
                return cols[:6] if cols[:6] * 3 == cols else cols

            pair = [[(columns(a, i, j), columns(b, i, j)) for j in range(3)] for i in range(3)]
            tab = PairTables(pair=pair, wheel_peaks=a._peaks[3],  # type: ignore[arg-type]
                             wheel_universe=a._U[3], wheel_width=a._widths[3],
                             error_universes=a._U[:3] + b._U[:3],  # type: ignore[arg-type]
                             error_peaks=a._peaks[:3] + b._peaks[:3],  # type: ignore[arg-type]
                             error_widths=a._widths[:3] + b._widths[:3])  # type: ignore[arg-type]
        object.__setattr__(self, "_float_tables", tab)

    def evaluate(self, e2: Any, e3: Any, vl: Any, vr: Any) -> tuple[Any, Any]:
        """Both systems by the definition (:meth:`FuzzySystem.evaluate`), on columns.

        The evaluation of a rule base whose systems do not share one wheel universe (it
        has no paired tables for :func:`pair_gains`).
        """
        import numpy as np

        w = np.column_stack([vl, vr])
        g2 = self.lambda2.evaluate(np.column_stack(e2), w)
        g3 = self.lambda3.evaluate(np.column_stack(e3), w)
        return (g2[:, 0], g2[:, 1], g2[:, 2]), (g3[:, 0], g3[:, 1], g3[:, 2])

    def tables(self) -> PairTables | None:
        """The paired tables of both systems as read-only arrays, or None.

        None where the two systems do not share one wheel universe (then no pair table
        exists). The compiled back-end (:mod:`.jit`) and the team's columns evaluate the
        rule base from these; they are built (with numpy) at the first call.
        """
        if self._tables is None and self._float_tables is not None:
            object.__setattr__(self, "_tables", self._make_tables())
        return self._tables

    def _make_tables(self) -> PairTables:
        import numpy as np

        a, b = self.lambda2, self.lambda3

        def ro(x: Any) -> Array:
            arr = np.array(x, dtype=float)
            arr.flags.writeable = False
            return arr

        pair = np.zeros((3, 3, 64, 36))
        for i in range(3):
            for j in range(3):
                pair[i, j, :32, :18] = a._blocks[i][j]
                pair[i, j, 32:, 18:] = b._blocks[i][j]
        return PairTables(pair=ro(pair), wheel_peaks=ro(a._peaks[3]),
                          wheel_universe=float(a._U[3]), wheel_width=float(a._widths[3]),
                          error_universes=ro(a._U[:3] + b._U[:3]),
                          error_peaks=ro(a._peaks[:3] + b._peaks[:3]),
                          error_widths=ro(a._widths[:3] + b._widths[:3]))

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready description."""
        return {"meta": self.meta, "lambda2": self.lambda2.to_dict(), "lambda3": self.lambda3.to_dict()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RuleBase:
        """Build from :meth:`to_dict`'s output."""
        return cls(
            lambda2=FuzzySystem.from_dict(data["lambda2"]),
            lambda3=FuzzySystem.from_dict(data["lambda3"]),
            meta=dict(data.get("meta", {})),
        )
