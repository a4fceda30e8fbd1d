"""The layers of the house, checked: the import contract of pyproject.toml holds, and breaks.

The contract (``[tool.importlinter]`` in pyproject.toml, docs/architecture.md "Layers") is
run by ``lint-imports`` from import-linter. These tests run that real tool on the real
tree, and on a copy of the tree with one forbidden import added, so that a contract that
cannot fail would be seen.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("swarm_agent", "world_sim", "shape_server")
LINT = Path(sys.executable).with_name("lint-imports")


def _lint(cwd: Path) -> subprocess.CompletedProcess[str]:
    # PYTHONPATH: the tree in ``cwd`` is the one analysed, not an installed copy.
    env = {**os.environ, "COLUMNS": "300", "PYTHONPATH": str(cwd)}  # COLUMNS: one line a contract
    return subprocess.run([str(LINT), "--no-logo", "--no-cache", "pyproject.toml"], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=300, check=False)


def _copy_tree(dst: Path) -> None:
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, dst / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", dst / "pyproject.toml")


def test_contract_holds_on_the_tree() -> None:
    out = _lint(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout, out.stdout
    assert "BROKEN" not in out.stdout


@pytest.fixture(scope="module")
def clean_copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One copy of the tree for the cases below; each case restores the file it changed."""
    dst = tmp_path_factory.mktemp("tree")
    _copy_tree(dst)
    out = _lint(dst)
    assert out.returncode == 0, out.stdout + out.stderr  # the copy is as clean as the tree
    return dst


@pytest.mark.parametrize(("module", "line", "contract"), [
    # the core importing the bus: a lower layer reaching up
    ("swarm_agent/core/kinematics.py", "import swarm_agent.bus.keys", "layers"),
    # library code importing the CLI
    ("swarm_agent/console/model.py", "import swarm_agent.cli.stop_cmd", "layers"),
    # the world importing the launcher
    ("world_sim/engine.py", "import swarm_agent.launcher", "world_sim never imports"),
    # a circle of two core modules
    ("swarm_agent/core/shapes.py", "import swarm_agent.core.controller", "no import circles"),
    # a circle of two world modules of one layer (the layers allow it, the circle check not)
    ("world_sim/step.py", "import world_sim.engine", "no import circles"),
    # one CLI importing another (the top layer's CLIs are independent)
    ("shape_server/cli.py", "import swarm_agent.cli.main", "layers"),
    # an entry point's helper reaching up into a CLI
    ("swarm_agent/entrypoint.py", "import world_sim.cli", "layers"),
    # the world importing the benchmarks (operations)
    ("world_sim/engine.py", "import swarm_agent.bench.suite", "layers"),
    # the robot's agent importing the world, inside a function (grimp sees it)
    ("swarm_agent/agent/node.py", "def _f():\n    import world_sim.engine", "the agent and the bus"),
])
def test_a_forbidden_import_breaks_the_contract(clean_copy: Path, module: str, line: str,
                                                contract: str) -> None:
    target = clean_copy / module
    text = target.read_text()
    target.write_text(text + f"\n{line}  # noqa: E402, F401\n")
    try:
        out = _lint(clean_copy)
    finally:
        target.write_text(text)
    assert out.returncode != 0, out.stdout
    assert "BROKEN" in out.stdout
    broken = [ln for ln in out.stdout.splitlines() if ln.endswith("BROKEN")]
    assert any(contract in ln for ln in broken), out.stdout


def _layered(config: dict) -> set[str]:
    (layers,) = [c for c in config["tool"]["importlinter"]["contracts"] if c["id"] == "layers"]
    return {m.strip() for layer in layers["layers"] for m in layer.replace("|", ":").split(":")}


def test_every_module_has_a_layer() -> None:
    # The layers contract is not exhaustive by itself (its layers span three packages), so a
    # new top-level module must be given a layer here, not slip past the contract.
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    named = _layered(config)
    found = {f"{pkg}.{p.stem if p.is_file() else p.name}" for pkg in PACKAGES
             for p in (ROOT / pkg).iterdir()
             if (p.suffix == ".py" and p.stem != "__init__") or (p / "__init__.py").is_file()}
    assert found - named == set(), "modules without a layer in pyproject.toml"
    assert named - found == set(), "layers name modules that do not exist"


_CYCLES = """
import sys
import grimp

g = grimp.build_graph("swarm_agent", "world_sim", "shape_server", cache_dir=None)
adj = {m: sorted(g.find_modules_directly_imported_by(m)) for m in sorted(g.modules)}
state: dict[str, int] = {}
def visit(m, path):
    state[m] = 1
    for d in adj[m]:
        if state.get(d) == 1:
            print(" -> ".join([*path[path.index(d):], d]))
            sys.exit(1)
        if d not in state:
            visit(d, [*path, d])
    state[m] = 2
sys.setrecursionlimit(10000)
for m in adj:
    if m not in state:
        visit(m, [m])
print("acyclic", len(adj))
"""


def _cycles(pythonpath: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", _CYCLES], env={**os.environ, "PYTHONPATH": str(pythonpath)},
                          cwd=pythonpath, capture_output=True, text=True, timeout=300, check=False)


def test_the_whole_module_graph_has_no_circle(tmp_path: Path) -> None:
    # Across packages too (swarm_agent <-> world_sim), which acyclic_siblings does not see:
    # the real tree has none, and a copy with one circle added is caught.
    out = _cycles(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.startswith("acyclic"), out.stdout
    _copy_tree(tmp_path)
    target = tmp_path / "world_sim" / "rundir.py"
    target.write_text(target.read_text() + "\ndef _f():\n    import swarm_agent.launcher  # noqa: F401\n")
    out = _cycles(tmp_path)
    assert out.returncode == 1, out.stdout + out.stderr
    assert "world_sim.rundir -> swarm_agent.launcher" in out.stdout, out.stdout
