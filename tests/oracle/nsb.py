"""Null-space-based composition of task velocities in wheel space, eqs. (7)-(8).

A task ``k`` yields the wheel-space velocity ``phi_dot_k = G J_k^+ (sigma_dot_d + Lambda_k
sigma_tilde_k)`` (eq. 7) and the projector ``P_k = G J_k^+ H_k J_k G^-1``, where ``H_k`` is the
diagonal of row activations (all ones for tasks that are always on). ``N_k = I - P_k``
(eq. 8). The pseudo-inverse is taken of the row-normalised Jacobian, which leaves
``J^+ y`` unchanged for full row rank and keeps tiny rows (a far obstacle) well conditioned.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = ["TaskVelocity", "compose", "task_velocity", "wheel_map", "wheel_map_inv"]

Array = NDArray[np.float64]


class TaskVelocity(NamedTuple):
    """Wheel-space velocity of one task and its projector.

    Attributes
    ----------
    phi_dot : ndarray of shape (n, 3)
        ``[v_L, v_R, lateral]`` asked for by the task.
    P : ndarray of shape (n, 3, 3)
        ``G J^+ H J G^-1``; ``N = I - P`` is the task's null-space projector.
    """

    phi_dot: Array
    P: Array


def task_velocity(J: Array, rhs: Array, activation: Array, G: Array, Gi: Array) -> TaskVelocity:
    """Eq. (7) for one task, with smooth row activation.

    Parameters
    ----------
    J : ndarray of shape (n, k, 3)
        Task Jacobian.
    rhs : ndarray of shape (n, k)
        ``sigma_dot_d + Lambda sigma_tilde``.
    activation : ndarray of shape (n, k)
        Row activations in [0, 1].
    G, Gi : ndarray of shape (n, 3, 3)
        ``G(q)`` of eq. (2) and its inverse.

    Returns
    -------
    TaskVelocity
        The task's wheel velocity and projector.
    """
    norms = np.linalg.norm(J, axis=2)
    live = (norms > 1e-300) & (activation > 0.0)
    safe = np.where(live, norms, 1.0)
    Jn = np.where(live[:, :, None], J / safe[:, :, None], 0.0)
    Jp = np.linalg.pinv(Jn)  # (n, 3, k)
    y = np.where(live, activation * rhs / safe, 0.0)
    qdot = np.einsum("nik,nk->ni", Jp, y)
    HJ = activation[:, :, None] * Jn
    P = G @ (Jp @ HJ) @ Gi
    return TaskVelocity(phi_dot=np.einsum("nij,nj->ni", G, qdot), P=P)


def _apply(M: Array, v: Array) -> Array:
    return np.einsum("nij,nj->ni", M, v)


def compose(
    t1: TaskVelocity,
    t2: TaskVelocity,
    t3: TaskVelocity,
    *,
    alpha2: float = 1.0,
) -> tuple[Array, Array]:
    """Combine three prioritised tasks with eq. (8).

    Parameters
    ----------
    t1, t2, t3 : TaskVelocity
        Tasks in decreasing priority.
    alpha2 : float
        Weight of task 2's projector: ``N2 = I - alpha2 * P2``. 1 is the paper.

    Returns
    -------
    phi_dot : ndarray of shape (n, 3)
        ``phi_dot_1 + N1 (phi_dot_2 + N2 phi_dot_3)``.
    contrib : ndarray of shape (n, 3)
        Norm of each task's contribution to the wheel speeds (after projection), m/s.

    Notes
    -----
    .. math:: \\dot\\varphi_d = \\dot\\varphi_1 + N_1(\\dot\\varphi_2 + N_2\\dot\\varphi_3)
    """
    eye = np.eye(3)
    N1 = eye - t1.P
    N2 = eye - alpha2 * t2.P
    c3 = _apply(N1, _apply(N2, t3.phi_dot))
    c2 = _apply(N1, t2.phi_dot)
    c1 = t1.phi_dot
    contrib = np.stack([np.linalg.norm(c[:, :2], axis=1) for c in (c1, c2, c3)], axis=1)
    return c1 + c2 + c3, contrib


def wheel_map(theta: Array, *, half_axle: float) -> Array:
    """Build the matrix G(q) of eq. (2).

    Parameters
    ----------
    theta : ndarray of shape (n,)
        Headings, rad.
    half_axle : float
        ``l``, m.

    Returns
    -------
    ndarray of shape (n, 3, 3)
        ``G`` such that ``G @ q_dot = [v_L, v_R, lateral]``; the lateral entry is zero for
        any motion the robot can make.

    Notes
    -----
    .. math:: G = [[c, s, l], [c, s, -l], [-s, c, 0]]
    """
    c, s = np.cos(theta), np.sin(theta)
    G = np.zeros((*np.shape(theta), 3, 3))
    G[..., 0, 0] = c
    G[..., 0, 1] = s
    G[..., 0, 2] = half_axle
    G[..., 1, 0] = c
    G[..., 1, 1] = s
    G[..., 1, 2] = -half_axle
    G[..., 2, 0] = -s
    G[..., 2, 1] = c
    return G


def wheel_map_inv(theta: Array, *, half_axle: float) -> Array:
    """Closed-form inverse of G(q), eq. (2).

    Parameters
    ----------
    theta : ndarray of shape (n,)
        Headings, rad.
    half_axle : float
        ``l``, m.

    Returns
    -------
    ndarray of shape (n, 3, 3)
        ``G^-1`` with ``q_dot = G^-1 @ [v_L, v_R, lateral]``.
    """
    c, s = np.cos(theta), np.sin(theta)
    Gi = np.zeros((*np.shape(theta), 3, 3))
    Gi[..., 0, 0] = 0.5 * c
    Gi[..., 0, 1] = 0.5 * c
    Gi[..., 0, 2] = -s
    Gi[..., 1, 0] = 0.5 * s
    Gi[..., 1, 1] = 0.5 * s
    Gi[..., 1, 2] = c
    Gi[..., 2, 0] = 0.5 / half_axle
    Gi[..., 2, 1] = -0.5 / half_axle
    return Gi
