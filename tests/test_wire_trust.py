"""Identity on the wire (issue 13): real processes on a real router on loopback.

Each test replays one breach that main had: a forged health report acknowledging a stop, a
non-canonical liveliness token removing a live robot, a non-canonical key killing the
world-sim, a command flood on one robot's key starving its neighbours, and a second
publisher on a robot's state key going unnoticed. Every wait is bounded and on a message,
a token or a process exit; every process is torn down, pass or fail.
"""

import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from faultkit import Team, Ticks
from prockit import wait_until
from runkit import assert_same_summary, reference

from swarm_agent.bus import keys, schema
from swarm_agent.bus.session import open_client

pytestmark = pytest.mark.zenoh

SWARM = str(Path(sys.executable).parent / "swarm")


class _Repeater:
    """Put payloads on keys from a thread, again and again, until stopped."""

    def __init__(self, session, items, *, period_s=0.02):
        self.session, self.items, self.period_s = session, items, period_s
        self.stop = threading.Event()
        self.sent = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self.stop.is_set():
            for key, payload in self.items():
                self.session.put(key, payload)
                self.sent += 1
            if self.period_s:
                self.stop.wait(self.period_s)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=30)


def _health(i, *, estop=1):
    return schema.encode_health(schema.HealthMsg(
        i, "agent", 1.0, "forged", "lockstep", {}, {"estop": estop}, {}))


def test_forged_health_reports_acknowledge_no_stop(router):
    """Main: ``swarm stop --robots 4`` said "4 agent(s) acknowledged" with no agent running."""
    team = "forged"
    s = router.session

    def forged():
        yield from ((keys.robot_key(team, i, "diag"), _health(i)) for i in range(4))
        # on robot 0's key, bodies that name robots 1..3
        yield from ((keys.robot_key(team, 0, "diag"), _health(i)) for i in (1, 2, 3))

    token = s.liveliness().declare_token(keys.alive_key(team, "agent", 0))  # robot 0 "lives"
    try:
        with _Repeater(s, forged) as rep:
            wait_until(lambda: rep.sent >= 14, timeout=30, what="forged reports going out")
            done = subprocess.run([SWARM, "stop", "--connect", router.endpoint, "--team", team,
                                   "--robots", "4", "--wait-s", "2"],
                                  capture_output=True, text=True, timeout=120, check=False)
    finally:
        token.undeclare()
    # 1..3 have no token; on robot 0's key only a body naming robot 0 counts (in the open
    # profile the key is all there is: that one cannot be told from robot 0's own report)
    assert "stop engaged on team forged: 1 agent(s) acknowledged [0]" in done.stdout, \
        done.stdout
    assert done.returncode == 1, done.stdout + done.stderr
    assert "only" in done.stderr


def test_a_forged_acknowledgement_beside_a_live_agent_counts_for_nothing(router):
    """Main: a forger on a live robot's diag key acknowledged a stop its agent never took.

    Robot 0's stand-in agent (its own session, its token) reports ``estop`` 0 every 0.3 s;
    a second session on the same key reports ``estop`` 1 under another session id.
    """
    team = "beside"
    key = keys.robot_key(team, 0, "diag")

    def report(zid, estop):
        return schema.encode_health(schema.HealthMsg(0, "agent", 1.0, zid, "lockstep", {},
                                                     {"estop": estop}, {}))

    with open_client(router.endpoint) as agent, open_client(router.endpoint) as forger:
        token = agent.liveliness().declare_token(keys.alive_key(team, "agent", 0))
        try:
            with _Repeater(agent, lambda: [(key, report(str(agent.zid()), 0))], period_s=0.3), \
                    _Repeater(forger, lambda: [(key, report("f" * 32, 1))], period_s=0.05) as f:
                wait_until(lambda: f.sent >= 5, timeout=30, what="forged reports going out")
                done = subprocess.run([SWARM, "stop", "--connect", router.endpoint, "--team",
                                       team, "--robots", "1", "--wait-s", "3"],
                                      capture_output=True, text=True, timeout=120, check=False)
        finally:
            token.undeclare()
    assert "0 agent(s) acknowledged []" in done.stdout, done.stdout
    assert done.returncode == 1


def test_a_non_canonical_token_and_key_touch_nothing(router, watch, tmp_path, teams):
    """Non-canonical ids never reach the roster or the world-sim's command path.

    Main: ``alive/agent/01`` declared then dropped removed robot 1 (zero wheels after); a
    command on ``robot/01/cmd`` stopped the world-sim with an error.
    """
    name, n = "canon", 3
    team = Team(router.endpoint, tmp_path, team=name, scenario="S2", robots=n, mode="lockstep")
    teams.append(team)
    team.start(watch)
    s = router.session
    ticks = Ticks(s, name)
    out = tmp_path / "canon-run"
    proc = team.start_world(out, duration=12.0, dt=0.05)
    try:
        ticks.wait(40, timeout=180)
        for text in ("01", "+1", "001"):
            t = s.liveliness().declare_token(f"swarm/{name}/alive/agent/{text}")
            t.undeclare()
        cmd = schema.encode_cmd(schema.CmdMsg(1, ticks.last + 1, 0.0, 1.0, (0.0, 0.0), 0, None))
        for text in ("01", "0001"):
            s.put(f"swarm/{name}/robot/{text}/cmd", cmd)
            s.put(f"swarm/{name}/robot/{text}/diag", _health(1))
    finally:
        ticks.close()
    summary, _ = team.finish_world(proc, out, timeout=300)
    assert_same_summary(reference("S2", n, 12.0), summary)  # robot 1 was never removed
    d = summary["distributed"]
    assert d["roster_events"] == []
    assert d["missing_commands"] == 0
    assert d["world_drops"]["alive"] >= 3
    assert d["world_drops"]["key"] >= 4
    assert d["world_drops_by_source"]["non-canonical"] >= 7


def _zero_command_share(log, lo, hi):
    """Share of samples ``lo:hi`` in which the world applied no command (0, 0)."""
    vl, vr = np.asarray(log["vL"][lo:hi]), np.asarray(log["vR"][lo:hi])
    return float(np.mean((vl == 0.0) & (vr == 0.0)))


def test_a_command_flood_on_one_key_costs_that_key_only(router, watch, tmp_path, teams):
    """A flood on robot 0's command key leaves robots 1 and 2 their commands.

    Main: in real time, small invalid messages flooding robot 0's command key evicted the
    other robots' commands from the world-sim's shared buffer; they were stopped.
    """
    name, n, dt = "flood", 3, 0.05
    team = Team(router.endpoint, tmp_path, team=name, scenario="E5", robots=n, mode="realtime")
    teams.append(team)
    team.start(watch)
    s = router.session
    ticks = Ticks(s, name)
    out = tmp_path / "flood-run"
    proc = team.start_world(out, duration=10.0, dt=dt)
    key = keys.robot_key(name, 0, "cmd")
    # about 25 000 messages a second: 15 times what main's shared ring (8 n + 64) held per
    # step, and light enough that the loaded test machine itself does not stall the team
    burst = [(key, b"\xc1")] * 1000
    try:
        ticks.wait(40, timeout=180)
        with _Repeater(s, lambda: burst, period_s=0.04) as rep:
            start = ticks.last
            wait_until(lambda: ticks.last >= start + 60, timeout=120, what="3 s of flood")
            end = ticks.last
        sent = rep.sent
    finally:
        ticks.close()
    summary, logs = team.finish_world(proc, out, timeout=300)
    lo, hi = start + 10, end
    assert sent >= 20 * (hi - lo), f"a flood of {sent} messages over {hi - lo} ticks is no flood"
    shares = [_zero_command_share(logs[i], lo, hi) for i in range(n)]
    print("FIGURES flood", {"messages": sent, "ticks": hi - lo, "zero_command_share": shares})
    for i in (1, 2):  # the neighbours kept their commands through the flood
        assert shares[i] < 0.1, shares  # main: 0.34 at this rate, 0.8 at 85 000 a second
    d = summary["distributed"]
    assert d["world_drops_by_source"]["robot/0/cmd"] > 0  # counted under its own key
    over = d["world_overflow_by_source"]
    # the flood fills robot 0's slot; the others' fill only when the loaded world stalls
    assert over["robot/0/cmd"] > 5 * max(over.get("robot/1/cmd", 0), over.get("robot/2/cmd", 0))


def test_a_second_publisher_on_a_state_key_is_reported(router, watch, tmp_path, teams):
    """Main: a second publisher on robot 2's state key moved it off its slot unnoticed.

    The agents see the second state source, the world-sim a second command source.
    """
    name, n = "twice", 3
    team = Team(router.endpoint, tmp_path, team=name, scenario="S2", robots=n, mode="lockstep")
    teams.append(team)
    team.start(watch)
    s = router.session
    ticks = Ticks(s, name)
    out = tmp_path / "twice-run"
    # The agents report what they saw in their health, once a second, and the world-sim's
    # summary holds what arrived before its last tick: the run must go on for a few health
    # periods after the forging (1200 lockstep ticks, about 5 s here; 240 ticks, about 1 s,
    # sometimes ended within one period of the forged messages).
    proc = team.start_world(out, duration=60.0, dt=0.05)

    def forged():  # robot 2, 5 m off, at the current tick: an old-style publisher, no stamp
        k = max(ticks.last, 0)
        yield keys.robot_key(name, 2, "state"), schema.encode_state(schema.StateMsg(
            2, k, 0.05 * k, 1.0, (5.0, 5.0, 0.0), (0.0, 0.0), 0.0, schema.Reading(None, 5.0)))
        # and a second source of robot 1's commands, which the world-sim sees
        yield keys.robot_key(name, 1, "cmd"), schema.encode_cmd(schema.CmdMsg(
            1, k, 0.05 * k, 1.0, (0.0, 0.0), 0, None))

    try:
        ticks.wait(20, timeout=180)
        with _Repeater(s, forged, period_s=0.1):
            start = ticks.last
            wait_until(lambda: ticks.last >= start + 60, timeout=180, what="60 forged ticks")
    finally:
        ticks.close()
    summary, _ = team.finish_world(proc, out, timeout=300)
    conflicts = summary["distributed"]["conflicting_publishers"]
    assert conflicts.get("robot/2/state", 0) > 0, conflicts
    assert conflicts.get("robot/1/cmd", 0) > 0, conflicts
    assert "robot/0/state" not in conflicts
    assert "conflicting publishers on robot/2/state" in \
        (team.dir / "agent-2.log").read_text()
