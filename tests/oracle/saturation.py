"""Saturation guard: the last step before any wheel."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["saturate"]

Array = NDArray[np.float64]


def saturate(wheels: Array, *, limit: float) -> tuple[Array, NDArray[np.bool_], NDArray[np.bool_]]:
    """Scale a wheel pair into ``[-limit, limit]``, keeping its curvature.

    Parameters
    ----------
    wheels : ndarray of shape (n, 2)
        Commanded ``[v_L, v_R]``, m/s; may hold NaN or infinity.
    limit : float
        Actuator saturation, m/s.

    Returns
    -------
    out : ndarray of shape (n, 2)
        Safe commands: finite and within the limit. A non-finite pair becomes a stop.
    saturated : ndarray of shape (n,) of bool
        Where the pair was scaled down (a saturation event).
    invalid : ndarray of shape (n,) of bool
        Where the pair was not finite and was replaced by zeros.

    Notes
    -----
    Both wheels are multiplied by ``limit / max(|v_L|, |v_R|)``, so the ratio ``v_L / v_R``
    (the curvature of the path) is kept. A final clip absorbs rounding.
    """
    w = np.asarray(wheels, dtype=float)
    invalid = ~np.all(np.isfinite(w), axis=-1)
    w = np.where(invalid[..., None], 0.0, w)
    peak = np.max(np.abs(w), axis=-1)
    saturated = peak > limit
    scale = np.where(saturated, limit / np.where(saturated, peak, 1.0), 1.0)
    return np.clip(w * scale[..., None], -limit, limit), saturated, invalid
