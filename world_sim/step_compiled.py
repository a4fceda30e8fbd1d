"""The world step of an all-``ideal`` team in one compiled call (numba, optional).

:class:`~world_sim.step.WorldStep` runs sense, control and apply as three calls around the
controller, each a handful of numpy operations on the team. For the paper's 21 robots
those calls cost several times the compiled kernel itself (docs/benchmarks.md). When the
compiled back-end is on (``SWARM_JIT=1``) and one ``ideal`` backend drives the whole team,
:class:`CompiledWorldStep` runs the same stages in one call of
:class:`~world_sim.jit_world.WorldKernel`: the closest-robot sensing (up to
:data:`~world_sim.step.DENSE_MAX` robots; a larger team's k-d tree stays in
:func:`~world_sim.step.sense`), the input rule, the kernel, and the ideal backend's exact
arc. The log, the contacts and the backend's state are the world step's own, so what a
run records is the same to rounding (``tests/test_world_step_compiled.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core import ControllerParams, Diagnostics, RobotParams, RuleBase, ShapeState, jit

from . import jit_world
from .backends.ideal import IdealBackend
from .step import DENSE_MAX, Observation, WorldStep, sense

__all__ = ["CompiledWorldStep"]

Array = NDArray[np.float64]
Index = NDArray[np.intp]
_NO_CODES = np.empty(0, dtype=np.int64)


class CompiledWorldStep:
    """Sense, control and apply of :class:`WorldStep` as one compiled call a step.

    Build it with :meth:`maybe`, which says None where the compiled step does not apply.
    """

    def __init__(self, world: WorldStep, backend: IdealBackend, kernel: jit_world.WorldKernel) -> None:
        self.world, self.backend, self.kernel = world, backend, kernel
        self.dense = kernel.n <= DENSE_MAX

    @classmethod
    def maybe(cls, world: WorldStep, *, phi: Array, prev: Index, nxt: Index, valid: Any,
              params: ControllerParams, robot: RobotParams,
              rulebase: RuleBase | None) -> CompiledWorldStep | None:
        """The compiled step for this team, or None where it does not apply.

        It does not with numba off or absent, a backend other than ``ideal``, one robot, or a
        rule base the compiled kernel cannot take.
        """
        backend = world.team.whole_backend
        if (not isinstance(backend, IdealBackend) or world.team.n < 2
                or not jit.supports(rulebase)
                or not jit.enabled(False)):
            return None
        kernel = jit_world.WorldKernel(phi=phi, prev=prev, nxt=nxt, valid=valid, params=params,
                                 robot=robot, rulebase=rulebase,
                                 sensor_range=world.sensor_range, dt=world.dt)
        return cls(world, backend, kernel)

    def step(self, k: int, shape: ShapeState) -> tuple[Observation, Array, Diagnostics]:
        """Sample ``k``: what the robots saw, their commands and diagnostics; moves them.

        The caller records them (:meth:`WorldStep.record`); the robots have already moved
        over the step (not after the last sample, as :meth:`WorldStep.apply`).

        Up to :data:`~world_sim.step.DENSE_MAX` robots the compiled step senses over all
        of them; above, from a grid of cells (the same answers as the k-d tree of
        :func:`~world_sim.step.sense`, which still senses a team the grid cannot hold).
        The pairs in contact and a smallest distance beyond the sensor's range (which the
        grid does not search) come from :func:`~world_sim.step.sense`, only when needed.
        """
        world, b, kernel = self.world, self.backend, self.kernel
        q, w = b.true_pose(), b.wheels()
        contact, rng = world.contact, world.sensor_range
        advance = k < world.steps
        given = grid = None
        if not self.dense:
            grid = kernel.grid(q)
            if grid is None:
                given = sense(q[:, :2], sensor_range=rng, contact=contact)
        out = kernel.step(q, w, shape, obstacle=None if given is None else given.obstacle,
                          grid=grid, advance=advance, stopped=b.stopped)
        if given is not None:
            sep, codes = given.min_separation, given.contacts
        else:
            sep, codes = out.separation, _NO_CODES
            if sep < contact or (out.far and not sep <= rng):
                # robots touch (their pairs), or the grid stopped at the range: ask the world
                s = sense(q[:, :2], sensor_range=rng, contact=contact)
                sep, codes = s.min_separation, s.contacts
        if advance:
            b.adopt(out.q_next, out.w_next, rejected=out.rejected)
        return Observation(q, q, w, out.obstacle, sep, codes), out.wheels, out.diag
