"""The shape server's reading of the team clock, over a real router on loopback."""

import time

from shape_server.server import ShapeServerConfig, _Server
from swarm_agent.bus import keys, schema
from swarm_agent.bus.session import open_client
from swarm_agent.core import ShapeSchedule

#: Bounded wait for the samples put on the router to reach the server's ring, s.
ARRIVAL_S = 10.0


def _tick(k):
    return schema.encode_tick(schema.TickMsg(k, 0.05 * k, time.time(), 0.05, 5, "lockstep",
                                             False))


def test_every_tick_is_read_a_malformed_one_counted_and_overwritten_ones_counted(router):
    config = ShapeServerConfig(ShapeSchedule(), team="clock", connect=router.endpoint)
    with open_client(router.endpoint) as session:
        server = _Server(config, session)
        pub = router.session.declare_publisher(keys.tick_key("clock"))
        deadline = time.monotonic() + ARRIVAL_S  # put once the server's subscriber is known
        while not pub.matching_status.matching:
            assert time.monotonic() < deadline, "the shape server's subscriber never arrived"
            time.sleep(0.01)
        for k in (0, 1, 2):
            pub.put(_tick(k))
        pub.put(b"\xc1")  # malformed
        pub.put(_tick(10))  # ticks 3-9 never came: as if overwritten
        deadline = time.monotonic() + ARRIVAL_S
        while server._last_k != 10 and time.monotonic() < deadline:
            server.take_ticks()
            time.sleep(0.01)
        assert server._last_k == 10, "tick 10 never reached the shape server"
        assert server.team_time == 0.5
        assert server.robots == 5
        assert server.drops.counts == {"tick": 1}
        assert server.unread.counts == {"tick (ring full)": 7}
        pub.put(_tick(3))  # a world restarted: no gap is counted
        deadline = time.monotonic() + ARRIVAL_S
        while server._last_k != 3 and time.monotonic() < deadline:
            server.take_ticks()
            time.sleep(0.01)
        assert server._last_k == 3
        assert server.unread.counts == {"tick (ring full)": 7}
