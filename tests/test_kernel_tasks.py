"""The team's ring of slots keeps the part of the slot angles alone, exactly (kernel_ring).

On numpy columns, :func:`ring_errors_team` keeps the part of the slots that depends only on the
slot angles, the exponent and the floor (:class:`_RingAngles`) and gives it back while those
inputs stay the same, bit for bit. These tests change every input of that part, one at a
time and back, and check that a step with the kept part is the step computed from nothing,
byte for byte, and that a step cannot change what the next one is handed.
"""

import math

import numpy as np
import pytest
from test_kernel import _random_case

from swarm_agent.core import ControllerParams, RobotParams, control_step
from swarm_agent.core import kernel_ring as kr
from swarm_agent.core import kernel_tasks as kt
from swarm_agent.core.kernel import VECTOR

N = 12
ROBOT = RobotParams()


def _bytes(x):
    """Every array of a nested result, as (dtype, shape, bytes); other leaves as they are."""
    if isinstance(x, tuple):
        return tuple(_bytes(v) for v in x)
    if isinstance(x, np.ndarray):
        return (x.dtype.str, x.shape, x.tobytes())
    return x


def _ring(inp, shape, *, floor=0.05, rot=None, axis=True):
    """:func:`kernel_ring.ring_errors_team` of a :class:`ControlInput` (numpy columns)."""
    rot = rot if rot is not None else (math.cos(shape.rotation), math.sin(shape.rotation))

    def cols(a):
        return (a[:, 0], a[:, 1], a[:, 2])

    return kr.ring_errors_team(shape=shape, floor=floor, rot=rot, axis=axis, q=cols(inp.q),
                               phi=inp.phi, q_prev=cols(inp.q_prev), phi_prev=inp.phi_prev,
                               q_next=cols(inp.q_next), phi_next=inp.phi_next)


def _cold(fn):
    """``fn()`` with nothing kept from an earlier step."""
    kr._RING[0] = None
    return fn()


def _variants():
    """(name, input, shape, floor, rot): the first case, then each changes one input of it."""
    rng = np.random.default_rng(20261218)
    inp, shape = _random_case(rng, N)
    shape = shape._replace(star_lobes=0, m_dot=0.0)
    rot = (math.cos(shape.rotation), math.sin(shape.rotation))
    phi = inp.phi.copy()
    phi[3] = np.nextafter(phi[3], 10.0)  # one slot angle, one ulp
    prev = inp.phi_prev.copy()
    prev[0] += 0.25
    nxt = inp.phi_next.copy()
    nxt[-1] -= 0.25
    return [
        ("first", inp, shape, 0.05, rot),
        ("phi", inp._replace(phi=phi), shape, 0.05, rot),
        ("phi_prev", inp._replace(phi_prev=prev), shape, 0.05, rot),
        ("phi_next", inp._replace(phi_next=nxt), shape, 0.05, rot),
        ("m", inp, shape._replace(m=np.nextafter(shape.m, 0.0)), 0.05, rot),
        ("m_dot", inp, shape._replace(m_dot=0.3), 0.05, rot),
        ("m_dot -0", inp, shape._replace(m_dot=-0.0), 0.05, rot),
        ("floor", inp, shape, 0.3, rot),
        ("star", inp, shape._replace(star_lobes=3, star_offset=0.4, star_offset_dot=0.1), 0.05, rot),
        ("rot", inp, shape, 0.05, (math.cos(0.5), math.sin(0.5))),
        ("rotation", inp, shape._replace(rotation=shape.rotation + 0.5), 0.05, rot),
        ("radii", inp, shape._replace(a=shape.a + 1.0, b_dot=0.2), 0.05, rot),
    ]


@pytest.mark.parametrize("axis", [True, False])
def test_kept_ring_is_the_ring_computed_from_nothing(axis):
    base, *others = _variants()
    for case in others:  # from the first case to one other and back: one input changes
        for name, inp, shape, floor, rot in (base, case, base):
            for _ in range(2):  # the first call may recompute, the second keeps
                warm = _ring(inp, shape, floor=floor, rot=rot, axis=axis)
                cold = _cold(lambda inp=inp, shape=shape, floor=floor, rot=rot:
                             _ring(inp, shape, floor=floor, rot=rot, axis=axis))
                assert _bytes(warm) == _bytes(cold), name


def test_task2_rows_follow_the_rotation_to_the_sign_of_zero():
    _, inp, shape, floor, _ = _variants()[0]
    outs = {}
    for sr in (0.0, -0.0, 0.0):
        rot = (1.0, sr)
        own_slot, own, _, _ = _ring(inp, shape, floor=floor, rot=rot)
        _, _, Cg, Sg, vx, vy, Cgd, Sgd = own_slot

        def t2(Cg=Cg, Sg=Sg, own=own, vx=vx, vy=vy, Cgd=Cgd, Sgd=Sgd, rot=rot):
            return kt.task2(VECTOR, error=own, slot_velocity=(vx, vy), scales=(Cg, Sg, Cgd, Sgd),
                            theta=inp.q[:, 2], rot=rot, rotation_rate=0.0, axis=True,
                            deadband=0.05)

        kept = t2()
        assert _bytes(t2()) == _bytes(kept)
        # other objects with the same values: computed, not kept, and the same bytes
        assert _bytes(t2(Cg=Cg.copy(), Sg=Sg.copy())) == _bytes(kept)
        outs.setdefault(math.copysign(1.0, sr), _bytes(kept))
        assert outs[math.copysign(1.0, sr)] == _bytes(kept)
    assert outs[1.0] != outs[-1.0]  # -sin psi / Cg: the sign of a zero reaches J2


def test_kept_arrays_are_read_only():
    _, inp, shape, floor, rot = _variants()[0]
    own_slot, _, _, _ = _ring(inp, shape, floor=floor, rot=rot)
    for v in own_slot[2:4] + own_slot[6:8]:  # Cg, Sg, Cgd, Sgd: the kept ones
        with pytest.raises(ValueError, match="read-only"):
            v[0] = 1.0
    ring = kr._RING[0]
    assert ring is not None
    assert not ring.CSg.flags.writeable


def test_team_steps_with_a_kept_ring_are_the_steps_computed_from_nothing(random_rulebase):
    params = ControllerParams()
    for name, inp, shape, _, _ in _variants():
        warm = control_step(inp, shape, params=params, robot=ROBOT, rulebase=random_rulebase)
        cold = _cold(lambda inp=inp, shape=shape: control_step(
            inp, shape, params=params, robot=ROBOT, rulebase=random_rulebase))
        assert _bytes((warm[0], tuple(warm[1]))) == _bytes((cold[0], tuple(cold[1]))), name


@pytest.mark.parametrize("axis", [True, False])
def test_team_ring_is_the_generic_ring_on_numpy_columns(axis):
    # ring_errors_team is only a batching of kernel_tasks.ring_errors: the same bytes
    for name, inp, shape, floor, rot in _variants():
        team = _cold(lambda inp=inp, shape=shape, floor=floor, rot=rot:
                     _ring(inp, shape, floor=floor, rot=rot, axis=axis))
        generic = kt.ring_errors(VECTOR, shape=shape, floor=floor, rot=rot, axis=axis,
                                 q=tuple(inp.q.T), phi=inp.phi, q_prev=tuple(inp.q_prev.T),
                                 phi_prev=inp.phi_prev, q_next=tuple(inp.q_next.T),
                                 phi_next=inp.phi_next)
        for t, g in zip(team, generic, strict=True):
            assert _bytes(tuple(np.asarray(v) for v in t)) == _bytes(
                tuple(np.asarray(v) for v in g)), name
