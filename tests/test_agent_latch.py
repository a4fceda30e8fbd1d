"""The agent's input latch, with plain calls: no router, no clock, no threads.

Every receive time is given, so each case is deterministic. The cases cover ordering
(reordered and duplicated messages), lockstep completeness, real-time freshness and
staleness, a restarted sender, a lone robot, identity from the key and conflicting
publishers.
"""

import itertools
import logging
import math
import subprocess
import sys

import pytest

from swarm_agent.agent.latch import MAX_CONFLICT_KEYS, Held, InputLatch
from swarm_agent.bus import keys, schema
from swarm_agent.bus.inbound import SourceWatch

TEAM = "latch"
STALE = 0.5


def _state(i, k, *, t=None, reading=None, src=None, seq=None):
    ph = 2 * math.pi * i / 7
    return schema.StateMsg(i, k, 0.05 * k if t is None else t, 1.0,
                           (8 * math.cos(ph), 8 * math.sin(ph), ph + 1.5), (0.1, 0.1), ph,
                           reading, src, seq)


def _key(i, channel="state"):
    return keys.robot_key(TEAM, i, channel)


def _put(latch, i, k, recv, **kw):
    return latch.receive(_key(i), schema.encode_state(_state(i, k, **kw)), recv)


def _sensed(latch, k, recv, *, i=1):
    return latch.receive(_key(i, "sensed"),
                         schema.encode_sensed(schema.SensedMsg(i, k, 0.05 * k, 1.0, None, 5.0)),
                         recv)


def _latch():
    return InputLatch(1, (0, 2), stale_s=STALE)


def test_the_latch_imports_no_zenoh():
    code = ("import sys, swarm_agent.agent.latch, swarm_agent.bus.inbound; "
            "sys.exit(1 if 'zenoh' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0


# ------------------------------------------------------------------ lockstep completeness


def _give(latch, part, k=9):
    if part == "sensed":
        _sensed(latch, k, 0.0)
    else:
        _put(latch, {"own": 1, "prev": 0, "next": 2}[part], k, 0.0)


def test_lockstep_needs_own_both_neighbours_and_the_reading_of_the_same_tick():
    for order in itertools.permutations(["own", "prev", "next", "sensed"]):
        latch = _latch()
        for part in order:
            assert latch.complete() is None, (order, part)
            _give(latch, part)
        got = latch.complete()
        assert got is not None
        assert got.k == 9
        assert got.args[0] == _state(1, 9).q


def test_lockstep_waits_while_one_input_is_of_another_tick():
    latch = _latch()
    _put(latch, 1, 9, 0.0)
    _put(latch, 0, 9, 0.0)
    _put(latch, 2, 8, 0.0)  # next neighbour still at the last tick
    _sensed(latch, 9, 0.0)
    assert latch.complete() is None
    _put(latch, 2, 9, 0.0)
    assert latch.complete().k == 9


def test_the_reading_inside_the_own_state_stands_for_a_sensed_message():
    latch = _latch()
    assert _put(latch, 1, 5, 0.0, reading=schema.Reading((8.3, 1.0), 5.0))
    _put(latch, 0, 5, 0.0)
    _put(latch, 2, 5, 0.0)
    got = latch.complete()
    assert got.args[5] == (8.3, 1.0)


# ------------------------------------------------------------------ ordering


@pytest.mark.parametrize("who", [0, 1, 2])
def test_a_reordered_message_is_dropped_and_counted(who):
    latch = _latch()
    _put(latch, who, 10, 0.0)
    assert not _put(latch, who, 9, 0.1)  # older tick, held data fresh: reordered
    held = {0: latch.prev, 1: latch.own, 2: latch.next}[who]
    assert held.msg.k == 10
    assert latch.counters["reordered"] == 1


def test_a_duplicate_replaces_nothing_and_is_not_a_reorder():
    latch = _latch()
    _put(latch, 0, 10, 0.0)
    _put(latch, 0, 10, 0.2)  # the world-sim re-sent the tick
    assert latch.prev.msg.k == 10
    assert latch.prev.recv == 0.2
    assert latch.counters["reordered"] == 0


def test_a_restarted_sender_is_taken_once_the_held_data_is_stale():
    latch = _latch()
    _put(latch, 0, 500, 0.0)
    _put(latch, 0, 0, STALE * 0.5)  # a new run counting from 0, too soon: reordered
    assert latch.prev.msg.k == 500
    _put(latch, 0, 1, STALE * 1.5)  # the held tick 500 is stale now: the new run is taken
    assert latch.prev.msg.k == 1
    assert latch.counters["reordered"] == 1


def test_new_neighbours_start_empty():
    latch = _latch()
    _put(latch, 0, 3, 0.0)
    _put(latch, 2, 3, 0.0)
    latch.relink((0, 3))
    assert latch.prev is None
    assert latch.next is None
    _put(latch, 2, 4, 0.0)  # no longer a neighbour: ignored
    assert latch.next is None
    _put(latch, 3, 4, 0.0)
    assert latch.next.msg.id == 3


def test_a_lone_robot_is_its_own_neighbour():
    latch = InputLatch(1, (1, 1), stale_s=STALE)
    assert _put(latch, 1, 4, 0.0, reading=schema.Reading(None, 5.0))
    assert latch.prev.msg.id == latch.next.msg.id == 1
    assert latch.complete().k == 4


# ------------------------------------------------------------------ identity from the key


def test_a_body_that_names_another_robot_is_dropped_under_its_key():
    latch = _latch()
    assert not latch.receive(_key(0), schema.encode_state(_state(2, 4)), 0.0)
    assert latch.prev is None
    assert latch.next is None
    assert latch.drops.counts == {"state": 1}
    assert latch.drops.by_source == {"robot/0/state": 1}


@pytest.mark.parametrize("key", ["swarm/latch/robot/01/state", "swarm/latch/robot/+1/state",
                                 "swarm/latch/robot/10000/state", "swarm/latch/robot/ 1/state"])
def test_a_key_whose_id_is_not_canonical_is_dropped(key):
    latch = _latch()
    assert not latch.receive(key, schema.encode_state(_state(1, 4)), 0.0)
    assert latch.own is None
    assert latch.drops.counts == {"key": 1}


def test_a_broken_payload_is_dropped_and_counted():
    latch = _latch()
    for payload in (b"", b"\xc1", schema.encode_tick(schema.TickMsg(1, 0.1, 1.0, 0.1, 3,
                                                                     "lockstep", False))):
        assert not latch.receive(_key(1), payload, 0.0)
    assert latch.drops.by_source == {"robot/1/state": 3}
    assert latch.own is None


# ------------------------------------------------------------------ real time: freshness


def _full(latch, recv, k=10):
    _put(latch, 1, k, recv)
    _put(latch, 0, k, recv)
    _put(latch, 2, k, recv)
    _sensed(latch, k, recv)


def test_fresh_inputs_pass_and_time_runs_on_from_the_own_state():
    latch = _latch()
    _full(latch, 1.0)
    got = latch.fresh(1.2)
    assert got.args[3] is not None
    assert got.args[4] is not None
    assert got.t == pytest.approx(0.05 * 10 + 0.2, abs=1e-12)


def test_a_stale_own_state_means_zero_wheels():
    latch = _latch()
    _full(latch, 1.0)
    got = latch.fresh(1.0 + STALE + 1e-6)
    assert got.args is None
    assert latch.counters["stale_own"] == 1


def test_a_stale_neighbour_is_passed_as_absent():
    latch = _latch()
    _full(latch, 1.0)
    _put(latch, 1, 11, 1.4)  # own state refreshed; the neighbours were not
    got = latch.fresh(1.0 + STALE + 0.01)
    assert got.args[3] is None
    assert got.args[4] is None
    assert got.args[5] is None  # the sensed reading is stale too
    assert latch.counters["stale_prev"] == latch.counters["stale_next"] == 1


def test_a_neighbour_that_lags_the_world_clock_is_passed_as_absent():
    latch = _latch()
    _put(latch, 1, 100, 1.0, t=10.0)
    _put(latch, 0, 80, 1.0, t=10.0 - STALE - 0.01)  # arrived now, but describes the past
    _put(latch, 2, 100, 1.0, t=10.0)
    got = latch.fresh(1.0)
    assert got.args[3] is None
    assert got.args[4] is not None
    assert latch.counters["lagging_prev"] == 1


def test_no_own_state_no_inputs():
    latch = _latch()
    _put(latch, 0, 1, 0.0)
    assert latch.fresh(0.0) is None
    assert latch.complete() is None


# ------------------------------------------------------------------ conflicting publishers


def test_two_live_sources_on_one_key_are_counted():
    latch = _latch()
    for n, src in enumerate(["world", "world", "intruder", "world", "intruder"]):
        _put(latch, 1, 10 + n, 0.1 * n, src=src, seq=n)
    assert latch.counters["conflicts"] == 2
    assert latch.counters["conflict/robot/1/state"] == 2


def test_a_restarted_publisher_is_no_conflict():
    latch = _latch()
    for n in range(3):
        _put(latch, 1, n, 0.1 * n, src="old", seq=n)
    for n in range(3, 10):  # a new session takes the key over, the old one is gone
        _put(latch, 1, n, 0.1 * n, src="new", seq=n - 3)
    assert latch.counters["conflicts"] == 0


def test_a_copied_session_id_is_caught_by_its_count():
    latch = _latch()
    for n, seq in enumerate([1, 2, 3, 1, 4]):  # a second publisher with the same src
        _put(latch, 1, 10 + n, 0.1 * n, src="world", seq=seq)
    assert latch.counters["conflicts"] == 1


def test_a_reordered_message_of_one_publisher_is_no_conflict():
    latch = _latch()
    for n, (k, seq) in enumerate([(1, 1), (3, 3), (2, 2), (4, 4)]):  # a delayed link
        _put(latch, 1, k, 0.01 * n, src="world", seq=seq)
    assert latch.counters["conflicts"] == 0
    assert latch.counters["reordered"] == 1


def test_conflict_counters_stay_bounded():
    latch = _latch()
    for j in range(10):
        for n, src in enumerate(["a", "b", "a"]):
            latch.receive(_key(j), schema.encode_state(_state(j, n, src=src, seq=n)), 0.01 * n)
    named = [c for c in latch.counters if c.startswith("conflict/")]
    assert len(named) == MAX_CONFLICT_KEYS
    assert latch.counters["conflicts"] == 10


def test_an_unstamped_publisher_next_to_a_stamped_one_is_a_conflict():
    latch = _latch()
    _put(latch, 1, 1, 0.0, src="world", seq=1)
    _put(latch, 1, 2, 0.1)  # no src: an old or a forging publisher
    assert latch.counters["conflicts"] == 0
    _put(latch, 1, 3, 0.2, src="world", seq=2)
    assert latch.counters["conflicts"] == 1
    only = _latch()
    for k in range(5):
        _put(only, 1, k, 0.1 * k)  # one unstamped publisher alone: nothing to tell apart
    assert only.counters["conflicts"] == 0


def test_source_watch_forgets_silent_sources():
    w = SourceWatch(logging.getLogger("test"), window_s=1.0)
    assert not w.observe("k", "a", 1, 0.0)
    assert not w.observe("k", "b", 1, 0.5)  # a new source: a take-over so far
    assert not w.observe("k", "a", 2, 5.0)  # a is back, but was silent for 5 s
    assert not w.observe("k", "b", 2, 5.1)  # b too, silent for 4.6 s
    assert w.observe("k", "a", 3, 5.2)  # a again while b is live: two publishers
    assert not w.observe("k", "a", 3, 5.3)  # the same count again: a re-send
    assert w.observe("k", "a", 2, 5.4)  # a count that goes back
    assert w.conflicts == {"k": 2}


def test_held_is_a_plain_pair():
    h = Held("m", 1.5)
    assert h.msg == "m"
    assert h.recv == 1.5


# ------------------------------------------------------------------ real time: newest first


def test_the_newest_valid_message_of_a_ring_is_taken_and_older_ones_are_not_decoded():
    latch = _latch()
    src = "robot/0/state"
    older = [schema.encode_state(_state(0, k)) for k in (3, 4)]
    bad_id = schema.encode_state(_state(5, 6))  # names robot 5 under robot 0's key
    # the newest is broken, the one before names another robot: both dropped and counted,
    # then tick 4 is held and tick 3 is never decoded
    assert latch.receive_newest(0, "state", src, [*older, bad_id, b"\xc1"], 1.0) == 3
    assert latch.prev.msg.k == 4
    assert latch.drops.counts["state"] == 2
    assert latch.drops.by_source[src] == 2
    # a garbled older message behind a valid newest one is neither decoded nor counted
    assert latch.receive_newest(0, "state", src, [b"\xc1", older[1]], 1.1) == 1
    assert latch.drops.counts["state"] == 2
    # nothing valid: every one is dropped and counted, the held data stays
    assert latch.receive_newest(0, "state", src, [b"\xc1", b"\xc2"], 1.2) == 2
    assert latch.drops.counts["state"] == 4
    assert latch.prev.msg.k == 4
    # the own state, newest first as well (the reading rides in it)
    own = [schema.encode_state(_state(1, k, reading=schema.Reading((1.0, 2.0), 5.0)))
           for k in (7, 8)]
    assert latch.receive_newest(1, "state", "robot/1/state", own, 1.3) == 1
    assert latch.own.msg.k == 8
    assert latch.sensed.msg.k == 8
    # a channel an agent does not take is refused whole
    assert latch.receive_newest(0, "cmd", "robot/0/cmd", [b"x"], 1.4) == 0
    assert latch.drops.counts["cmd"] == 1
