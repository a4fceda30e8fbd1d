"""The one sanitiser of the controller's inputs: no NaN or inf reaches the algebra.

Every host of the control step (the agent's float path, the team's numpy columns, the
compiled team, and the tests' generic oracle) cleans its inputs here, with one rule:

* own pose or slot angle not finite, or a non-finite shape: the robot is flagged ``bad``
  (its command is a stop, flagged invalid) and the algebra runs on a zero pose;
* a wheel speed not finite: 0 (it is only an input of the fuzzy systems);
* a neighbour not fresh or not finite: absent (``valid`` false), replaced by the robot
  itself so that it adds no error to sigma3;
* a closest robot not finite: absent.

:func:`robot_input` is the rule, written once over a back-end ``xp`` like the step itself:
:func:`sanitize_one` runs it on one robot's floats (the agent), :func:`sanitize_team` on a
team's numpy columns, and the compiled team loops (:mod:`.jit`, ``world_sim/jit_world.py``)
run it compiled.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from . import xp_float
from .records import ControlInput, KernelIn
from .shapes import ShapeState

__all__ = ["STOP_SHAPE", "robot_input", "sanitize_one", "sanitize_team", "shape_finite"]

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    Array = NDArray[np.float64]

#: What a non-finite shape is replaced with: every robot stops, flagged invalid.
STOP_SHAPE = ShapeState(t=0.0, a=1.0, b=1.0, m=1.0, star_offset=0.0, star_lobes=0,
                        center=(0.0, 0.0), rotation=0.0, a_dot=0.0, b_dot=0.0, m_dot=0.0,
                        star_offset_dot=0.0, center_dot=(0.0, 0.0), rotation_rate=0.0)
_NAN3 = (math.nan, math.nan, math.nan)


def shape_finite(shape: ShapeState) -> bool:
    """Whether every field of ``shape`` is a finite number."""
    isf = math.isfinite
    try:
        t, a, b, m, so, sl, (cx, cy), rot, ad, bd, md, sod, (cdx, cdy), rr = shape
        return (isf(t) and isf(a) and isf(b) and isf(m) and isf(so) and isf(sl) and isf(cx)
                and isf(cy) and isf(rot) and isf(ad) and isf(bd) and isf(md) and isf(sod)
                and isf(cdx) and isf(cdy) and isf(rr))
    except (TypeError, ValueError):
        return False


def robot_input(xp: Any, *, q: tuple[Any, ...], wheels: tuple[Any, ...], phi: Any,
                q_prev: tuple[Any, ...], phi_prev: Any, prev_fresh: Any, q_next: tuple[Any, ...],
                phi_next: Any, next_fresh: Any, obstacle: tuple[Any, ...], bad: Any) -> KernelIn:
    """The input rule, on floats, numpy columns or compiled (a back-end ``xp`` of :mod:`.kernel`).

    Parameters
    ----------
    q, wheels, phi
        Own pose, wheel speeds and slot angle (NaN where not a number).
    q_prev, phi_prev, q_next, phi_next
        The ring neighbours' poses and slot angles.
    prev_fresh, next_fresh
        Whether each neighbour's data is fresh.
    obstacle
        ``(x, y)`` of the closest sensed robot, NaN where none.
    bad
        The command is a stop whatever the rest says (a non-finite shape).

    Returns
    -------
    KernelIn
        Own pose or slot angle not finite: a zero pose and ``bad``; a wheel speed not
        finite: 0; a neighbour not fresh or not finite: the robot itself, ``valid`` 0.0; an
        obstacle not finite: absent (``present`` false, a zero placeholder).
    """
    finite, both, where = xp.finite, xp.both, xp.where
    x, y, th = q
    ok = finite((x, y, th, phi))
    if not xp.all(ok):  # a robot that does not know where it is: a zero pose, and a stop
        x, y, th, phi = where(ok, x, 0.0), where(ok, y, 0.0), where(ok, th, 0.0), where(ok, phi, 0.0)
        bad = where(ok, bad, True)
    vl, vr = wheels
    pv = both(prev_fresh, finite((q_prev[0], q_prev[1], q_prev[2], phi_prev)))
    nv = both(next_fresh, finite((q_next[0], q_next[1], q_next[2], phi_next)))
    present = finite(obstacle)
    (qp0, qp1, qp2), (qn0, qn1, qn2) = q_prev, q_next
    if not xp.all(both(pv, nv)):  # a missing neighbour: the robot itself
        qp0, qp1, qp2 = where(pv, q_prev, (x, y, th))
        qn0, qn1, qn2 = where(nv, q_next, (x, y, th))
        phi_prev, phi_next = where(pv, phi_prev, phi), where(nv, phi_next, phi)
    return KernelIn(
        q=(x, y, th), wheels=(where(xp.isfinite(vl), vl, 0.0), where(xp.isfinite(vr), vr, 0.0)),
        phi=phi, q_prev=(qp0, qp1, qp2), phi_prev=phi_prev,
        prev_valid=1.0 * pv, q_next=(qn0, qn1, qn2), phi_next=phi_next,
        next_valid=1.0 * nv,  # 1.0 where fresh, else 0.0
        obstacle=(where(present, obstacle[0], 0.0), where(present, obstacle[1], 0.0)),
        present=present, bad=bad)


def _number(v: Any) -> float:
    """``v`` as a float, NaN where it is not a number."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _pair(v: Any) -> tuple[float, float]:
    """``(v[0], v[1])`` as floats, NaN where ``v`` is not a pair of numbers."""
    try:
        return float(v[0]), float(v[1])
    except (TypeError, ValueError, IndexError):
        return math.nan, math.nan


def _pose(v: Any) -> tuple[float, float, float]:
    """``(v[0], v[1], v[2])`` as floats, NaN where ``v`` is not three numbers."""
    try:
        return float(v[0]), float(v[1]), float(v[2])
    except (TypeError, ValueError, IndexError):
        return _NAN3


def sanitize_one(
    q: Any, wheels: Any, phi: Any, prev: tuple[Any, Any] | None, nxt: tuple[Any, Any] | None,
    obstacle: Any, shape: ShapeState,
) -> tuple[KernelIn, ShapeState]:
    """One robot's inputs as Python values, cleaned by :func:`robot_input` on floats.

    Returns
    -------
    inp : KernelIn
        Floats (the valid flags are 1.0 or 0.0).
    shape : ShapeState
        ``shape``, or :data:`STOP_SHAPE` (and ``inp.bad``) where it is not finite.
    """
    bad = not shape_finite(shape)
    qp, php = (_pose(prev[0]), _number(prev[1])) if prev is not None else (_NAN3, math.nan)
    qn, phn = (_pose(nxt[0]), _number(nxt[1])) if nxt is not None else (_NAN3, math.nan)
    ob = _pair(obstacle) if obstacle is not None else (math.nan, math.nan)
    inp = robot_input(xp_float, q=_pose(q), wheels=_pair(wheels), phi=_number(phi),
                      q_prev=qp, phi_prev=php,
                      prev_fresh=prev is not None, q_next=qn, phi_next=phn,
                      next_fresh=nxt is not None, obstacle=ob, bad=bad)
    return inp, STOP_SHAPE if bad else shape


def sanitize_team(inp: ControlInput, *, bad: bool = False) -> KernelIn:
    """A team's inputs, cleaned by :func:`robot_input` on numpy columns of shape ``(n,)``."""
    import numpy as np

    from . import xp_numpy

    def cols(a: Any, k: int) -> tuple[Array, ...]:
        a = np.asarray(a, dtype=float)
        return tuple(a[:, j] for j in range(k))

    n = np.shape(inp.q)[0]
    return robot_input(
        xp_numpy, q=cols(inp.q, 3), wheels=cols(inp.wheels, 2),
        phi=np.asarray(inp.phi, dtype=float), q_prev=cols(inp.q_prev, 3),
        phi_prev=np.asarray(inp.phi_prev, dtype=float),
        prev_fresh=np.asarray(inp.prev_valid, dtype=bool), q_next=cols(inp.q_next, 3),
        phi_next=np.asarray(inp.phi_next, dtype=float),
        next_fresh=np.asarray(inp.next_valid, dtype=bool), obstacle=cols(inp.obstacle, 2),
        bad=np.full(n, bad))

