"""Fuzz every subscriber of a running team through the real router.

Three generators per channel: raw random bytes (numpy, seeded), and mutations of a valid
message drawn by hypothesis and, faster and in bulk, by a seeded numpy mutator: deleted
and added fields, wrong types, NaN and infinities, huge numbers, negative radii, m <= 0,
unknown schema versions, truncated and oversized payloads. The fast tier sends about 600
messages per channel, the slow tier at least 10,000. The run must finish, every process
must survive, every wheel speed the world applied must be finite and within the limit,
and the drops must be counted.
"""

import json
import math
import os
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from faultkit import Recorder, Team, write_figures
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from prockit import wait_until

from swarm_agent.bus import keys, membership, schema
from swarm_agent.bus.session import LivelinessWatch, embedded_router, open_client
from swarm_agent.core import RobotParams, get_scenario
from swarm_agent.core.roster import make_roster

pytestmark = pytest.mark.zenoh

N = 3
TEAM = "fuzz"


def _templates():
    """A valid payload (as a dict) for every fuzzed channel."""
    sched = get_scenario("S2").schedule
    enc = {
        "state": schema.encode_state(schema.StateMsg(0, 5, 0.5, 1.0, (1.0, 2.0, 0.1), (0.1, 0.2),
                                                     0.0)),
        "sensed": schema.encode_sensed(schema.SensedMsg(0, 5, 0.5, 1.0, (1.0, 1.0), 5.0)),
        "cmd": schema.encode_cmd(schema.CmdMsg(0, 5, 0.5, 1.0, (0.5, 0.5), 0, None)),
        "diag": schema.encode_health(schema.HealthMsg(0, "agent", 1.0, "ab", "realtime",
                                                      {"state": 1}, {"commands": 1},
                                                      {"step_p50_ms": 1.0})),
        "shape": schema.encode_shape(schema.ShapeMsg(3, 1.0, sched)),
        "stop": schema.encode_stop(schema.StopMsg(False, 1.0, "fuzz", "fuzz")),
        "roster": membership.encode_roster(membership.RosterMsg(
            7, 5, 0.5, 1.0, make_roster(N, range(N)))),
        "tick": schema.encode_tick(schema.TickMsg(5, 0.5, 1.0, 0.1, N, "realtime", False)),
        "shape/set": schema.encode_shape_set(schema.ShapeSetRequest(5.0, 6.0, 1.0, None, 3.0)),
    }
    return {k: msgpack.unpackb(v) for k, v in enc.items()}


TEMPLATES = _templates()
CHANNELS = tuple(TEMPLATES)
ROBOT_CHANNELS = ("state", "sensed", "cmd", "diag")

_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.floats(min_value=-1e6, max_value=0.0),
    st.integers(min_value=-(2**63), max_value=2**64 - 1), st.sampled_from([0, -1, 10**18]),
    st.text(max_size=80), st.binary(max_size=80), st.none(), st.booleans(),
    st.lists(st.floats(allow_nan=True), max_size=5), st.dictionaries(st.text(max_size=3),
                                                                     st.integers(), max_size=4),
)


@st.composite
def mutated(draw, channel):
    """A payload derived from the channel's valid template by random mutations."""
    d = json.loads(json.dumps(TEMPLATES[channel]))  # deep copy
    for _ in range(draw(st.integers(0, 4))):
        op = draw(st.sampled_from(["set", "delete", "add", "version", "nested"]))
        fields = sorted(d)
        if op == "set" and fields:
            d[draw(st.sampled_from(fields))] = draw(_values)
        elif op == "delete" and fields:
            d.pop(draw(st.sampled_from(fields)))
        elif op == "add":
            d[draw(st.text(max_size=10))] = draw(_values)
        elif op == "version":
            d["v"] = draw(st.one_of(st.integers(-5, 10), st.floats(), st.text(max_size=3)))
        elif op == "nested":
            inner = d.get("schedule") if isinstance(d.get("schedule"), dict) else d
            if inner:
                key = draw(st.sampled_from(sorted(inner)))
                inner[key] = draw(st.one_of(st.floats(-1e3, 0.0), st.floats(), _values))
    try:
        payload = msgpack.packb(d, use_bin_type=True)
    except (TypeError, ValueError, OverflowError):
        payload = b"\x81\xa1v\x01"
    cut = draw(st.one_of(st.none(), st.integers(0, max(0, len(payload) - 1))))
    if cut is not None:
        payload = payload[:cut]
    if draw(st.integers(0, 50)) == 0:
        payload += b"\x00" * 5000  # oversized
    return payload


_NASTY = [math.nan, math.inf, -math.inf, 1e308, -1e308, 0, 0.0, -1, -1e-9, 2**63 - 1, -(2**63),
          2**64 - 1, "", "x" * 100, None, True, False, [], [math.nan, 1.0], {}, {"a": 1},
          b"\x00", -0.5, 5e-324, "realtime", [1, 2, 3]]


def _mutated_np(rng, channel):
    """The same mutations as :func:`mutated`, drawn with numpy (hypothesis is slow here)."""
    d = json.loads(json.dumps(TEMPLATES[channel]))

    def value():
        if rng.random() < 0.3:
            return float(rng.normal() * 10.0 ** rng.integers(-3, 12))
        return _NASTY[int(rng.integers(len(_NASTY)))]

    for _ in range(int(rng.integers(1, 5))):
        op = int(rng.integers(5))
        fields = sorted(d)
        if op == 0 and fields:
            d[fields[int(rng.integers(len(fields)))]] = value()
        elif op == 1 and fields:
            d.pop(fields[int(rng.integers(len(fields)))])
        elif op == 2:
            d[f"k{int(rng.integers(100))}"] = value()
        elif op == 3:
            d["v"] = [0, 2, -1, 1.0, "1", None, 99][int(rng.integers(7))]
        else:
            inner = d.get("schedule") if isinstance(d.get("schedule"), dict) else d
            if inner:
                keys_ = sorted(inner)
                inner[keys_[int(rng.integers(len(keys_)))]] = (
                    -float(rng.exponential(5.0)) if rng.random() < 0.5 else value())
    try:
        payload = msgpack.packb(d, use_bin_type=True)
    except (TypeError, ValueError, OverflowError):
        payload = b"\x81\xa1v\x01"
    if rng.random() < 0.2:
        payload = payload[:int(rng.integers(0, len(payload)))]
    return payload


def _raw(rng):
    kind = rng.integers(0, 4)
    if kind == 0:
        return rng.bytes(int(rng.integers(0, 64)))
    if kind == 1:  # a map header, then noise: gets past the first byte of msgpack
        return bytes([0x80 | int(rng.integers(0, 16))]) + rng.bytes(int(rng.integers(0, 200)))
    if kind == 2:
        return rng.bytes(int(rng.integers(4000, 6000)))
    return bytes([0xDE, 0xFF, 0xFF]) + rng.bytes(int(rng.integers(0, 50)))  # huge map claim


def _key(channel, i):
    if channel in ROBOT_CHANNELS:
        return keys.robot_key(TEAM, i, channel)
    return {"shape": keys.shape_key(TEAM), "stop": keys.stop_key(TEAM),
            "roster": membership.roster_key(TEAM), "tick": keys.tick_key(TEAM),
            "shape/set": keys.shape_set_key(TEAM)}[channel]


def _fuzz(tmp_path, per_channel, examples, duration):
    sent = dict.fromkeys(CHANNELS, 0)
    with embedded_router() as router, LivelinessWatch(router.session, "swarm/**") as watch:
        team = Team(router.endpoint, tmp_path, team=TEAM, scenario="S2", robots=N, mode="realtime")
        rec = Recorder(router.session, TEAM)
        try:
            team.start(watch)
            proc = team.start_world(tmp_path / "run", duration=duration)
            wait_until(lambda: rec.team_time() >= 1.0, timeout=120, what="the run to start")
            rng = np.random.default_rng(20251214)
            started = time.monotonic()
            with open_client(router.endpoint) as s:
                def send(channel, payload, i):
                    if channel == "shape/set":
                        for _ in s.get(_key(channel, 0), payload=payload, timeout=2.0):
                            pass
                    else:
                        s.put(_key(channel, i), payload)
                    sent[channel] += 1

                for j in range(per_channel):
                    for channel in CHANNELS:
                        send(channel, _raw(rng), j % (N + 1))  # id N: not in the team
                        send(channel, _mutated_np(rng, channel), (j + 1) % (N + 1))

                @settings(max_examples=examples, deadline=None, database=None,
                          phases=[Phase.generate], suppress_health_check=list(HealthCheck))
                @given(st.tuples(*(mutated(c) for c in CHANNELS)), st.integers(0, N))
                def structured(payloads, i):
                    for channel, payload in zip(CHANNELS, payloads, strict=True):
                        send(channel, payload, i)

                structured()
            fuzz_s = time.monotonic() - started
            alive = {keys.alive_key(TEAM, "agent", i) for i in range(N)}
            alive.add(keys.alive_key(TEAM, "shape", 0))
            still = alive <= watch.alive()
            summary, logs = team.finish_world(proc, tmp_path / "run", timeout=duration + 300)
            exited = team.group.exited()
        finally:
            rec.close()
            team.group.stop()
    return sent, summary, logs, exited, still, fuzz_s, team.dir


def _check(tmp_path, per_channel, examples, duration, label):
    sent, summary, logs, exited, still, fuzz_s, logdir = _fuzz(tmp_path, per_channel, examples,
                                                               duration)
    assert exited == {"world": 0}  # nobody crashed
    assert still  # and every token was still there after the fuzzing
    limit = RobotParams().wheel_max_speed
    wheels = np.concatenate([np.column_stack([g["vL"], g["vR"]]) for g in logs])
    assert np.isfinite(wheels).all()
    assert np.abs(wheels).max() <= limit  # no unsafe command reached a wheel
    d = summary["distributed"]
    for channel in ("cmd", "diag", "shape", "stop"):
        assert d["world_drops"].get(channel, 0) > 0, channel
    agent_drops = {ch: sum(h["drops"].get(ch, 0) for h in d["agent_health"].values())
                   for ch in ("state", "sensed", "shape", "stop", "roster")}
    for channel, count in agent_drops.items():
        assert count > 0, channel
    for name in [f"agent-{i}" for i in range(N)] + ["shape", "world"]:
        text = (logdir / f"{name}.log").read_text()
        assert "Traceback" not in text, name
        lines = sum("dropped" in line for line in text.splitlines())
        # at most one line per channel every 5 s (the agent has 5 fuzzed channels, world 4)
        assert lines <= 6 * (fuzz_s / 5.0 + 2), (name, lines)
    total = sum(sent.values())
    assert min(sent.values()) >= 2 * per_channel + examples
    figures = {"fuzz": label, "messages_per_channel": sent, "hypothesis_examples": examples, "messages_total": total,
               "fuzz_seconds": round(fuzz_s, 1), "crashes": 0, "unsafe_commands": 0,
               "world_drops": d["world_drops"], "agent_drops": agent_drops,
               "max_abs_wheel_m_s": float(np.abs(wheels).max())}
    print("FIGURES", figures)
    dest = os.environ.get("FAULT_FIGURES")
    if dest:
        write_figures(Path(dest), figures)
    assert math.isfinite(fuzz_s)


def test_fuzz_every_subscriber_briefly(tmp_path):
    _check(tmp_path, per_channel=300, examples=40, duration=15.0, label="fast tier")


@pytest.mark.slow
def test_fuzz_every_subscriber_10000_per_channel(tmp_path):
    # 5,000 raw + 5,000 numpy mutations + 600 hypothesis examples = 10,600 per channel
    _check(tmp_path, per_channel=5000, examples=600, duration=100.0, label="slow tier")
