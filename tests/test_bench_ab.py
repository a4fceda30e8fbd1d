"""The A/B probe of the control step: an old core and this one, same inputs, one process.

Real processes (``python -m swarm_agent.bench.ab_core``) on real trees: a copy of the
current core gives the same bytes on every input; a copy with one constant changed does not,
so the probe's equality check can fail. Its timings are printed, never asserted.
"""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import swarm_agent

CORE = Path(swarm_agent.__file__).parent / "core"
REPO = CORE.parents[1]


def _probe(tmp_path, *args):
    out = tmp_path / "ab.json"
    res = subprocess.run([sys.executable, "-m", "swarm_agent.bench.ab_core", *args, "--robots", "5",
                          "--duration", "2", "--rounds", "1", "--json", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "outputs differ on" in res.stdout
    return json.loads(out.read_text())


def _tree(tmp_path):
    tree = tmp_path / "old"
    shutil.copytree(CORE, tree / "swarm_agent" / "core", ignore=shutil.ignore_patterns("__pycache__"))
    return tree


def test_a_copy_of_the_core_gives_the_same_bytes(tmp_path):
    rep = _probe(tmp_path, "--tree", str(_tree(tmp_path)))
    assert rep["inputs"] == 7  # 41 steps, every sixth
    assert rep["differing"] == 0
    assert rep["old_us"] > 0
    assert rep["new_us"] > 0
    assert rep["ratio_of_best"] > 0


def test_a_changed_core_is_reported_as_differing(tmp_path):
    tree = _tree(tmp_path)
    kernel = tree / "swarm_agent" / "core" / "kernel.py"
    text = kernel.read_text()
    line = "    frame = (xp.cos(q[2]), xp.sin(q[2]), robot.half_axle)\n"  # G of eq. (2)
    assert text.count(line) == 1
    kernel.write_text(text.replace(line, line.replace("robot.half_axle", "1.5 * robot.half_axle")))
    rep = _probe(tmp_path, "--tree", str(tree))
    assert rep["differing"] > 0


def test_a_git_revision_and_a_bad_one(tmp_path):
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    assert _probe(tmp_path, "HEAD")["differing"] >= 0
    res = subprocess.run([sys.executable, "-m", "swarm_agent.bench.ab_core", "no-such-revision"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode != 0
    assert "cannot extract swarm_agent/core at 'no-such-revision'" in res.stderr
    assert "Traceback" not in res.stderr
