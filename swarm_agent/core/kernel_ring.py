r"""The team's (numpy-only) forms of the ring's slots and errors, and the slot angles' memo.

On numpy columns a call costs its dispatch, not its arithmetic (docs/benchmarks.md, "Where
the 21-robot numpy step goes"), so a small team's step is as fast as its number of numpy
calls. This module holds the forms of :mod:`.kernel_tasks`'s functions that a team runs
instead, each computing every entry with the operations of the generic text, in its order,
so that their results are the same bit for bit (the golden digests check it):

* :func:`ring_errors_team`: :func:`.kernel_tasks.ring_errors` with the robot's and its two
  neighbours' rows stacked, one pass over ``3n`` entries instead of three over ``n``;
* :class:`_RingAngles`: the part of those slots that depends on the slot angles, the
  exponent and the floor alone, kept from one step to the next while its inputs stay the
  same (keyed on their bits);
* :func:`task2_rows`: the rows of :func:`.kernel_tasks.task2` that depend on the scales
  alone, kept with the ring's.

:mod:`.kernel` chooses them where ``xp.batched`` (it calls :func:`ring_errors_team` and binds
:func:`task2_rows` to :data:`.kernel.VECTOR`); the float generator (:mod:`._gen_scalar`)
never reads this module. It imports the generic pieces it shares from :mod:`.kernel_tasks`,
never the other way round (the import contract forbids circles).
"""

from __future__ import annotations

import struct
from typing import Any, NamedTuple

import numpy as np

from .kernel_tasks import slot_rates, wrap_team
from .shapes import ShapeState

__all__ = ["ring_errors_team", "task2_rows"]


def ring_errors_team(*, shape: ShapeState, floor: float, rot: tuple[float, float], axis: bool,
                     q: Any, phi: Any, q_prev: Any, phi_prev: Any, q_next: Any,
                     phi_next: Any) -> tuple[Any, ...]:
    """:func:`.kernel_tasks.ring_errors` for a team: three rows in one pass over ``3n`` entries.

    Only batching (numpy's cost is per call, not per entry); the arithmetic of every entry is
    that of :func:`.kernel_tasks.slot` and :func:`.kernel_tasks.scaled_error`, in their
    order, with the pairs of rows ``(x, y)`` and ``(C, S)`` stacked where both take the same
    operation. The neighbours' errors are returned as ``(3, n)`` arrays, which
    :func:`.kernel_tasks.sync_error` takes as they are.
    """
    n = phi.shape[0]
    N = 3 * n
    ring = _ring_angles(shape, floor, phi, phi_prev, phi_next)
    cr, sr, nsr, theta_d = _turn(ring, rot, shape.rotation)
    # x, y, theta of the robot, its previous and its next neighbour: one call, not three
    Q = np.array([q[0], q_prev[0], q_next[0], q[1], q_prev[1], q_next[1],
                  q[2], q_prev[2], q_next[2]]).reshape(3, N)
    P, vx, vy = _slot_stacked(shape=shape, ring=ring, rot=(cr, sr))
    E = P - Q[:2]  # e = p_d - p
    ex, ey = E[0], E[1]
    L = np.empty((2, N))  # R^T e
    np.add(ex * cr, ey * sr, out=L[0])
    np.add(ex * nsr, ey * cr, out=L[1])
    A = np.empty((3, N))  # A^-1 q_e
    np.divide(L, ring.CSg, out=A[:2])
    wrap_team(theta_d - Q[2], axis, out=A[2])
    o = slice(0, n)
    Cg, Sg, Cgd, Sgd = ring.own
    own_slot = (P[0, o], P[1, o], Cg, Sg, vx[o], vy[o], Cgd, Sgd)
    own = (ex[o], ey[o], L[0, o], L[1, o], A[0, o], A[1, o], A[2, o])
    A3 = A.reshape(3, 3, n)  # component, (own, prev, next), robot
    return own_slot, own, A3[:, 1], A3[:, 2]


class _RingAngles(NamedTuple):
    """The part of a team's ring slots that depends on the slot angles alone (numpy only).

    The slot angles, the exponent ``m`` and the floor are the same from one step to the next
    in most presets (the radii move; S3 and E7 move ``m`` too), so :func:`_ring_angles` keeps
    this part and gives the same arrays back while its inputs (``key``) stay the same, bit
    for bit. What leaves the module is read-only: a step that is handed it cannot change
    what the next step gets.
    """

    key: tuple[Any, ...]
    phi: Any  # (3n,): the robots', their previous and their next neighbours' slot angles
    star: Any  # cos(k phi), or 0.0 without a star
    CS: Any  # (2, 3n): C, S of eq. (11)
    CSg: Any  # (2, 3n): C, S guarded by the floor
    CSd: Any  # rates of C, S: (2, 3n), or slot's zeros 0.0 * cos(phi), (3n,), where m_dot = 0
    own: tuple[Any, ...]  # (Cg, Sg, Cgd, Sgd) of the robots, (n,): the same objects each step
    # one entry each, replaced whole: (bits of the inputs, values)
    turn: list[tuple[bytes, tuple[Any, ...]]]  # :func:`_turn`
    rows: list[tuple[bytes, tuple[Any, ...]]]  # :func:`task2_rows`


#: The last :class:`_RingAngles`, or None: replaced whole (a thread sees one or the other).
_RING: list[_RingAngles | None] = [None]


def _ring_angles(shape: ShapeState, floor: float, phi: Any, phi_prev: Any,
                 phi_next: Any) -> _RingAngles:
    """:class:`_RingAngles` of these slot angles: the last one where its inputs are the same.

    The key holds every input of the part, floats by their bits (``-0.0`` is not ``0.0``),
    the angles by their bytes, dtypes and shape; a change of any of them recomputes it.
    """
    m, md, lobes = shape.m, shape.m_dot, shape.star_lobes
    key = (phi.tobytes(), phi_prev.tobytes(), phi_next.tobytes(), phi.dtype, phi_prev.dtype,
           phi_next.dtype, phi.shape, struct.pack("3d", m, md, floor), lobes)
    last = _RING[0]
    if last is not None and last.key == key:
        return last
    n = phi.shape[0]
    PHI = np.concatenate([phi, phi_prev, phi_next])
    cs = np.empty((2, 3 * n))
    np.cos(PHI, out=cs[0])
    np.sin(PHI, out=cs[1])
    c = cs[0]
    CS = np.copysign(abs(cs) ** m, cs)  # C, S
    star: Any = np.cos(lobes * PHI) if lobes else 0.0
    held = abs(CS) < floor
    CSg = np.where(held, np.where(CS < 0.0, -floor, floor), CS)
    # both rows of the rates' zero are slot's Cd = Sd = 0.0 * c
    CSd = CS * np.log(np.where(cs != 0.0, abs(cs), 1.0)) * md if md != 0.0 else 0.0 * c
    CSgd = np.where(held, 0.0, CSd)
    # frozen: what leaves this module (the robots' scales, views taken below, read-only too);
    # the rest is read by this module's arithmetic only
    CSg.setflags(write=False)
    CSgd.setflags(write=False)
    o = slice(0, n)
    ring = _RingAngles(key, PHI, star, CS, CSg, CSd,
                       (CSg[0, o], CSg[1, o], CSgd[0, o], CSgd[1, o]), [(b"", ())], [(b"", ())])
    _RING[0] = ring
    return ring


def _turn(ring: _RingAngles, rot: tuple[float, float], rotation: float) -> tuple[Any, ...]:
    """``(cos psi, sin psi, -sin psi)`` as 0-d arrays and ``theta_d = phi + psi`` of ``ring``.

    Kept in ``ring`` for the last ``(rot, rotation)``, bit for bit.
    """
    key = struct.pack("3d", *rot, rotation)
    kept, turn = ring.turn[0]  # one read: another thread may replace the entry
    if kept == key:
        return turn
    cr, sr = rot
    # operands of this module's arithmetic only, never handed out: not frozen (0.3 us each)
    turn = (np.array(cr), np.array(sr), np.array(-sr), ring.phi + rotation)
    ring.turn[0] = (key, turn)
    return turn


def _slot_stacked(*, shape: ShapeState, ring: _RingAngles, rot: tuple[Any, Any]) -> tuple[Any, ...]:
    """:func:`.kernel_tasks.slot` (with the rates) on numpy columns: ``(p_d, vx, vy)``.

    ``p_d`` as ``(2, n)``. Only batching: every entry is computed by the operations of
    :func:`.kernel_tasks.slot`, in its order (``C`` from ``cos phi``, ``S`` from ``sin phi``,
    each row as :func:`.kernel_tasks.slot` has it); the part of the angles alone comes from
    ``ring``, the guarded scales too.
    """
    cr, sr = rot
    lobes = shape.star_lobes
    star, CS, CSd = ring.star, ring.CS, ring.CSd
    do = shape.star_offset
    ae = shape.a + do * star
    be = shape.b + do * star
    ab = np.array([ae, be]) if lobes else np.array([[ae], [be]])
    L = CS * ab
    lx, ly = L[0], L[1]
    cx, cy = shape.center
    P = np.empty(CS.shape)
    np.add(cx, lx * cr - ly * sr, out=P[0])
    np.add(cy, lx * sr + ly * cr, out=P[1])
    aed = shape.a_dot + shape.star_offset_dot * star
    bed = shape.b_dot + shape.star_offset_dot * star
    abd = np.array([aed, bed]) if lobes else np.array([[aed], [bed]])
    Ld = CSd * ab + CS * abd
    vx, vy = slot_rates(shape=shape, local=(lx, ly), local_rate=(Ld[0], Ld[1]), rot=rot)
    return P, vx, vy


def task2_rows(Cg: Any, Sg: Any, rot: tuple[float, float], rotation_rate: float,
               deadband: float) -> tuple[Any, ...]:
    """Task 2's rows of the scales alone and its constants, for a team (numpy only).

    ``(a00, a01, a10, a11, m20, m21, det2, Cg * Cg, Sg * Sg)`` as
    :func:`.kernel_tasks.task2` computes them, then ``cos psi``, ``sin psi``, ``-sin psi``,
    the rotation rate and ``deadband**2`` as 0-d arrays. Where ``Cg`` and ``Sg`` are the
    robots' scales of the last :class:`_RingAngles` (the same read-only objects), the values
    of the last ``rot``, ``rotation_rate`` and ``deadband`` (bit for bit) come back
    uncomputed.
    """
    ring = _RING[0]
    memo = ring.rows if ring is not None and ring.own[0] is Cg and ring.own[1] is Sg else None
    key = struct.pack("4d", *rot, rotation_rate, deadband)
    if memo is not None:
        kept, rows = memo[0]  # one read: another thread may replace the entry
        if kept == key:
            return rows
    cr, sr = rot
    r00, r01 = -cr / Cg, -sr / Cg
    r10, r11 = sr / Sg, -cr / Sg
    m20 = np.sqrt(r00 * r00 + r01 * r01)
    m21 = np.sqrt(r10 * r10 + r11 * r11)
    a00, a01, a10, a11 = r00 / m20, r01 / m20, r10 / m21, r11 / m21
    J = (a00, a01, a10, a11, m20, m21, a00 * a11 - a01 * a10)
    for v in J:  # frozen: task 2 hands these to the composition
        v.setflags(write=False)
    # Cg * Cg, Sg * Sg and the 0-d operands stay in task 2: not frozen (0.34 us each)
    rows = (*J, Cg * Cg, Sg * Sg, np.array(cr), np.array(sr), np.array(-sr),
            np.array(rotation_rate), np.array(deadband**2))
    if memo is not None:
        memo[0] = (key, rows)
    return rows
