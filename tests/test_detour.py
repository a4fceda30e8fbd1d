"""Local-minimum escape (core/detour.py) and the closing-speed barrier of the controller.

S1 from random starts left robots in task-1 local minima for good: a robot whose slot lies
behind its closest robot, or two robots that want each other's place. These tests pin the
two mechanisms that remove that, on the smallest cases that show it.
"""

import numpy as np
import pytest
from oracle.detour import detour_slots

from swarm_agent.core import (
    ControlInput,
    ControllerParams,
    RobotParams,
    ShapeSchedule,
    control_step,
    integrate_unicycle,
    shape_state,
    slot_angles,
    slots,
)

ROBOT = RobotParams()
CONTACT = 2.0 * ROBOT.radius
CIRCLE = ShapeSchedule(a_i=2.0, a_f=2.0, b_i=2.0, b_f=2.0, profile="step")


def _run(q0, params, *, steps, dt=0.05, obstacle_fn=None):
    """Closed loop of a small ring team; each robot senses its closest team-mate."""
    q = np.asarray(q0, float)
    n = q.shape[0]
    phi = slot_angles(n)
    prev, nxt = (np.arange(n) - 1) % n, (np.arange(n) + 1) % n
    wheels = np.zeros((n, 2))
    min_d = np.inf
    for k in range(steps):
        D = np.linalg.norm(q[:, None, :2] - q[None, :, :2], axis=2) + np.diag([np.inf] * n)
        min_d = min(min_d, float(D.min()))
        ob = q[np.argmin(D, axis=1), :2]
        inp = ControlInput(q=q, wheels=wheels, phi=phi, q_prev=q[prev], phi_prev=phi[prev],
                           prev_valid=np.full(n, n > 2), q_next=q[nxt], phi_next=phi[nxt],
                           next_valid=np.full(n, n > 2), obstacle=ob)
        wheels, _ = control_step(inp, shape_state(CIRCLE, k * dt), params=params, robot=ROBOT)
        q = integrate_unicycle(q, wheels, dt=dt, half_axle=ROBOT.half_axle)
    st = slots(shape_state(CIRCLE, steps * dt), phi, scale_floor=params.scale_floor)
    return np.linalg.norm(q[:, :2] - st.pos, axis=1), min_d


def test_head_on_swap_converges_with_the_escape_and_never_touches():
    # Robot 0's slot is (2, 0), robot 1's is (-2, 0): each starts on the other's slot,
    # facing it: a perfectly symmetric head-on swap.
    q0 = [[-2.0, 0.0, 0.0], [2.0, 0.0, np.pi]]
    err, min_d = _run(q0, ControllerParams(gains="fixed"), steps=1200)
    assert err.max() < 0.05, err
    assert min_d >= CONTACT


def test_detour_blend_only_where_the_obstacle_blocks_the_path():
    st = slots(shape_state(CIRCLE, 0.0), np.array([0.0, 0.0, 0.0, 0.0]), scale_floor=0.05)
    # Slot (2, 0) for every robot. Robot at the origin facing it; obstacles:
    q = np.zeros((4, 3))
    ob = np.array([[0.6, 0.0],     # straight ahead, between robot and slot: full blend
                   [0.0, 0.6],     # beside the path: none
                   [-0.6, 0.0],    # behind the robot: none
                   [np.nan, np.nan]])  # nothing sensed: none
    tracked, blend = detour_slots(q, ob, st, start=1.5, near=0.65, clearance=1.5)
    assert blend[0] == pytest.approx(1.0)
    assert np.all(blend[1:] == 0.0)
    np.testing.assert_array_equal(tracked.pos[1:], st.pos[1:])
    # The straight-behind case turns right (negative y for a robot facing +x), and the
    # tracked point's feedforward is faded with the blend.
    assert tracked.pos[0, 1] < 0.0
    np.testing.assert_array_equal(tracked.vel[0], 0.0 * st.vel[0])


@pytest.mark.parametrize("angle", [0.0, 0.4, 0.9, 1.3])
def test_barrier_never_lets_a_robot_reach_a_still_obstacle(angle):
    # One robot driven at its slot with a still robot in the way, at several offsets:
    # the realised distance never drops below contact, whatever the lower tasks want.
    params = ControllerParams(gains="fixed", detour_clearance=0.0, fixed_gain=2.0)
    q = np.array([[-2.0, 0.0, 0.0]])
    ob = np.array([[-2.0 + 0.9 * np.cos(angle), 0.9 * np.sin(angle)]])
    phi = np.zeros(1)
    wheels = np.zeros((1, 2))
    d_min = np.inf
    for k in range(400):
        inp = ControlInput(q=q, wheels=wheels, phi=phi, q_prev=q, phi_prev=phi,
                           prev_valid=np.zeros(1, bool), q_next=q, phi_next=phi,
                           next_valid=np.zeros(1, bool), obstacle=ob)
        wheels, _ = control_step(inp, shape_state(CIRCLE, k * 0.05), params=params, robot=ROBOT)
        q = integrate_unicycle(q, wheels, dt=0.05, half_axle=ROBOT.half_axle)
        d_min = min(d_min, float(np.linalg.norm(q[0, :2] - ob[0])))
    assert d_min >= CONTACT
