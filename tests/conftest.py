"""Shared fixtures: a ring-team input builder, a random rule base, routers and teams.

And a guard: no process a test started may outlive the session.
"""

import contextlib
import os
import signal
import time

import numpy as np
import pytest
from prockit import SESSION_MARK, leftover_processes

from swarm_agent.core import ControlInput, FuzzySystem, RuleBase, slot_angles

#: Universes of the random rule base (m, m, rad and m/s).
ERROR_UNIVERSE = (2.0, 2.0, np.pi)
WHEEL_UNIVERSE = 2.2


def _ring_input(q, *, obstacle=None, wheels=None, valid=True):
    """ControlInput of an n-robot ring team: robot i's neighbours are i-1 and i+1 (mod n)."""
    q = np.asarray(q, dtype=float)
    n = q.shape[0]
    phi = slot_angles(n)
    prev, nxt = (np.arange(n) - 1) % n, (np.arange(n) + 1) % n
    ok = np.full(n, bool(valid) and n > 1)
    return ControlInput(
        q=q,
        wheels=np.zeros((n, 2)) if wheels is None else np.asarray(wheels, dtype=float),
        phi=phi,
        q_prev=q[prev],
        phi_prev=phi[prev],
        prev_valid=ok,
        q_next=q[nxt],
        phi_next=phi[nxt],
        next_valid=ok,
        obstacle=np.full((n, 2), np.nan) if obstacle is None else np.asarray(obstacle, float),
    )


@pytest.fixture(scope="session")
def ring_input():
    """Build the ControlInput of a ring team from its poses (see :func:`_ring_input`)."""
    return _ring_input


@pytest.fixture(scope="session")
def random_rulebase():
    """A seeded random rule base, for tests that need ``gains="fuzzy"`` but no identified one."""
    rng = np.random.default_rng(9001)

    def system():
        return FuzzySystem(error_universe=ERROR_UNIVERSE, wheel_universe=WHEEL_UNIVERSE,
                           coefficients=rng.uniform(-1.0, 2.0, size=(128, 3, 6)))

    return RuleBase(lambda2=system(), lambda3=system(), meta={"source": "tests, random"})


# ----------------------------------------------------------------- real-router fixtures


@pytest.fixture
def router():
    """A Zenoh router on a free loopback port, in this process (closed after the test)."""
    from swarm_agent.bus.session import embedded_router

    with embedded_router() as r:
        yield r


@pytest.fixture
def watch(router):
    """Liveliness watch on every token under ``swarm/**`` of ``router``."""
    from swarm_agent.bus.session import LivelinessWatch

    with LivelinessWatch(router.session, "swarm/**") as w:
        yield w


@pytest.fixture
def teams():
    """Teams a test starts; each team's processes are stopped afterwards, pass or fail."""
    made = []
    yield made
    failed = []
    for team in made:  # every team is stopped, even when stopping one of them fails
        try:
            team.group.stop()
        except Exception as exc:  # re-raised below, once all are stopped
            failed.append(exc)
    if failed:
        raise failed[0]


# ----------------------------------------------------------------- no process outlives its test

#: How long the guard lets the last teardowns' processes finish exiting, s.
LEFTOVER_GRACE_S = 10.0


def pytest_configure(config):
    """Mark this session in the environment, which every process it starts inherits."""
    os.environ.setdefault(SESSION_MARK, str(os.getpid()))


@pytest.fixture(scope="session", autouse=True)
def no_process_outlives_the_session():
    """Fail the session if a process a test started is still alive at its end (and kill it).

    Children of pytest and anything carrying this session's mark in its environment count,
    so an orphaned grandchild (a console's team, a run's agents) is found too.
    """
    yield
    me = os.getpid()
    if os.environ.get(SESSION_MARK) != str(me):
        return  # a nested pytest (run by a test): its parent session's guard covers it
    deadline = time.monotonic() + LEFTOVER_GRACE_S
    while (left := leftover_processes(me)) and time.monotonic() < deadline:
        time.sleep(0.2)  # a process the last teardown signalled may still be exiting
    if left:
        for pid, _ in left:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        pytest.fail("processes outlived their tests (killed now): "
                    + "; ".join(f"{pid} {argv[:160]}" for pid, argv in left), pytrace=False)
