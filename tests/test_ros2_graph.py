"""rmw_zenoh's liveliness tokens (the ROS 2 graph) of the ros2 backend.

The expected strings below are written out by hand from rmw_zenoh's
``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp`` (``Entity::Entity``, ``qos_to_keyexpr``,
``mangle_name``; see docs/hardware.md for the commits read). :func:`parse_token` follows
that file's ``Entity::make(keyexpr)``, which is what ``ros2 topic list`` runs on every token.
"""

import threading

import numpy as np
import pytest
import zenoh

from swarm_agent.bus.session import open_client
from world_sim.ros2 import graph, wire
from world_sim.ros2.backend import NODE_NAME, Ros2Backend

TWIST = wire.TYPES["geometry_msgs/msg/Twist"]
ZID = "1f2e3d4c5b6a79880123456789abcdef"


def test_publisher_token_is_rmw_zenohs_format_written_out_by_hand():
    got = graph.endpoint_token("MP", domain=0, zid=ZID, nid=0, eid=1, node=NODE_NAME,
                               topic="/robot0/cmd_vel", type_name="geometry_msgs/msg/Twist")
    want = ("@ros2_lv/0/1f2e3d4c5b6a79880123456789abcdef/0/1/MP/%/%/nsb_world_sim/"
            "%robot0%cmd_vel/geometry_msgs::msg::dds_::Twist_/"
            "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a/"
            "1:2:1,10:,:,:1,,")
    assert got == want
    assert graph.node_token(domain=3, zid=ZID, nid=0, node=NODE_NAME) == (
        f"@ros2_lv/3/{ZID}/0/0/NN/%/%/nsb_world_sim")


def test_tokens_parse_as_rmw_zenoh_parses_them_and_match_the_data_key():
    key = graph.endpoint_token("MS", domain=7, zid=ZID, nid=0, eid=2, node=NODE_NAME,
                               topic="/tb3/odom", type_name="nav_msgs/msg/Odometry",
                               qos=graph.Qos(reliability=graph.BEST_EFFORT, depth=5))
    p = graph.parse_token(key)
    assert p["kind"] == "MS"
    assert p["domain"] == 7
    assert (p["namespace"], p["node"], p["enclave"]) == ("/", NODE_NAME, "/")
    assert p["qos"] == {"reliability": 2, "durability": 2, "history": 1, "depth": 5,
                        "liveliness": 1}
    # the token names the same topic, type and hash as the data key rmw_zenoh publishes on
    data = wire.topic_key("/tb3/odom", "nav_msgs/msg/Odometry", domain=7)
    assert data == f"{p['domain']}/{p['topic'].strip('/')}/{p['type']}/{p['hash']}"
    assert len(key.split("/")) == 13  # KeyexprIndex::TopicQoS + 1


@pytest.mark.parametrize("bad", [
    "@ros2_lx/0/z/0/1/MP/%/%/n/%t/T/H/1:2:1,10:,:,:1,,",        # admin space
    "@ros2_lv/0/z/0/1/XX/%/%/n/%t/T/H/1:2:1,10:,:,:1,,",        # entity kind
    "@ros2_lv/0/z/0/1/MP/%/%/n/%t/T/H",                          # no QoS chunk
    "@ros2_lv/0/z/0/1/MP/%/%/n/%t/T/H/1:2:1",                    # QoS with 3 of 6 fields
    "@ros2_lv/0/z/0/1/MP/%/%/n/%t/T/H/9:2:1,10:,:,:1,,",        # not an rmw reliability
    "@ros2_lv/0/z/0//MP/%/%/n",                                  # an empty part
])
def test_what_rmw_zenoh_would_reject_is_rejected(bad):
    with pytest.raises(ValueError, match=r"\S"):
        graph.parse_token(bad)


def test_token_builders_reject_bad_names():
    with pytest.raises(ValueError, match="topic"):
        graph.endpoint_token("MP", domain=0, zid=ZID, nid=0, eid=1, node=NODE_NAME,
                             topic="robot0/cmd_vel", type_name="geometry_msgs/msg/Twist")
    with pytest.raises(ValueError, match="zid"):
        graph.node_token(domain=0, zid="XYZ", nid=0, node=NODE_NAME)
    with pytest.raises(ValueError, match="domain"):
        graph.node_token(domain=300, zid=ZID, nid=0, node=NODE_NAME)
    with pytest.raises(ValueError, match="depth"):
        graph.Qos(depth=0)


@pytest.mark.zenoh
def test_backend_declares_the_graph_tokens_and_undeclares_them(router):
    """What ``ros2 topic list`` would query: every token under @ros2_lv, over a real router."""
    seen: dict[str, bool] = {}
    changed = threading.Condition()

    def on_token(sample):
        with changed:
            seen[str(sample.key_expr)] = sample.kind == zenoh.SampleKind.PUT
            changed.notify_all()

    sub = router.session.liveliness().declare_subscriber("@ros2_lv/**", on_token, history=True)
    try:
        with open_client(router.endpoint) as session:
            b = Ros2Backend((0, 1), wheel_max_speed=2.2, half_axle=0.165, session=session,
                            options={"domain": "4"})
            try:
                zid = str(session.info.zid())
                with changed:
                    assert changed.wait_for(lambda: sum(seen.values()) == 5, timeout=10), seen
                parsed = [graph.parse_token(k) for k, up in seen.items() if up]
                assert {p["zid"] for p in parsed} == {zid}
                assert sorted(p["kind"] for p in parsed) == ["MP", "MP", "MS", "MS", "NN"]
                topics = {(p["kind"], p["topic"]) for p in parsed if p["kind"] != "NN"}
                assert topics == {("MP", "/robot0/cmd_vel"), ("MP", "/robot1/cmd_vel"),
                                  ("MS", "/robot0/odom"), ("MS", "/robot1/odom")}
                for p in parsed:
                    assert p["domain"] == 4
                cmd_keys = {k for k, _ in b.keys}
                for p in parsed:
                    if p["kind"] == "MP":
                        assert (f"{p['domain']}/{p['topic'].strip('/')}/{p['type']}/"
                                f"{p['hash']}") in cmd_keys
                b.reset(np.zeros((2, 3)))
            finally:
                b.close()
            with changed:
                assert changed.wait_for(lambda: not any(seen.values()), timeout=10), seen
    finally:
        sub.undeclare()


@pytest.mark.zenoh
def test_bridge_format_declares_no_rmw_zenoh_tokens(router):
    with open_client(router.endpoint) as session:
        b = Ros2Backend((0,), wheel_max_speed=2.2, half_axle=0.165, session=session,
                        options={"format": "bridge"})
        try:
            replies = list(router.session.liveliness().get("@ros2_lv/**", timeout=2.0))
            assert [r.ok for r in replies if r.ok is not None] == []
            assert b._tokens == []
        finally:
            b.close()
