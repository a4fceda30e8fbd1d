"""The Foxglove channel probe: real channels, a real server on loopback, one real client."""

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("aiohttp")

from swarm_agent.bench import foxglove_channels
from swarm_agent.record.foxglove import TeamChannels


def test_probe_sees_every_channel_it_made_advertised():
    r = foxglove_channels.probe(3)
    assert r["channels"] == len(TeamChannels(raw=False).channels(3))
    assert r["advertised_mb"] > 0.0
    assert r["made_s"] >= 0.0
    assert r["received_s"] > 0.0


def test_robot_channels_leave_the_team_channels_and_the_first_robots():
    full, some = foxglove_channels.probe(50), foxglove_channels.probe(50, robot_channels=2)
    assert some["channels"] == len(TeamChannels(raw=False).channels(2)) < full["channels"]
    assert some["advertised_mb"] < full["advertised_mb"] / 10


def test_a_team_size_out_of_range_is_one_line(capsys):
    assert foxglove_channels.main(["1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --robots must be an integer in [2, 10000], got 1"]
