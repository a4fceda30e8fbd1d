"""docs/foxglove-layout.json: the generated layout, and its fields are declared ones.

The file is built with foxglove-sdk's layout types; every plotted path must name a field
that a channel's schema declares.
"""

import json
import re
from pathlib import Path

from swarm_agent.record.foxglove import JSON_SCHEMAS
from swarm_agent.record.layout import layout_json

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json"
TOPIC_SCHEMA = {"metrics": "swarm.TeamMetrics", "slot_error": "swarm.SlotError",
                "wheels": "swarm.Wheels", "tasks": "swarm.TaskActivity", "gains": "swarm.Gains"}


def _panels(node):
    if isinstance(node, dict):
        if node.get("type") == "panel":
            yield node
        for v in node.values():
            yield from _panels(v)
    elif isinstance(node, list):
        for v in node:
            yield from _panels(v)


def test_the_docs_layout_is_the_generated_one():
    assert LAYOUT.read_text() == layout_json(), (
        "stale: python -m swarm_agent.record.layout > docs/foxglove-layout.json")


def test_every_plotted_path_is_a_declared_field_and_the_scene_is_in_world():
    panels = list(_panels(json.loads(LAYOUT.read_text())))
    scene = [p for p in panels if p["panelType"] == "ThreeDee"]
    assert len(scene) == 1
    assert scene[0]["config"]["fixedFrame"] == "world"
    assert "/team/scene" in scene[0]["config"]["topics"]
    paths = [s["value"] for p in panels if p["panelType"] == "Plot"
             for s in p["config"]["paths"]]
    assert len(paths) > 20
    for path in paths:
        m = re.fullmatch(r"/(?:team|robot/\d+)/(\w+)\.(\w+)", path)
        assert m is not None, path
        props = JSON_SCHEMAS[TOPIC_SCHEMA[m.group(1)]]["properties"]
        assert m.group(2) in props, path
