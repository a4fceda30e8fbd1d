"""Task functions sigma1, sigma2, sigma3 and their analytic Jacobians, eqs. (9)-(19).

Each function is vectorised over a leading robot axis and returns the task value, its
Jacobian with respect to the robot's own configuration ``q = [x, y, theta]`` and, where the
task depends explicitly on time, its partial time derivative at fixed ``q`` (the feedforward
``sigma_dot_d`` of eq. 5). The Jacobians were derived from the task functions, not copied from
the paper; eqs. (10) and (17) contain sign slips (docs/interpretation.md). Every Jacobian is
checked against central finite differences in ``tests/test_jacobians.py``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core.kinematics import wrap_angle
from swarm_agent.core.params import ControllerParams
from swarm_agent.core.shapes import SlotSet

__all__ = ["Task", "heading_fade", "sigma1", "sigma2", "sigma3", "slot_error", "smoothstep", "wrap_half"]

Array = NDArray[np.float64]


class Task(NamedTuple):
    """A task value with its Jacobian and explicit time derivative.

    Attributes
    ----------
    sigma : ndarray of shape (n, k)
        Task value.
    J : ndarray of shape (n, k, 3)
        ``d sigma / d q``.
    sigma_t : ndarray of shape (n, k)
        ``partial sigma / partial t`` at fixed ``q``.
    activation : ndarray of shape (n, k)
        Per-row activation in [0, 1] (1 for tasks that are always on).
    """

    sigma: Array
    J: Array
    sigma_t: Array
    activation: Array


def wrap_half(angle: Array) -> Array:
    """Wrap angles to [-pi/2, pi/2): an axis has no front or back."""
    return (np.asarray(angle, dtype=float) + 0.5 * np.pi) % np.pi - 0.5 * np.pi


def expit(x: Array) -> Array:
    """Logistic function ``1 / (1 + exp(-x))`` (scipy's ``expit``, without importing scipy)."""
    return 1.0 / (1.0 + np.exp(np.minimum(-np.asarray(x, dtype=float), 700.0)))


def smoothstep(x: Array) -> Array:
    """Return ``3x^2 - 2x^3`` of ``x`` clipped to [0, 1]: a C1 ramp from 0 to 1."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def sigma1(q: Array, obstacle: Array, *, params: ControllerParams) -> Task:
    """Collision-avoidance task with the closest robot, eq. (9).

    Parameters
    ----------
    q : ndarray of shape (n, 3)
        Own configurations.
    obstacle : ndarray of shape (n, 2)
        Position of the closest sensed robot; NaN where nothing is sensed.
    params : ControllerParams
        ``collision_distance`` (d_TOL), ``collision_angle`` (a_TOL), the sigmoid gains
        ``k_s1``, ``k_s2`` and ``collision_activation``.

    Returns
    -------
    Task
        ``sigma`` of shape (n, 2) in (0, 1); desired value ``[1, 1]``.

    Notes
    -----
    .. math:: \\sigma_1 = [s(k_{s1}(d - d_{TOL})),\\ s(k_{s2}(|\\alpha| - a_{TOL}))]

    with ``s`` the logistic function, ``d = |p_O - p_R|`` and ``alpha`` the bearing of the
    obstacle relative to the robot's heading, wrapped to [-pi, pi). The paper's
    ``arctan(p_O, p_R) - a_TOL`` is read with ``|alpha|``, so that an obstacle straight ahead
    is the dangerous one on either side. Both rows are activated smoothly by distance: 1 for
    ``d <= d_TOL``, 0 for ``d >= collision_activation``; an inactive task must not block the
    lower priorities (docs/interpretation.md).
    """
    n = q.shape[0]
    delta = obstacle - q[:, :2]
    present = np.all(np.isfinite(delta), axis=1)
    delta = np.where(present[:, None], delta, 1e3)
    d2 = np.maximum(np.einsum("ij,ij->i", delta, delta), 1e-18)
    d = np.sqrt(d2)
    alpha = wrap_angle(np.arctan2(delta[:, 1], delta[:, 0]) - q[:, 2])
    s1 = expit(params.sigmoid_gain_distance * (d - params.collision_distance))
    s2 = expit(params.sigmoid_gain_angle * (np.abs(alpha) - params.collision_angle))
    ds1 = params.sigmoid_gain_distance * s1 * (1.0 - s1)
    ds2 = params.sigmoid_gain_angle * s2 * (1.0 - s2) * np.where(alpha < 0.0, -1.0, 1.0)
    J = np.zeros((n, 2, 3))
    J[:, 0, 0] = -ds1 * delta[:, 0] / d
    J[:, 0, 1] = -ds1 * delta[:, 1] / d
    J[:, 1, 0] = ds2 * delta[:, 1] / d2
    J[:, 1, 1] = -ds2 * delta[:, 0] / d2
    J[:, 1, 2] = -ds2
    span = params.collision_activation - params.collision_distance
    h = smoothstep((params.collision_activation - d) / span) * present
    return Task(
        sigma=np.stack([s1, s2], axis=1),
        J=J,
        sigma_t=np.zeros((n, 2)),
        activation=np.stack([h, h], axis=1),
    )


def _rot_t(rotation: float) -> Array:
    c, s = np.cos(rotation), np.sin(rotation)
    return np.array([[c, s], [-s, c]])


def slot_error(q: Array, slot: SlotSet) -> tuple[Array, Array]:
    """Scaled position error ``A^-1 (p_d - p)`` in the shape frame, eqs. (12)-(14).

    Parameters
    ----------
    q : ndarray of shape (n, 3)
        Configurations.
    slot : SlotSet
        Their slots.

    Returns
    -------
    scaled : ndarray of shape (n, 2)
        ``[(R^T e)_x / C, (R^T e)_y / S]``, m.
    local : ndarray of shape (n, 2)
        ``R^T e``, the unscaled error in the shape frame, m.
    """
    local = (slot.pos - q[:, :2]) @ _rot_t(slot.rotation).T
    return local / slot.scale, local


def _scaled_error_rate(local: Array, slot: SlotSet) -> Array:
    """Partial time derivative of :func:`slot_error`'s ``scaled`` at fixed ``q``."""
    Rt = _rot_t(slot.rotation)
    local_t = slot.vel @ Rt.T + slot.rotation_rate * np.stack([local[:, 1], -local[:, 0]], axis=1)
    return local_t / slot.scale - local * slot.scale_dot / slot.scale**2


def heading_fade(q: Array, slot: SlotSet, *, deadband: float) -> Array:
    """Fade ``w(d) = d^2 / (d^2 + deadband^2)`` of sigma2's heading row near the slot.

    Parameters
    ----------
    q : ndarray of shape (n, 3)
        Configurations.
    slot : SlotSet
        Their slots.
    deadband : float
        ``d_h``, m; 0 disables the fade (``w = 1`` except at ``d = 0``).

    Returns
    -------
    ndarray of shape (n,)
        ``w`` in [0, 1]; 0 at the slot, where the bearing is undefined.
    """
    e = slot.pos - q[:, :2]
    d2 = np.einsum("ij,ij->i", e, e)
    den = d2 + deadband**2
    return np.where(den > 0.0, d2 / np.where(den > 0.0, den, 1.0), 0.0)


def sigma2(q: Array, slot: SlotSet, *, params: ControllerParams) -> Task:
    """Tracking task of the robot's slot, eq. (16).

    Parameters
    ----------
    q : ndarray of shape (n, 3)
        Own configurations.
    slot : SlotSet
        Own slots.
    params : ControllerParams
        ``heading_mode``.

    Returns
    -------
    Task
        ``sigma`` of shape (n, 3); desired value 0.

    Notes
    -----
    .. math:: \\sigma_2 = [A^{-1}(q_d - q)]_{xy} \\oplus \\mathrm{wrap}(\\beta - \\theta)

    ``beta`` is the bearing of the slot from the robot. In ``"axis"`` mode the wrap is to
    [-pi/2, pi/2), so that a slot behind the robot is reached in reverse. The third row of
    the Jacobian is ``[e_y, -e_x, -d^2] / d^2`` with ``e = p_d - p``; eq. (17) has the wrong
    sign on its second entry. The row is singular at ``d = 0``: there it is set to
    ``[0, 0, -1]`` and the heading error to 0. The controller fades this row with
    :func:`heading_fade` before it inverts J2 (docs/interpretation.md).
    """
    n = q.shape[0]
    scaled, local = slot_error(q, slot)
    Rt = _rot_t(slot.rotation)
    e = slot.pos - q[:, :2]
    d2 = np.einsum("ij,ij->i", e, e)
    at_slot = d2 <= 1e-24
    safe = np.where(at_slot, 1.0, d2)
    raw = np.arctan2(e[:, 1], e[:, 0]) - q[:, 2]
    raw = wrap_half(raw) if params.heading_mode == "axis" else wrap_angle(raw)
    raw = np.where(at_slot, 0.0, raw)
    J = np.zeros((n, 3, 3))
    J[:, :2, :2] = -Rt[None, :, :] / slot.scale[:, :, None]
    J[:, 2, 0] = np.where(at_slot, 0.0, e[:, 1] / safe)
    J[:, 2, 1] = np.where(at_slot, 0.0, -e[:, 0] / safe)
    J[:, 2, 2] = -1.0
    sigma_t = np.empty((n, 3))
    sigma_t[:, :2] = _scaled_error_rate(local, slot)
    # The bearing depends on p_d - p: d/dp_d = -d/dp.
    sigma_t[:, 2] = -(J[:, 2, 0] * slot.vel[:, 0] + J[:, 2, 1] * slot.vel[:, 1])
    sigma = np.concatenate([scaled, raw[:, None]], axis=1)
    return Task(sigma=sigma, J=J, sigma_t=sigma_t, activation=np.ones((n, 3)))


def _sync_term(q: Array, slot: SlotSet, axis: bool) -> Array:
    """``A^-1 q_e`` of eq. (14): scaled position error and orientation error."""
    scaled, _ = slot_error(q, slot)
    dth = slot.theta - q[:, 2]
    return np.concatenate([scaled, (wrap_half(dth) if axis else wrap_angle(dth))[:, None]], axis=1)


def sigma3(
    q: Array,
    slot: SlotSet,
    q_prev: Array,
    slot_prev: SlotSet,
    q_next: Array,
    slot_next: SlotSet,
    *,
    prev_valid: NDArray[np.bool_],
    next_valid: NDArray[np.bool_],
    heading_mode: str = "bearing",
) -> Task:
    """Synchronization task with the two ring neighbours, eqs. (15) and (18).

    Parameters
    ----------
    q, slot : ndarray of shape (n, 3), SlotSet
        Own configurations and slots.
    q_prev, slot_prev, q_next, slot_next : ndarray of shape (n, 3), SlotSet
        The neighbours' configurations and slots (robots ``i-1`` and ``i+1``).
    prev_valid, next_valid : ndarray of shape (n,) of bool
        Whether each neighbour's data is fresh. A missing neighbour is replaced by the robot
        itself, so that it adds no synchronization error.
    heading_mode : str
        ``"axis"`` compares orientations modulo pi (a robot may drive backwards), as sigma2.

    Returns
    -------
    Task
        ``sigma`` of shape (n, 3); desired value 0.

    Notes
    -----
    .. math:: \\sigma_3 = \\varepsilon_i - \\varepsilon_{i-1}
              = 2A_i^{-1}q_{i,e} - A_{i+1}^{-1}q_{i+1,e} - A_{i-1}^{-1}q_{i-1,e}

    The Jacobian is eq. (19), ``-2 diag(R^T / [C, S], 1)``, with 2 replaced by the number of
    valid neighbours. The neighbours' terms are treated
    as constant: their explicit time dependence is cancelled by their own motion, so only
    the robot's own term enters the feedforward.
    """
    n = q.shape[0]
    axis = heading_mode == "axis"
    own = _sync_term(q, slot, axis)
    prev = np.where(prev_valid[:, None], _sync_term(q_prev, slot_prev, axis), own)
    nxt = np.where(next_valid[:, None], _sync_term(q_next, slot_next, axis), own)
    sigma = 2.0 * own - prev - nxt
    sigma[:, 2] = wrap_half(sigma[:, 2]) if axis else wrap_angle(sigma[:, 2])
    # With k valid neighbours the own term appears k times net (2 - (2 - k)).
    k = (prev_valid.astype(float) + next_valid.astype(float))
    J = np.zeros((n, 3, 3))
    J[:, :2, :2] = -k[:, None, None] * _rot_t(slot.rotation)[None, :, :] / slot.scale[:, :, None]
    J[:, 2, 2] = -k
    _, local = slot_error(q, slot)
    sigma_t = np.empty((n, 3))
    sigma_t[:, :2] = k[:, None] * _scaled_error_rate(local, slot)
    sigma_t[:, 2] = k * slot.theta_dot
    return Task(sigma=sigma, J=J, sigma_t=sigma_t, activation=np.ones((n, 3)))
