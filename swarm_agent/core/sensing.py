"""Emulated range sensing: the closest robot each robot would perceive."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["closest_robot", "pairwise_distances"]

Array = NDArray[np.float64]


def pairwise_distances(positions: Array) -> Array:
    """Distances between all pairs of robots, with ``inf`` on the diagonal.

    Parameters
    ----------
    positions : ndarray of shape (n, 2)
        Robot positions, m.

    Returns
    -------
    ndarray of shape (n, n)
        Euclidean distances; NaN positions give ``inf``.
    """
    x, y = positions[:, 0], positions[:, 1]
    dx = x[:, None] - x[None, :]
    dy = y[:, None] - y[None, :]
    d = np.sqrt(dx * dx + dy * dy)  # as einsum("ijk,ijk->ij") summed the two squares
    np.fmin(d, np.inf, out=d)  # NaN -> inf (d is never negative)
    d.reshape(-1)[:: d.shape[0] + 1] = np.inf  # the diagonal
    return d


def closest_robot(
    positions: Array, *, sensor_range: float, distances: Array | None = None
) -> tuple[Array, Array]:
    """Position of each robot's closest neighbour within sensor range.

    Parameters
    ----------
    positions : ndarray of shape (n, 2)
        Robot positions, m.
    sensor_range : float
        Maximum range of the emulated sensor, m.
    distances : ndarray of shape (n, n), optional
        Precomputed :func:`pairwise_distances`.

    Returns
    -------
    obstacle : ndarray of shape (n, 2)
        Closest robot's position, NaN where none is in range.
    index : ndarray of shape (n,) of int
        Its index, -1 where none.
    """
    d = pairwise_distances(positions) if distances is None else distances
    n = positions.shape[0]
    if n < 2:
        return np.full((n, 2), np.nan), np.full(n, -1)
    j = np.argmin(d, axis=1)
    hit = d.min(axis=1) <= sensor_range  # the row's minimum: the distance at j
    obstacle = positions[j]
    if np.count_nonzero(hit) == n:  # every robot sees one: nothing to blank
        return obstacle, j
    return np.where(hit[:, None], obstacle, np.nan), np.where(hit, j, -1)
