"""``--controller paper``: the named switches of every departure from the paper.

Each switch must (1) agree between the closed-form kernel and the generic reference, on the
float path and the team path, (2) change the command where its mechanism acts, and (3) be
reachable from the command line. The wheel guard holds whatever the switches.
"""

import zlib

import numpy as np
import pytest
from oracle.reference import reference_control_step
from test_kernel import _assert_agree, _random_case

from swarm_agent.core import ControlInput, ControllerParams, RobotParams, control_step
from swarm_agent.core.params import CONTROLLERS, PAPER_SWITCHES, controller_preset

ROBOT = RobotParams()
#: Each departure alone, as the paper sets it (the ablation's rows).
SINGLE = [(k, v) for k, v in PAPER_SWITCHES.items() if getattr(ControllerParams(), k) != v]


def test_the_presets():
    assert CONTROLLERS == ("default", "paper")
    assert controller_preset("default") == ControllerParams()
    paper = controller_preset("paper")
    for k, v in PAPER_SWITCHES.items():
        assert getattr(paper, k) == v
    # every departure named in docs/interpretation.md has a switch, and the paper turns it off
    assert {k for k, _ in SINGLE} == {"heading_mode", "heading_deadband", "task1_smooth",
                                      "bearing_gate", "task1_scale", "no_closing", "gain_bound",
                                      "detour_clearance", "barrier_rate", "deadlock_turn",
                                      "approach_gain", "headway_cap", "detour_moving_side",
                                      "reach_period", "deadlock_commit"}
    assert controller_preset("paper", barrier_rate=1.0).barrier_rate == 1.0
    with pytest.raises(ValueError, match="controller must be one of"):
        controller_preset("papr")
    with pytest.raises(ValueError, match="no_closing must be true or false"):
        ControllerParams(no_closing=1)


@pytest.mark.parametrize(("name", "value"), [("paper", None), *SINGLE])
def test_kernel_agrees_with_the_reference_for_each_switch(name, value, random_rulebase):
    params = (controller_preset("paper") if value is None
              else ControllerParams().replace(**{name: value}))
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    active = 0
    for _ in range(10):
        inp, shape = _random_case(rng, 16)
        ref = reference_control_step(inp, shape, params=params, robot=ROBOT, rulebase=random_rulebase)
        _assert_agree(control_step(inp, shape, params=params, robot=ROBOT, rulebase=random_rulebase), ref)
        for i in range(0, 16, 3):
            one = ControlInput(*(np.asarray(f)[i:i + 1] for f in inp))
            _assert_agree(control_step(one, shape, params=params, robot=ROBOT,
                                       rulebase=random_rulebase), ref, i)
        assert np.all(np.abs(ref[0]) <= ROBOT.wheel_max_speed)  # the guard stays on
        active += int(ref[1].task1_active.sum())
    assert active > 10


@pytest.mark.parametrize(("name", "value"), SINGLE)
def test_each_switch_changes_the_command_somewhere(name, value, random_rulebase):
    """A switch that never changes a wheel would be a switch in name only."""
    rng = np.random.default_rng(5)
    base, alt = ControllerParams(), ControllerParams().replace(**{name: value})
    changed = 0
    for _ in range(20):
        inp, shape = _random_case(rng, 16)
        w0, _ = control_step(inp, shape, params=base, robot=ROBOT, rulebase=random_rulebase)
        w1, _ = control_step(inp, shape, params=alt, robot=ROBOT, rulebase=random_rulebase)
        changed += int(np.any(np.abs(w0 - w1) > 1e-9, axis=1).sum())
    assert changed > 0


def test_paper_task1_is_switched_by_distance(random_rulebase):
    """task1_smooth=False: H_1 is 1 within collision_activation and 0 beyond, no headway."""
    params = controller_preset("paper")
    d_on = params.collision_activation
    for d, on in ((d_on - 1e-6, True), (d_on + 1e-6, False), (0.3, True), (5.0, False)):
        inp = ControlInput(q=np.array([[0.0, 0.0, 0.0]]), wheels=np.zeros((1, 2)),
                           phi=np.array([0.0]), q_prev=np.zeros((1, 3)), phi_prev=np.zeros(1),
                           prev_valid=np.zeros(1, bool), q_next=np.zeros((1, 3)),
                           phi_next=np.zeros(1), next_valid=np.zeros(1, bool),
                           obstacle=np.array([[d, 0.0]]))
        from swarm_agent.core import ShapeSchedule, shape_state
        shape = shape_state(ShapeSchedule(a_i=4, a_f=4, b_i=4, b_f=4, m_i=1, m_f=1, tau=10), 0.0)
        _, diag = control_step(inp, shape, params=params, robot=ROBOT, rulebase=random_rulebase)
        assert bool(diag.task1_active[0]) is on, d


# ----------------------------------------------------------------- the command lines

def _cli(*args, timeout=180):
    import subprocess
    import sys
    from pathlib import Path

    exe = Path(sys.executable).with_name(args[0])
    return subprocess.run([str(exe), *map(str, args[1:])], capture_output=True, text=True,
                          timeout=timeout, check=False)


def test_sim_controller_paper_reaches_the_summary(tmp_path):
    import json

    done = _cli("swarm", "sim", "S2", "--robots", "3", "--duration", "1", "--controller", "paper",
                "--param", "barrier_rate=1.5", "--quiet", "--no-figures", "--out", tmp_path / "r")
    assert done.returncode == 0, done.stderr
    ctrl = json.loads((tmp_path / "r" / "summary.json").read_text())["params"]["controller"]
    for k, v in PAPER_SWITCHES.items():
        if k != "barrier_rate":
            assert ctrl[k] == v, k
    assert ctrl["barrier_rate"] == 1.5  # --param applies on top of the preset


@pytest.mark.parametrize("argv", [
    ("swarm", "sim", "S2", "--controller", "papr"),
    ("swarm", "run", "S2", "--robots", "3", "--controller", "papr"),
    ("swarm-agent", "--id", "1", "--robots", "3", "--controller", "papr"),
])
def test_a_bad_controller_name_exits_2_with_one_line(argv, tmp_path):
    done = _cli(*argv, "--out", tmp_path / "r") if argv[0] == "swarm" else _cli(*argv)
    assert done.returncode == 2, done.stdout + done.stderr
    assert "controller must be one of" in done.stderr
    assert "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_the_distributed_config_carries_the_choice_to_an_agent(tmp_path):
    """The launcher's config file (params_to_dict) read back by swarm-agent's _config."""
    import json

    from swarm_agent.cli import agent_cmd
    from swarm_agent.config_io import params_to_dict

    paper = controller_preset("paper")
    path = tmp_path / "agent.json"
    path.write_text(json.dumps({"id": 1, "robots": 3, **params_to_dict(paper, ROBOT)}))
    cfg = agent_cmd._config({"id": None}, path)
    assert cfg.params == paper
    # swarm-agent --controller default over a paper config restores every switch
    assert agent_cmd._preset(cfg.params, "default") == ControllerParams()
    assert agent_cmd._preset(ControllerParams(), "paper") == paper
