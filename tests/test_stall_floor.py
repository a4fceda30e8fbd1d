"""docs/sweeps/stall_floor.py, the stall-gated approach floor prototype of issue 28.

The gate's logic on hand-made columns, and its hook into the real kernel on a short S1 run
(numpy, in process); the kernel is restored after each test.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm_agent.core import kernel
from swarm_agent.core.kernel import VECTOR

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "sweeps" / "stall_floor.py"


@pytest.fixture
def sf(monkeypatch: pytest.MonkeyPatch):
    """The script as a module; SWARM_JIT, sys.path and the kernel are restored after."""
    monkeypatch.setenv("SWARM_JIT", "0")
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.setattr(kernel, "kernel_ring", kernel.kernel_ring)
    spec = importlib.util.spec_from_file_location("stall_floor", SCRIPT)
    assert spec is not None
    assert spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.reset()
    return mod


def _floor(sf, dist: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Lambda_2's first entry for robots on the x axis facing +x, slot at +dist, still."""
    lam = np.full(dist.shape, 0.05)
    out = sf.gated_floor(VECTOR, lam2=(lam, lam, lam), error=(dist, 0.0 * dist), floor=0.3,
                         wheels=(v, v), frame=(np.ones_like(dist), 0.0 * dist, 0.2),
                         slot_rate=(0.0, 0.0))
    return out[0]


def test_stateless_gate_floors_only_robots_that_do_not_close(sf) -> None:
    sf.CONF.update(stateless=True)
    dist = np.array([4.0, 4.0, 4.0, 0.3])
    got = _floor(sf, dist, np.array([0.0, -0.2, 0.2, 0.0]))  # still, receding, closing, near
    np.testing.assert_allclose(got, [0.3, 0.3, 0.05, 0.05], rtol=0, atol=1e-12)


def test_dwell_latches_after_the_dwell_and_releases_near_the_slot(sf) -> None:
    sf.CONF.update(stateless=False, dwell=1.0)
    n = round(1.0 / sf.DT)
    dist, still = np.array([4.0, 4.0]), np.array([0.0, 0.2])  # robot 1 closes at 0.2 m/s
    for _ in range(n - 1):
        np.testing.assert_allclose(_floor(sf, dist, still), [0.05, 0.05], atol=1e-12)
    np.testing.assert_allclose(_floor(sf, dist, still), [0.3, 0.05], atol=1e-12)
    # latched: closing fast now, still floored while far
    np.testing.assert_allclose(_floor(sf, dist, np.array([0.5, 0.5])), [0.3, 0.05], atol=1e-12)
    # within FAR: released, and far again it needs a new dwell
    _floor(sf, np.array([0.4, 4.0]), still)
    np.testing.assert_allclose(_floor(sf, dist, still), [0.05, 0.05], atol=1e-12)
    assert sf.STATE["ever"] == {0}


def test_hook_runs_the_gate_inside_the_kernel(sf) -> None:
    sf.CONF.update(stateless=True)
    sf.hook()
    _, s = sf.run(0, 21, False, {}, 1.0, "default", "S1")
    assert sf.STATE["calls"] == round(1.0 / sf.DT) + 1  # one call a step (and the first)
    assert sf.STATE["ever"]  # at rest at t = 0: every far robot is gated (docs/results.md)
    assert s["saturation_events"] == 0
