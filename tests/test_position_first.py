"""The ``position_first`` composition, worked by hand (the golden holds the random cases).

``position_first`` puts sigma2's position rows at priority 2 and stacks sigma2's heading row
on sigma3's three rows at priority 3; the null space of the position rows is the rotation,
so task 3 acts through the heading only. On its slot's position (position errors zero, the
heading row of task 2 faded to zero, ``w = 0``), with both neighbours on their slots and a
static shape, the two heading rows of task 3's stack are ``-theta_dot = 0`` (task 2's) and
``-theta_dot = lambda_3 e3_theta / 2`` (task 3's, normalised from ``-k theta_dot`` with
``k = 2``): their least squares is ``theta_dot = -lambda_3 e3_theta / 4``, and the wheels
are ``(l theta_dot, -l theta_dot)``. The paper's composition leaves task 3 out: no motion.
"""

import numpy as np
import pytest

from swarm_agent.core import (
    ControlInput,
    ControllerParams,
    RobotParams,
    ShapeState,
    control_step,
    control_step_one,
    slots,
)

ROBOT = RobotParams()
SHAPE = ShapeState(t=0.0, a=5.0, b=3.0, m=2.0, star_offset=0.0, star_lobes=0, center=(0.0, 0.0),
                   rotation=0.2, a_dot=0.0, b_dot=0.0, m_dot=0.0, star_offset_dot=0.0,
                   center_dot=(0.0, 0.0), rotation_rate=0.0)
PHI = np.array([0.4, 0.1, 0.7])  # the robot, its previous and its next neighbour
TILT = 0.3  # the robot's heading error, rad


def _case() -> tuple[np.ndarray, np.ndarray]:
    pos = slots(SHAPE, PHI, scale_floor=0.05).pos
    q = np.column_stack([pos, PHI + SHAPE.rotation])
    q[0, 2] += TILT
    return q, pos


def _params(composition: str) -> ControllerParams:
    return ControllerParams(gains="fixed", fixed_gain=1.0, gain_bound=False,
                            composition=composition)


@pytest.mark.parametrize("host", ["one", "team"])
def test_on_its_slot_task3_turns_the_robot_through_the_shared_heading(host):
    q, _ = _case()
    p = _params("position_first")
    lam3 = min(p.fixed_gain, p.sync_gain_max)
    e3_theta = 2.0 * TILT  # -sigma3's heading: 2 (theta - theta_d), neighbours exact
    theta_dot = -lam3 * e3_theta / 4.0
    want = (ROBOT.half_axle * theta_dot, -ROBOT.half_axle * theta_dot)
    if host == "one":
        o = control_step_one(q[0], (0.0, 0.0), PHI[0], (q[1], PHI[1]), (q[2], PHI[2]), None,
                             SHAPE, params=p, robot=ROBOT)
        got, e3 = (o.wl, o.wr), o.e3
    else:  # a team of two copies of the robot: the numpy columns
        inp = ControlInput(q=np.stack([q[0], q[0]]), wheels=np.zeros((2, 2)),
                           phi=np.full(2, PHI[0]), q_prev=np.stack([q[1], q[1]]),
                           phi_prev=np.full(2, PHI[1]), prev_valid=np.ones(2, bool),
                           q_next=np.stack([q[2], q[2]]), phi_next=np.full(2, PHI[2]),
                           next_valid=np.ones(2, bool), obstacle=np.full((2, 2), np.nan))
        w, d = control_step(inp, SHAPE, params=p, robot=ROBOT)
        got, e3 = tuple(w[0]), tuple(d.sigma3_err[0])
    np.testing.assert_allclose(e3, (0.0, 0.0, e3_theta), rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-12)
    assert abs(got[0]) > 1e-3  # the case turns the robot


def test_the_paper_composition_leaves_the_same_robot_still():
    q, _ = _case()
    o = control_step_one(q[0], (0.0, 0.0), PHI[0], (q[1], PHI[1]), (q[2], PHI[2]), None, SHAPE,
                         params=_params("paper"), robot=ROBOT)
    np.testing.assert_allclose((o.wl, o.wr), (0.0, 0.0), rtol=0.0, atol=1e-12)
