r"""Deadlock resolution (beyond the paper): the unrealisable part of eq. (8) made a turn.

Eq. (8) is solved for a holonomic velocity ``q_dot`` in R^3; the robot realises only its
projection onto ``span{(cos theta, sin theta, 0), (0, 0, 1)}`` and the lateral entry of
``phi_dot`` is dropped. Near the closest robot, with both rows of task 1 live, the closed
loop then has equilibria wherever the realisable part vanishes (issue 28): task 1's push
and task 2's pull cancel on the wheels while the dropped lateral part is about 1 m/s
("exact cancellation"), or the realisability cuts (``no_closing``, the barrier) zero the
forward speed toward an obstacle abeam or ahead and nothing turns the robot.

:func:`resolve` changes the command only where task 1 acts (``h > 0``), as a function of
the current inputs alone: the part ``e`` of the composed planar velocity ``u`` that closes
in on the closest robot (unit vector ``n``), which ``no_closing`` and the barrier would take
away, is turned into the obstacle's tangent ``t`` on the side ``u`` already passes (``s =
+-1``; on the right when head on, within ``TIE``: the roundabout rule), and the robot turns
toward the result, ``theta_dot += h K w gamma`` (``K = deadlock_turn``, ``w`` fading the
demand where ``u'`` has no direction). The change enters the wheels as
``(dv + l dtheta, dv - l dtheta)``: where ``h = 0`` the command is the composed one bit for
bit, and the peak stays within ``max(margin, peak before)``. docs/interpretation.md, "Deadlock resolution", gives
each piece and why.

.. math:: u' = u - e\,n + e\,s\,t, \quad
          \dot\theta \mathrel{+}= h K \frac{|u'|^2}{|u'|^2 + u_0^2}\,
          \mathrm{wrap}(\mathrm{atan2}(u' \cdot e_\perp, u' \cdot e_\parallel))

Written over a back-end ``xp`` as :mod:`.kernel_tasks`; called once, from
:func:`.kernel.kernel_ring`, between the composition and the realisability cuts.
"""

from __future__ import annotations

import math
from typing import Any

from .kernel_tasks import HALF_PI, smoothstep

__all__ = ["BRANCH", "COMMIT_TURN", "ESCAPE", "FAR", "NEAR", "SPEED_FLOOR", "TIE", "approach_floor", "resolve"]

#: The gain floor of :func:`approach_floor` ramps in from ``FAR`` to ``2 FAR`` m of error.
FAR = 0.5
#: The deadlock term fades in from ``NEAR`` to ``2 NEAR`` m from the tracked point: a robot
#: on its slot in a packed shape (S3's diamond) is left to task 1 and task 2.
NEAR = 0.1
#: ``u_0`` of the fade ``|u'|^2 / (|u'|^2 + u_0^2)``, m/s.
SPEED_FLOOR = 0.1
#: In ``axis`` mode, of the forward and the backward branch of ``gamma``, the one that
#: turns as the composed command turns is taken unless it is this much further, rad.
BRANCH = 0.25 * math.pi
#: The largest forward speed the tangent adds, m/s: only the closest robot is sensed, and a
#: robot that escapes it fast may run into the second closest (seen at 1.9 m/s).
ESCAPE = 0.5
#: ``v_L - v_R``, m/s, above which the current wheels decide the branch (``deadlock_commit``).
COMMIT_TURN = 0.05
#: Tangential speed, m/s, below which the composed velocity counts as straight at the
#: obstacle and the fixed sense (right) decides.
TIE = 0.05


def resolve(xp: Any, *, phi_dot: tuple[Any, Any, Any], to_obstacle: tuple[Any, Any],
            dist_safe: Any, h: Any, error: tuple[Any, ...], frame: tuple[Any, Any, float],
            axis: bool, gain: float, margin: float, wheels: tuple[Any, Any] = (0.0, 0.0),
            commit: bool = False) -> tuple[Any, Any, Any]:
    r"""``phi_dot`` with its blocked and dropped parts turned into a turn (module docstring).

    Parameters
    ----------
    phi_dot : tuple
        The composed ``(v_L, v_R, lateral)`` of eq. (8).
    to_obstacle : tuple
        Vector to the closest robot (zero where none), as :func:`.kernel_task1.task1_activation`.
    dist_safe : float or ndarray
        Its length, 1 where it is zero.
    h : float or ndarray
        Task 1's activation in [0, 1].
    error : tuple
        :func:`.kernel_tasks.scaled_error` of the tracked point (its first two entries are
        the world error ``e``): the term fades in from ``NEAR`` to ``2 NEAR`` m.
    frame : tuple
        ``(cos theta, sin theta, l)``.
    axis : bool
        ``heading_mode == "axis"``: ``gamma`` wrapped to [-pi/2, pi/2).
    gain : float
        ``K``, 1/s (``deadlock_turn``).
    margin : float
        The wheel speed the term may reach (``saturation_margin * wheel_max_speed``).

    Returns
    -------
    tuple
        ``(v_L, v_R, lateral)``; the lateral entry is the composed one.
    """
    p0, p1, p2 = phi_dot
    cth, sth, hl = frame
    on = h > 0.0  # task 1 acts (a NaN h does not)
    if not xp.any(on):
        return phi_dot
    # the composed velocity in the world: forward v along the axis, lateral p2 beside it
    v = 0.5 * (p0 + p1)
    ux = cth * v - sth * p2
    uy = sth * v + cth * p2
    un = xp.sqrt(ux * ux + uy * uy)
    us = xp.where(un > 1e-9, un, 1.0)
    dx, dy = ux / us, uy / us  # its direction
    nx, ny = to_obstacle[0] / dist_safe, to_obstacle[1] / dist_safe
    tx, ty = ny, -nx  # the obstacle's tangent, to the right when facing it
    blocked = xp.where(on, h * xp.maximum(dx * nx + dy * ny, 0.0), 0.0)
    side = xp.where(ux * tx + uy * ty > -TIE, 1.0, -1.0)
    wx = dx + blocked * (side * tx - nx)
    wy = dy + blocked * (side * ty - ny)
    fwd = cth * wx + sth * wy
    lat = cth * wy - sth * wx
    g1 = xp.atan2(lat, fwd)  # the angle to drive forward along it, in (-pi, pi]
    if axis:  # or backward: the other branch; of two about as far, the composed turn's
        g2 = g1 - xp.where(g1 > 0.0, math.pi, -math.pi)
        turn = p0 - p1
        if commit:  # the robot's current turn, where it turns: the branch it already took
            now = wheels[0] - wheels[1]
            turn = xp.where(abs(now) > COMMIT_TURN, now, turn)
        agree = g1 * turn >= 0.0  # (no composed turn: the forward branch)
        g1 = xp.where(xp.where(agree, abs(g1) < HALF_PI + BRANCH, abs(g1) < HALF_PI - BRANCH),
                      g1, g2)
    gamma = g1
    ex, ey = error[0], error[1]
    far = smoothstep(xp, (xp.sqrt(ex * ex + ey * ey) - NEAR) / NEAR)
    fade = far * (un * un / (un * un + SPEED_FLOOR * SPEED_FLOOR))
    turn = xp.where(on, h * gain * fade * gamma, 0.0)
    speed = xp.minimum(un, ESCAPE)
    dv = xp.where(on, far * blocked * speed * side * (cth * tx + sth * ty), 0.0)
    dw = hl * turn
    q0 = p0 + (dv + dw)
    q1 = p1 + (dv - dw)
    # never above max(margin, the composed peak): the turn causes no saturation event
    before = xp.maximum(abs(p0), abs(p1))
    after = xp.maximum(abs(q0), abs(q1))
    limit = xp.maximum(before, margin)
    over = after > limit
    scale = xp.where(over, limit / xp.where(over, after, 1.0), 1.0)
    return (xp.where(over, q0 * scale, q0), xp.where(over, q1 * scale, q1), p2)


def approach_floor(xp: Any, *, lam2: tuple[Any, Any, Any], error: tuple[Any, ...],
                   floor: float) -> tuple[Any, Any, Any]:
    r"""``Lambda_2`` held at ``floor`` or above where the tracked point is far (the gain trap).

    The TS system's inputs are the scaled errors ``A^-1 e``; near ``cos phi = 0`` (slots 5
    and 16 of 21) the scale is 13-20, so a robot 2-4 m from such a slot is outside the
    universe (+-30 m) and the rule base answers ``gain_min`` (0.05 1/s) at low wheel speeds:
    the robot creeps at a few cm/s with its heading 75 degrees off (issue 28, seeds 30, 143,
    179). With ``e`` the world error to the tracked point,

    .. math:: \lambda_{2,j} \leftarrow \max(\lambda_{2,j},\; \lambda_f\,
              \mathrm{smoothstep}((|e| - r_f) / r_f)), \quad r_f = 0.5\ \mathrm{m}

    so within 0.5 m of the slot (every robot of S2-S4 after its start) the gains are the
    TS system's, bit for bit. The feasibility bound still applies after it.
    """
    ex, ey = error[0], error[1]
    far = smoothstep(xp, (xp.sqrt(ex * ex + ey * ey) - FAR) / FAR)
    low = floor * far
    if not xp.any(low > 0.0):
        return lam2
    return (xp.maximum(lam2[0], low), xp.maximum(lam2[1], low), xp.maximum(lam2[2], low))
