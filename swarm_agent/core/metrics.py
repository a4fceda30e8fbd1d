"""Table 1 figures of a run: wheel extrema, travelled distance, final error."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .scenarios import TABLE1_KEYS

__all__ = ["per_robot_table1", "team_table1"]

Array = NDArray[np.float64]


def per_robot_table1(q: Array, q_d: Array, wheels: Array) -> dict[str, Array]:
    """Per-robot Table 1 quantities.

    Parameters
    ----------
    q : ndarray of shape (T, n, 3)
        Poses over time.
    q_d : ndarray of shape (T, n, 3)
        Slot poses over time.
    wheels : ndarray of shape (T, n, 2)
        Applied wheel speeds, m/s.

    Returns
    -------
    dict of str to ndarray of shape (n,)
        Keys of ``TABLE1_KEYS``, in mm, mm/s and percent. The absolute error is the
        distance to the slot at the last sample; the relative error divides it by the
        travelled distance (the paper's definition).
    """
    steps = np.linalg.norm(np.diff(q[:, :, :2], axis=0), axis=2)
    travelled = steps.sum(axis=0) * 1e3
    abs_err = np.linalg.norm(q[-1, :, :2] - q_d[-1, :, :2], axis=1) * 1e3
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(travelled > 0.0, 100.0 * abs_err / travelled, np.nan)
    values = (
        wheels[:, :, 0].min(axis=0) * 1e3,
        wheels[:, :, 0].max(axis=0) * 1e3,
        wheels[:, :, 1].min(axis=0) * 1e3,
        wheels[:, :, 1].max(axis=0) * 1e3,
        travelled,
        abs_err,
        rel,
    )
    return dict(zip(TABLE1_KEYS, values, strict=True))


def team_table1(per_robot: dict[str, Array], robots: Array | None = None) -> dict[str, float]:
    """Average per-robot figures over the team (or over a subset, e.g. hardware robots).

    Non-finite entries (the relative error of a robot that did not move) are left out; a
    figure with no finite entry is NaN.
    """
    idx = slice(None) if robots is None else np.asarray(robots)
    out = {}
    for k, v in per_robot.items():
        sel = np.asarray(v[idx], dtype=float)
        finite = sel[np.isfinite(sel)]
        out[k] = float(finite.mean()) if finite.size else float("nan")
    return out
