"""The core is pure numpy/scipy: importing it pulls in no messaging, CLI or plotting."""

import subprocess
import sys

import pytest

ADAPTER_MODULES = ("zenoh", "msgpack", "typer", "matplotlib")


@pytest.mark.parametrize("module", ["swarm_agent.core", "swarm_agent.core.controller"])
def test_importing_the_core_pulls_in_no_adapter(module):
    # A fresh interpreter: this test process may have imported anything already.
    code = (
        "import sys\n"
        f"import {module}\n"
        f"loaded = sorted(m for m in {ADAPTER_MODULES!r} if m in sys.modules)\n"
        "print(','.join(loaded))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=False)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", f"{module} imported {res.stdout.strip()}"


def test_the_check_itself_detects_an_adapter():
    # Guard against a vacuous pass: the same probe sees msgpack once it is imported.
    code = "import sys, msgpack\nprint('msgpack' in sys.modules)\n"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=False)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "True"
