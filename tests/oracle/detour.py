"""Local-minimum escape for collision avoidance: a virtual waypoint beside the obstacle.

Task 1 keeps the closest robot at a distance; task 2 acts in what is left. When the slot
lies *behind* the closest robot, the two disagree head on: the realisable part of task 2
(drive toward the slot) is what task 1 removes, the heading row keeps the robot pointed at
the obstacle, and the robot stops in a local minimum (S1 left 3 of 21 robots so, for good).
Two robots that want each other's place block each other symmetrically.

The escape moves the point that task 2 tracks, never the slot that is reported: while the
straight path to the slot passes within ``clearance`` of the obstacle and the slot is
beyond it, the tracked point slides toward a waypoint ``clearance`` beside the obstacle, on
the side of the slot (on the right when the slot is straight behind, the traffic rule that
breaks the symmetric deadlock: both robots of a head-on pair turn right). The blend is
smooth in the distance to the obstacle, in how far behind it the slot is and in how close
the path passes, so the tracked point moves continuously. The Jacobians of sigma2 stay
exact (only ``p_d`` changes); the feedforward is faded with the blend. docs/interpretation.md.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core.kernel_task1 import DETOUR_BAND, DETOUR_MOVING
from swarm_agent.core.shapes import SlotSet

from .tasks import smoothstep

__all__ = ["detour_slots"]

Array = NDArray[np.float64]


def detour_slots(q: Array, obstacle: Array, slot: SlotSet, *, start: float, near: float,
                 clearance: float, wheels: Array | None = None,
                 moving_side: bool = True) -> tuple[SlotSet, Array]:
    """Return the slots that task 2 should track, and the blend per robot.

    Parameters
    ----------
    q : ndarray of shape (n, 3)
        Own configurations.
    obstacle : ndarray of shape (n, 2)
        Closest sensed robot, NaN where none.
    slot : SlotSet
        True slots.
    start, near : float
        The blend is 0 beyond ``start`` m from the obstacle and full within ``near`` m.
    clearance : float
        Distance of the waypoint from the obstacle, m; also the corridor half-width that
        counts as "the path is blocked".
    wheels : ndarray of shape (n, 2), optional
        Current wheel speeds: within 45 degrees of the line to the obstacle the side is the
        one the robot moves to (``kernel_task1.DETOUR_BAND``); None: standing still.
    moving_side : bool
        ``ControllerParams.detour_moving_side``; False: the slot's side (right when straight
        behind) everywhere, aea3b5d's law.

    Returns
    -------
    tracked : SlotSet
        ``slot`` with ``pos`` moved toward the waypoint and ``vel`` faded, where blocked.
    blend : ndarray of shape (n,)
        0 (track the slot) to 1 (track the waypoint).
    """
    p = q[:, :2]
    to_ob = obstacle - p
    dist = np.linalg.norm(to_ob, axis=1)
    have = np.isfinite(dist) & (dist > 1e-9)
    safe = np.where(have, dist, 1.0)
    u = np.where(have[:, None], to_ob, 0.0) / safe[:, None]
    g = slot.pos - p
    along = np.einsum("ij,ij->i", g, u)  # how far the slot lies along the obstacle's line
    lateral = u[:, 0] * g[:, 1] - u[:, 1] * g[:, 0]  # > 0: slot to the left of that line
    # The segment p -> p_d passes the obstacle at |lateral| / |g| * dist (when along > dist).
    gn = np.maximum(np.linalg.norm(g, axis=1), 1e-9)
    miss = np.abs(lateral) / gn * safe
    behind = smoothstep((along - safe) / 0.3)
    blocked = smoothstep((clearance - miss) / (0.5 * clearance))
    close = smoothstep((start - safe) / max(start - near, 1e-9))
    blend = np.where(have, close * behind * blocked, 0.0)
    # the slot's side where it is clearly off the line; else the side the robot moves to,
    # and the slot's side (right when straight behind) when it stands still
    v = np.zeros(len(p)) if wheels is None else 0.5 * (wheels[:, 0] + wheels[:, 1])
    moving = v * (u[:, 0] * np.sin(q[:, 2]) - u[:, 1] * np.cos(q[:, 2]))
    slot_side = np.where(lateral > 0.05, 1.0, -1.0)
    side = np.where(np.abs(lateral) > DETOUR_BAND * gn, np.where(lateral > 0.0, 1.0, -1.0),
                    np.where(moving > DETOUR_MOVING, 1.0,
                             np.where(moving < -DETOUR_MOVING, -1.0, slot_side)))
    if not moving_side:
        side = slot_side
    normal = side[:, None] * np.stack([-u[:, 1], u[:, 0]], axis=1)
    waypoint = p + clearance * normal
    pos = slot.pos + blend[:, None] * (waypoint - slot.pos)
    vel = slot.vel * (1.0 - blend)[:, None]
    return slot._replace(pos=pos, vel=vel), blend
