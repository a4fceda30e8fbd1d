"""Membership, slot policies, the roster message, fault injection and stale-data rules."""

import math
import threading
import time

import numpy as np
import pytest

from swarm_agent.agent import AgentConfig, AgentNode, Held
from swarm_agent.bus import membership, schema
from swarm_agent.bus.faults import FaultInjector, parse_faults
from swarm_agent.bus.session import embedded_router, open_client
from swarm_agent.core import ControllerParams, get_scenario, slot_angles
from swarm_agent.core.roster import Roster, make_roster
from world_sim.engine import ring_neighbours


@pytest.mark.parametrize("policy", ["respace", "hold"])
@pytest.mark.parametrize("n", [2, 3, 5, 21])
def test_full_roster_is_the_plain_ring(policy, n):
    r = make_roster(n, range(n), policy)
    assert np.array_equal(r.phis(), slot_angles(n))  # bit for bit: lockstep equality holds
    prev, nxt = r.links()
    rp, rn = ring_neighbours(n)
    assert np.array_equal(prev, rp)
    assert np.array_equal(nxt, rn)
    assert [r.phi(i) for i in range(n)] == slot_angles(n).tolist()


def test_dead_robot_is_skipped_and_slots_respace():
    r = make_roster(5, [0, 1, 3, 4], "respace")
    assert r.neighbours(1) == (0, 3)
    assert r.neighbours(3) == (1, 4)
    assert r.neighbours(0) == (4, 1)
    assert [r.phi(i) for i in r.live] == pytest.approx([0, math.pi / 2, math.pi, 1.5 * math.pi])
    # a rejoining robot is ranked as if it were live
    assert r.neighbours(2) == (1, 3)


def test_hold_keeps_the_gap():
    r = make_roster(5, [0, 1, 3, 4], "hold")
    assert r.neighbours(1) == (0, 3)
    assert [r.phi(i) for i in r.live] == pytest.approx([2 * math.pi * i / 5 for i in (0, 1, 3, 4)])


def test_lone_and_pair_rosters():
    assert make_roster(4, [2]).neighbours(2) == (2, 2)
    assert make_roster(4, [1, 3]).neighbours(1) == (3, 3)
    assert make_roster(4, []).neighbours(0) == (0, 0)
    assert make_roster(3, [5, 1, 1, -1]).live == (1,)  # ids outside the team are ignored


def test_roster_rejects_bad_values():
    with pytest.raises(ValueError, match="policy"):
        Roster(3, (0, 1), "shrink")
    with pytest.raises(ValueError, match="sorted"):
        Roster(3, (1, 0))
    with pytest.raises(ValueError, match="ids"):
        Roster(3, (0, 3))


def test_roster_message_round_trip_and_rejections():
    msg = membership.RosterMsg(4, 100, 10.0, 1.0, make_roster(5, [0, 2, 4], "hold"))
    assert membership.decode_roster(membership.encode_roster(msg)) == msg
    import msgpack

    good = msgpack.unpackb(membership.encode_roster(msg))
    for bad in ({"live": [2, 0]}, {"live": [0, 0]}, {"live": [7]}, {"live": [True]},
                {"live": "0,1"}, {"policy": "x"}, {"robots": 0}, {"seq": -1}, {"v": 2},
                {"live": list(range(6))}):
        with pytest.raises(schema.SchemaError):
            membership.decode_roster(msgpack.packb({**good, **bad}))


def test_engine_roster_policy_matches_core():
    from swarm_agent.core import ControllerParams, RobotParams
    from world_sim.engine import simulate

    sc = get_scenario("S2")
    kw = dict(robots=5, duration=40.0, dt=0.1, seed=0, params=ControllerParams(gains="fixed"),
              robot=RobotParams(), rulebase=None)
    plain = simulate(sc, **kw)
    same = simulate(sc, **kw, outages=(), roster_policy="respace")
    assert np.array_equal(plain.q, same.q)  # nobody dies: bit-identical
    log = simulate(sc, **kw, outages=((2, 5.0, 1e9),), roster_policy="respace")
    k = round(5.0 / 0.1)
    assert np.all(log.wheels[k:, 2] == 0.0)  # the dead robot is stopped
    err = np.hypot(*(log.q[-1, :, :2] - log.q_d[-1, :, :2]).T)[[0, 1, 3, 4]]
    assert err.max() < 0.3  # the four survivors converged to the re-spaced slots
    ang = np.arctan2(log.q_d[-1, [0, 1, 3, 4], 1], log.q_d[-1, [0, 1, 3, 4], 0]) % (2 * np.pi)
    assert ang == pytest.approx([0, np.pi / 2, np.pi, 1.5 * np.pi], abs=0.2)


# ---------------------------------------------------------------------------- fault injection


def test_fault_spec_parsing_and_errors():
    spec = parse_faults("*:drop=0.2,delay_ms=100,jitter_ms=50,seed=3; cmd:drop=0.5")
    assert spec["*"].drop == 0.2
    assert spec["*"].seed == 3
    assert spec["cmd"].delay_ms == 0.0
    for bad, what in (("state", "CHANNEL"), ("state:drop=2", "drop"), ("x:speed=1", "unknown"),
                      ("x:drop=a", "number"), ("", "empty"), ("x:jitter_ms=-1", "jitter")):
        with pytest.raises(ValueError, match=what):
            parse_faults(bad)


def test_injector_drops_the_fraction_and_delays_within_the_jitter():
    inj = FaultInjector(parse_faults("state:drop=0.2,delay_ms=100,jitter_ms=50,seed=5"))
    lock, got = threading.Lock(), []

    def deliver(sent):
        with lock:
            got.append(time.monotonic() - sent)

    cb = inj.wrap("state", deliver)
    assert inj.wrap("cmd", deliver) is deliver  # no entry, no "*": untouched
    try:
        for _ in range(2000):
            cb(time.monotonic())
        deadline = time.monotonic() + 30
        while len(got) < inj.delivered["state"] and time.monotonic() < deadline:
            time.sleep(0.05)  # deliveries are due within 150 ms; poll for them, bounded
    finally:
        inj.close()
    assert inj.dropped["state"] + inj.delivered["state"] == 2000
    assert 0.17 < inj.dropped["state"] / 2000 < 0.23
    assert len(got) == inj.delivered["state"]
    assert min(got) >= 0.049  # never early: delay 100 ms minus at most 50 ms of jitter
    assert 0.09 <= np.median(got) <= 0.4  # about 100 ms (a loaded machine only adds lateness)


def test_injector_is_seeded():
    def pattern(seed, salt):
        inj = FaultInjector(parse_faults(f"*:drop=0.5,seed={seed}"), salt=salt)
        kept: list[int] = []
        cb = inj.wrap("state", kept.append)
        for i in range(200):
            cb(i)
        inj.close()
        return kept

    assert pattern(1, 0) == pattern(1, 0)
    assert pattern(1, 0) != pattern(2, 0)
    assert pattern(1, 0) != pattern(1, 1)


# ---------------------------------------------------------------------------- stale data


@pytest.fixture(scope="module")
def agent():
    with embedded_router() as r, open_client(r.endpoint) as s:
        a = AgentNode(AgentConfig(robot_id=1, neighbors=(0, 2), connect=r.endpoint,
                               mode="realtime", team="stale",
                               params=ControllerParams(gains="fixed")), s, None)
        a.shape = schema.ShapeMsg(0, 1.0, get_scenario("S2").schedule)
        yield a


def _state(i, k, t):
    return schema.StateMsg(i, k, t, 1.0, (8.0 * math.cos(i), 8.0 * math.sin(i), 0.0), (0.0, 0.0),
                           2 * math.pi * i / 3)


def test_delayed_neighbour_state_is_not_used_as_fresh(agent):
    now = time.monotonic()
    agent.own = Held(_state(1, 100, 10.0), now)
    agent.prev = Held(_state(0, 80, 8.0), now)  # arrived just now, but 2 s behind
    agent.next = Held(_state(2, 100, 10.0), now)
    before = dict(agent.counters)
    agent.realtime(now)
    assert agent.counters["lagging_prev"] == before["lagging_prev"] + 1
    assert agent.counters["lagging_next"] == before["lagging_next"]
    assert agent.counters["commands"] == before["commands"] + 1


def test_reordered_state_does_not_replace_newer_data(agent):
    now = time.monotonic()
    agent.prev = None
    assert not agent.receive("swarm/stale/robot/0/state", schema.encode_state(_state(0, 50, 5.0)),
                             now)
    n0 = agent.counters["reordered"]
    agent.receive("swarm/stale/robot/0/state", schema.encode_state(_state(0, 49, 4.9)), now + 0.1)
    assert agent.prev.msg.k == 50
    assert agent.counters["reordered"] == n0 + 1
    # long after, an older k is a restarted world: accepted
    agent.receive("swarm/stale/robot/0/state", schema.encode_state(_state(0, 1, 0.1)), now + 5.0)
    assert agent.prev.msg.k == 1
