"""The one sanitiser: the batch rule and the float rule agree on every kind of bad input."""

import math

import numpy as np
import pytest
from oracle.reference import sanitize

from swarm_agent.core import ControlInput, ShapeSchedule, shape_state
from swarm_agent.core.sanitize import STOP_SHAPE, sanitize_one, sanitize_team, shape_finite

SHAPE = shape_state(ShapeSchedule(a_i=4, a_f=5, b_i=4, b_f=6, m_i=1, m_f=2, tau=10), 3.0)

BAD = (math.nan, math.inf, -math.inf)


def _batch(rng, n):
    q = rng.uniform(-5, 5, (n, 3))
    inp = ControlInput(q=q, wheels=rng.uniform(-2, 2, (n, 2)), phi=rng.uniform(-3, 3, n),
                       q_prev=rng.uniform(-5, 5, (n, 3)), phi_prev=rng.uniform(-3, 3, n),
                       prev_valid=rng.random(n) < 0.7, q_next=rng.uniform(-5, 5, (n, 3)),
                       phi_next=rng.uniform(-3, 3, n), next_valid=rng.random(n) < 0.7,
                       obstacle=rng.uniform(-5, 5, (n, 2)))
    for field in inp._fields:  # poison about a fifth of the entries of every float field
        a = getattr(inp, field)
        if a.dtype == float:
            mask = rng.random(a.shape) < 0.2
            a[mask] = rng.choice(BAD, size=int(mask.sum()))
    return inp


def test_batch_and_float_rules_agree():
    rng = np.random.default_rng(11)
    shape = shape_state(ShapeSchedule(a_i=4, a_f=5, b_i=4, b_f=6, m_i=1, m_f=2, tau=10), 3.0)
    inp = _batch(rng, 400)
    clean, bad = sanitize(inp)
    kinds = set()
    for i in range(400):
        prev = (inp.q_prev[i], inp.phi_prev[i]) if inp.prev_valid[i] else None
        nxt = (inp.q_next[i], inp.phi_next[i]) if inp.next_valid[i] else None
        ((q, wh, ph, qp, php, pv, qn, phn, nv, ob, present, b), sh) = sanitize_one(
            inp.q[i], inp.wheels[i], inp.phi[i], prev, nxt, inp.obstacle[i], shape)
        assert sh is shape
        assert b == bad[i]
        assert q == tuple(clean.q[i])
        assert ph == clean.phi[i]
        assert wh == tuple(clean.wheels[i])
        assert (pv, nv) == (float(clean.prev_valid[i]), float(clean.next_valid[i]))
        assert qp == tuple(clean.q_prev[i])
        assert php == clean.phi_prev[i]
        assert qn == tuple(clean.q_next[i])
        assert phn == clean.phi_next[i]
        assert present == bool(np.isfinite(clean.obstacle[i]).all())
        if present:
            assert ob == tuple(clean.obstacle[i])
        else:
            assert np.isnan(clean.obstacle[i]).all()
        for v in (*q, *wh, ph, *qp, php, *qn, phn, *ob):
            assert math.isfinite(v)
        kinds.add((b, pv, nv, present))
    assert len(kinds) >= 12  # every combination of the flags was exercised


@pytest.mark.parametrize("field", ["a", "m", "rotation", "center", "m_dot"])
def test_a_non_finite_shape_is_the_stop_shape(field):
    shape = shape_state(ShapeSchedule(a_i=4, a_f=5, b_i=4, b_f=6, m_i=1, m_f=2, tau=10), 3.0)
    value = (math.nan, 0.0) if field == "center" else math.inf
    bad = shape._replace(**{field: value})
    assert shape_finite(shape)
    assert not shape_finite(bad)
    out = sanitize_one((0.0, 0.0, 0.0), (0.0, 0.0), 0.0, None, None, None, bad)
    assert out[-1] is STOP_SHAPE
    assert out[0].bad is True  # flagged bad: the command is a stop
    assert sanitize_one("x", (0.0, 0.0), 0.0, None, None, None, shape)[0].bad is True


@pytest.mark.parametrize("poisoned", [False, True])
def test_team_form_is_the_float_rule(poisoned):
    rng = np.random.default_rng(12)
    inp = _batch(rng, 50)
    if not poisoned:  # every value finite, every neighbour fresh: the fast path
        inp = ControlInput(*(np.nan_to_num(a, posinf=1.0, neginf=-1.0) if a.dtype == float
                             else np.ones_like(a) for a in inp))
    team = sanitize_team(inp)  # the rule on numpy columns
    for i in range(50):  # equals the rule on each robot's floats
        prev = (inp.q_prev[i], inp.phi_prev[i]) if inp.prev_valid[i] else None
        nxt = (inp.q_next[i], inp.phi_next[i]) if inp.next_valid[i] else None
        one, _ = sanitize_one(inp.q[i], inp.wheels[i], inp.phi[i], prev, nxt, inp.obstacle[i],
                              SHAPE)
        for got, ref in zip(team, one, strict=True):
            got = tuple(c[i] for c in got) if isinstance(got, tuple) else got[i]
            assert got == ref
