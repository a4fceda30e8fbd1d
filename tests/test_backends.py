"""Backends of the world: the pioneer emulator's physics, the assignment parser, the team."""

import numpy as np
import pytest

from swarm_agent.core import ControllerParams, RobotParams, get_scenario, integrate_unicycle
from world_sim.backends import (
    BackendTeam,
    IdealBackend,
    PioneerBackend,
    PioneerParams,
    default_specs,
    parse_backends,
)
from world_sim.engine import sensed_in_belief, simulate

ROBOT = RobotParams()
GEO = {"wheel_max_speed": ROBOT.wheel_max_speed, "half_axle": ROBOT.half_axle}
DT = 0.05


def _pioneer(m=1, **kw):
    b = PioneerBackend(tuple(range(m)), **GEO, params=PioneerParams(**kw))
    b.reset(np.zeros((m, 3)))
    return b


def test_command_latency_is_one_cycle():
    b = _pioneer(odom_drift=0.0, odom_noise=0.0)
    b.apply(np.array([[0.2, 0.2]]), dt=DT)
    assert np.all(b.applied() == 0.0)  # this cycle still runs the previous (zero) command
    b.apply(np.array([[0.2, 0.2]]), dt=DT)
    assert np.all(b.applied() > 0.0)
    nolag = _pioneer(odom_drift=0.0, odom_noise=0.0, latency_steps=0)
    nolag.apply(np.array([[0.2, 0.2]]), dt=DT)
    assert np.all(nolag.applied() > 0.0)


def test_acceleration_limits_ramp_translation_and_rotation():
    p = PioneerParams(odom_drift=0.0, odom_noise=0.0, latency_steps=0)
    b = _pioneer(**{k: getattr(p, k) for k in ("odom_drift", "odom_noise", "latency_steps")})
    speeds = []
    for _ in range(200):
        b.apply(np.array([[2.2, 2.2]]), dt=DT)
        speeds.append(b.applied()[0].mean())
    dv = np.diff([0.0, *speeds])
    assert dv.max() <= p.trans_accel * DT + 1e-12  # never faster than TransAccel
    assert speeds[-1] == pytest.approx(2.2)  # and it gets there (2.2 / 0.3 = 7.3 s)
    assert np.argmax(np.isclose(speeds, 2.2)) == pytest.approx(2.2 / (p.trans_accel * DT), abs=1)
    b.apply(np.array([[0.0, 0.0]]), dt=DT)
    assert speeds[-1] - b.applied()[0].mean() == pytest.approx(p.trans_decel * DT)
    spin = _pioneer(odom_drift=0.0, odom_noise=0.0, latency_steps=0)
    spin.apply(np.array([[1.0, -1.0]]), dt=DT)  # pure rotation: omega ramps at RotAccel
    vl, vr = spin.applied()[0]
    assert (vl - vr) / (2 * ROBOT.half_axle) == pytest.approx(p.rot_accel * DT)


def test_saturation_and_bad_commands_never_reach_a_wheel():
    b = _pioneer(latency_steps=0)
    rng = np.random.default_rng(4)
    for _ in range(400):
        cmd = rng.uniform(-10.0, 10.0, size=(1, 2))
        if rng.random() < 0.1:
            cmd[0, rng.integers(2)] = rng.choice([np.nan, np.inf, -np.inf])
        b.apply(cmd, dt=DT)
        assert np.all(np.isfinite(b.applied()))
        assert np.abs(b.applied()).max() <= ROBOT.wheel_max_speed
        assert np.abs(b.wheels()).max() <= ROBOT.wheel_max_speed
    assert b.rejected_commands > 0
    assert b.health()["rejected_commands"] == b.rejected_commands


def test_odometry_drift_is_seeded_and_bounded_by_mobilesim_error():
    def drive(seed, **kw):
        b = _pioneer(seed=seed, latency_steps=0, **kw)
        for _ in range(400):  # 20 s at up to 0.5 m/s, curving
            b.apply(np.array([[0.5, 0.4]]), dt=DT)
        return b

    a, again, other = drive(1), drive(1), drive(2)
    assert np.array_equal(a.pose(), again.pose())
    assert not np.array_equal(a.pose(), other.pose())
    err = np.hypot(*(a.pose()[0, :2] - a.true_pose()[0, :2]))
    travelled = 0.45 * 20.0
    assert err > 0.0
    # |e| <= 0.015 per unit (drift + noise) in distance and heading: a loose bound on the arc
    assert err <= 0.015 * travelled * 3
    exact = drive(1, odom_drift=0.0, odom_noise=0.0)
    assert np.array_equal(exact.pose(), exact.true_pose())


def test_tracker_correction_bounds_the_pose_error():
    free = _pioneer(seed=3, latency_steps=0, odom_drift=0.05)
    fixed = _pioneer(seed=3, latency_steps=0, odom_drift=0.05, tracker_period=0.1,
                     tracker_noise_pos=0.001)
    for _ in range(1200):
        for b in (free, fixed):
            b.apply(np.array([[0.6, 0.3]]), dt=DT)
    e_free = np.hypot(*(free.pose()[0, :2] - free.true_pose()[0, :2]))
    e_fix = np.hypot(*(fixed.pose()[0, :2] - fixed.true_pose()[0, :2]))
    assert e_fix < 0.02 < e_free
    assert fixed.health()["tracker_fixes"] == 600


def test_stop_brings_the_robot_to_rest_within_the_deceleration():
    b = _pioneer(odom_drift=0.0, odom_noise=0.0)
    for _ in range(100):
        b.apply(np.array([[1.0, 1.0]]), dt=DT)
    v0 = b.applied()[0].mean()
    b.stop()
    steps = 0
    while np.any(b.applied() != 0.0):
        b.apply(np.array([[1.0, 1.0]]), dt=DT)  # commands after stop are ignored
        steps += 1
        assert steps < 1000
    assert steps == int(np.ceil(v0 / (PioneerParams().trans_decel * DT) - 1e-9))


def test_ideal_backend_is_eq1():
    q0 = np.array([[0.0, 0.0, 0.3], [1.0, 2.0, -1.0]])
    b = IdealBackend((0, 1), **GEO)
    b.reset(q0)
    w = np.array([[0.3, 0.1], [-0.2, 0.4]])
    b.apply(w, dt=DT)
    assert np.array_equal(b.pose(), integrate_unicycle(q0, w, dt=DT, half_axle=ROBOT.half_axle))
    assert np.array_equal(b.wheels(), w)


def test_parse_backends():
    a = parse_backends(["ideal", "0-2=pioneer", "5=pioneer:tracker_period=0.1"], 7)
    assert a.kinds == ("pioneer",) * 3 + ("ideal",) * 2 + ("pioneer", "ideal")
    assert a.non_ideal() == [0, 1, 2, 5]
    assert [ids for _, _, ids in a.groups()] == [(0, 1, 2), (3, 4, 6), (5,)]
    assert parse_backends(["pioneer", "1,3=ideal"], 4).kinds == ("pioneer", "ideal", "pioneer", "ideal")
    for bad, what in (("0-9=pioneer", "outside"), ("gazebo", "unknown backend"),
                      ("0=pioneer:tracker", "name=value"), ("a-b=ideal", "bad")):
        with pytest.raises(ValueError, match=what):
            parse_backends([bad], 3)
    with pytest.raises(ValueError, match="unknown pioneer option"):
        BackendTeam(parse_backends(["pioneer:speed=1"], 2), robot=ROBOT)
    with pytest.raises(ValueError, match="world-sim process"):
        BackendTeam(parse_backends(["0=ros2"], 2), robot=ROBOT)
    assert default_specs(get_scenario("E2")) == ["0,1,2=pioneer"]
    assert default_specs(get_scenario("S2")) == []


def test_sensed_obstacle_moves_with_the_robots_belief():
    q_true = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    q_rep = np.array([[0.5, 0.5, np.pi / 2], [1.0, 0.0, 0.0]])
    obstacle = np.array([[1.0, 0.0], [0.0, 0.0]])
    got = sensed_in_belief(obstacle, q_true, q_rep)
    assert got[0] == pytest.approx([0.5, 1.5])  # 1 m ahead of where robot 0 thinks it is
    assert np.array_equal(got[1], obstacle[1])


def test_all_ideal_team_reproduces_the_default_simulation():
    sc = get_scenario("S2")
    kw = dict(robots=5, duration=3.0, dt=DT, seed=0, params=ControllerParams(gains="fixed"),
              robot=ROBOT, rulebase=None)
    ref = simulate(sc, **kw)
    team = BackendTeam(parse_backends(["ideal"], 5), robot=ROBOT)
    got = simulate(sc, **kw, backends=team)
    assert np.array_equal(ref.q, got.q)
    assert np.array_equal(ref.wheels, got.wheels)
    assert got.q_reported is None


def test_pioneer_robots_report_odometry_and_keep_the_truth_in_the_log():
    sc = get_scenario("E6")
    team = BackendTeam(parse_backends(["0=pioneer:odom_drift=0.02"], 3), robot=ROBOT, seed=5)
    log = simulate(sc, robots=3, duration=10.0, dt=DT, seed=0,
                   params=ControllerParams(gains="fixed"), robot=ROBOT, rulebase=None,
                   backends=team)
    assert log.q_reported is not None
    assert log.wheels_applied is not None
    assert not np.array_equal(log.q_reported[-1, 0], log.q[-1, 0])  # robot 0 drifts
    assert np.array_equal(log.q_reported[:, 1:], log.q[:, 1:])  # ideal robots do not
    assert np.abs(log.wheels_applied).max() <= ROBOT.wheel_max_speed


@pytest.mark.parametrize("module", ["world_sim.backends", "world_sim.engine"])
def test_pure_backends_do_not_import_zenoh(module):
    import subprocess
    import sys

    code = f"import sys\nimport {module}\nprint('zenoh' in sys.modules, 'numpy' in sys.modules)\n"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=False)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["False", "True"]


def test_world_sim_config_takes_backends_and_picks_the_mode(tmp_path):
    import json

    from swarm_agent.config_io import load_config_file
    from world_sim.cli import _config

    cfg = tmp_path / "world.json"
    cfg.write_text(json.dumps({"scenario": "E6", "backends": ["ideal", "0-2=pioneer"]}))
    w = _config(load_config_file(cfg))
    assert w.backends == ("ideal", "0-2=pioneer")
    assert w.mode == "lockstep"
    assert _config({"scenario": "E6", "backends": ["0=ros2"]}).mode == "realtime"
    with pytest.raises(ValueError, match="realtime"):
        _config({"scenario": "E6", "backends": ["0=ros2"], "mode": "lockstep"})
    with pytest.raises(ValueError, match="list of backend specs"):
        _config({"scenario": "E6", "backends": "0=pioneer"})
    with pytest.raises(ValueError, match="unknown backend"):
        _config({"scenario": "E6", "backends": ["0=hover"]})


def test_a_backend_with_its_own_sensors_replaces_the_emulated_reading():
    team = BackendTeam(parse_backends(["ideal", "1=pioneer"], 3), robot=ROBOT)
    emulated = np.array([[1.0, 1.0], [np.nan, np.nan], [3.0, 3.0]])
    assert team.sensed(emulated) is emulated  # no backend has sensors: unchanged
    pioneer = next(b for b in team.backends if b.kind == "pioneer")
    pioneer.sensed = lambda: np.array([[9.0, 8.0]])  # a sonar reading of robot 1
    got = team.sensed(emulated)
    assert np.array_equal(got[1], [9.0, 8.0])
    assert np.array_equal(got[[0, 2]], emulated[[0, 2]])
    assert np.isnan(emulated[1]).all()  # the emulated array is not modified
