"""The compose demos in real containers: open and secure profile, to summary.json.

A Docker daemon comes from ``deploy/container-engine.sh`` (a private one where none runs;
.ci/run starts it and builds the image once). Each test generates a 3-robot compose folder
with ``swarm deploy compose --router python``, runs ``docker-compose up --build`` (the
image's layers are cached), checks the containerised run's Table 1 against the in-process
simulation, and that no container or network of the project is left afterwards.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from prockit import SESSION_MARK
from runkit import assert_same_summary, reference

from swarm_agent.bus.session import free_tcp_port
from world_sim.rundir import read_run_dir

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]
ENGINE = ROOT / "deploy" / "container-engine.sh"
SWARM = str(Path(sys.executable).parent / "swarm")
ROBOTS, DURATION = 3, 5.0


def _engine_env():
    """DOCKER_HOST and SWARM_BASE of the engine, or skip (fail in CI) where there is none."""
    if os.geteuid() != 0 or shutil.which("dockerd") is None or shutil.which("docker-compose") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI needs root, docker.io and docker-compose (.ci/run installs them)")
        pytest.skip("needs root, docker.io and docker-compose")
    # The private daemon outlives the session on purpose (`make engine-down` ends it), so it
    # does not carry the session's mark that the leftover-process guard looks for.
    unmarked = {k: v for k, v in os.environ.items() if k != SESSION_MARK}
    up = subprocess.run([str(ENGINE), "up"], capture_output=True, text=True, timeout=120,
                        check=False, env=unmarked)
    assert up.returncode == 0, up.stderr
    env_line = subprocess.run([str(ENGINE), "env"], capture_output=True, text=True,
                              check=True).stdout.strip()
    host = env_line.split("=", 1)[1]
    base = subprocess.run([str(ENGINE), "base"], capture_output=True, text=True, timeout=1800,
                          check=False, env={**os.environ, "DOCKER_HOST": host})
    assert base.returncode == 0, base.stderr
    # vfs copies the image for each new container: on a busy machine that outlasts
    # docker-compose's default 60 s HTTP timeout (seen in `make demo-compose`)
    return {**os.environ, "DOCKER_HOST": host, "SWARM_BASE": base.stdout.strip().splitlines()[-1],
            "COMPOSE_HTTP_TIMEOUT": "600"}


def _left(env, project):
    def ids(*args):
        done = subprocess.run(["docker", *args, "--filter",
                               f"label=com.docker.compose.project={project}", "-q"],
                              capture_output=True, text=True, env=env, check=True, timeout=60)
        return done.stdout.split()

    return {"containers": ids("ps", "-a"), "networks": ids("network", "ls"),
            "volumes": ids("volume", "ls")}


# `up --build` rebuilds the image's last layers when the code changed since `make engine`:
# on a loaded 2-core machine with the vfs driver that alone took over 10 minutes
@pytest.mark.timeout(2400)
@pytest.mark.parametrize("secure", [False, True], ids=["open", "secure"])
def test_compose_demo_runs_to_its_summary_in_containers(secure, tmp_path):
    env = _engine_env()
    team = "csec" if secure else "copen"
    folder = tmp_path / "compose"
    # the router's port on the host's loopback: a free one, since other jobs share this host
    gen = subprocess.run([SWARM, "deploy", "compose", "--robots", str(ROBOTS), "--router",
                          "python", "--duration", repr(DURATION), "--team", team, "--out",
                          str(folder), "--publish", f"127.0.0.1:{free_tcp_port()}",
                          *(["--secure"] if secure else [])],
                         capture_output=True, text=True, check=False, timeout=120)
    assert gen.returncode == 0, gen.stderr
    assert (folder / ".env").read_text().startswith(f"SWARM_UID={os.getuid()}\n")
    if secure:
        certs = subprocess.run([SWARM, "deploy", "certs", "--robots", str(ROBOTS), "--team", team,
                                "--out", str(folder / "certs")], capture_output=True, text=True,
                               check=False, timeout=120)
        assert certs.returncode == 0, certs.stderr
    project = f"nsbtest{team}{os.getpid()}"
    compose = ["docker-compose", "-p", project]
    try:
        up = subprocess.run([*compose, "up", "--build", "--abort-on-container-exit",
                             "--exit-code-from", "world-sim"], cwd=folder, env=env,
                            capture_output=True, text=True, check=False, timeout=1500)
        assert up.returncode == 0, (up.stdout[-4000:], up.stderr[-3000:])
    finally:
        subprocess.run([*compose, "down", "-v", "--remove-orphans", "-t", "5"], cwd=folder,
                       env=env, capture_output=True, check=False, timeout=300)
    assert _left(env, project) == {"containers": [], "networks": [], "volumes": []}
    run = folder / "runs" / f"S2-{team}"
    assert (run / "summary.json").stat().st_uid == os.getuid()  # written as the mount's owner
    summary, _ = read_run_dir(run)
    assert_same_summary(reference("S2", ROBOTS, DURATION, gains="fuzzy"), summary)
    assert summary["distributed"]["missing_commands"] == 0
