"""Deployment files and a multi-router team: compose files, the Dockerfile, two linked routers.

The compose files are checked against the Compose schema shipped by Debian's
docker-compose package (CI installs it in .ci/run) and by ``docker-compose config``. No
container engine runs here (docs/deployment.md), so no container is started.
"""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
import yaml
from prockit import ReadyProcess
from runkit import assert_same_summary, reference

from swarm_agent.bus import keys
from swarm_agent.bus.security import TlsFiles, tls_env
from swarm_agent.bus.session import LivelinessWatch, free_tcp_port, open_client
from swarm_agent.config_io import load_config_file, params_to_dict
from swarm_agent.core import ControllerParams, RobotParams
from swarm_agent.deploy.certs import make_team_certs
from swarm_agent.deploy.compose import compose_document, router_config, write_compose
from swarm_agent.procgroup import ProcessGroup
from world_sim.rundir import read_run_dir

ROOT = Path(__file__).resolve().parents[1]
SWARM = str(Path(sys.executable).parent / "swarm")
SCHEMA = Path("/usr/lib/python3/dist-packages/compose/config/compose_spec.json")
EXAMPLES = {"compose-21": {"secure": False}, "compose-21-secure": {"secure": True}}
WAIT_S = 90.0


def _need(path_or_cmd):
    """Skip where Debian's docker-compose is missing, except in CI (which installs it)."""
    found = shutil.which(path_or_cmd) if "/" not in str(path_or_cmd) else Path(
        path_or_cmd).is_file()
    if not found:
        if os.environ.get("CI") == "true":
            pytest.fail(f"{path_or_cmd} missing: .ci/run installs Debian's docker-compose")
        pytest.skip(f"{path_or_cmd} missing (apt-get install docker-compose)")


# ------------------------------------------------------------------------- compose files


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_checked_in_example_is_what_the_generator_writes(name, tmp_path):
    files = write_compose(tmp_path, robots=21, scenario="S2", env_file=False, **EXAMPLES[name])
    for fname, text in files.items():
        assert (ROOT / "deploy" / name / fname).read_text() == text, (
            f"deploy/{name}/{fname} is stale: run `swarm deploy compose --robots 21"
            f"{' --secure' if EXAMPLES[name]['secure'] else ''} --out deploy/{name}`")


@pytest.mark.parametrize(("secure", "router", "host_network"), [
    (False, "zenohd", False), (True, "zenohd", False), (False, "python", False),
    (True, "python", True)])
def test_compose_file_is_valid_against_the_compose_schema(secure, router, host_network,
                                                          tmp_path):
    _need(SCHEMA)
    write_compose(tmp_path, robots=5, scenario="S3", team="lab", secure=secure, router=router,
                  host_network=host_network)
    doc = yaml.safe_load((tmp_path / "docker-compose.yml").read_text())
    # The file says draft 2019-09 (with a trailing '#' that jsonschema does not recognise).
    validator = jsonschema.Draft201909Validator(json.loads(SCHEMA.read_text()))
    validator.validate(doc)
    bad = {**doc, "services": {**doc["services"], "router": {**doc["services"]["router"],
                                                             "restart": ["always"]}}}
    with pytest.raises(jsonschema.ValidationError):  # the check can fail
        validator.validate(bad)
    _need("docker-compose")
    done = subprocess.run(["docker-compose", "-f", str(tmp_path / "docker-compose.yml"),
                           "config", "-q"], capture_output=True, text=True, timeout=120,
                          check=False, cwd=tmp_path)
    assert done.returncode == 0, done.stderr


def test_compose_services_use_explicit_endpoints_and_their_own_certificates():
    doc = compose_document(robots=4, scenario="S2", team="lab", secure=True)
    svc = doc["services"]
    assert sorted(svc) == sorted(["router", "operator-router", "shape-server", "world-sim",
                                  *(f"agent-{i}" for i in range(4))])
    for name, s in svc.items():
        if name.endswith("router"):
            continue
        cmd = s["command"]
        # the operator's router (its own session table), linked to the public one
        assert cmd[cmd.index("--connect") + 1] == "tls/operator-router:7448"
        cn = s["environment"]["SWARM_TLS_CERT"].removeprefix("/certs/").removesuffix(".pem")
        expect = {"world-sim": "world-sim.lab", "shape-server": "shape-server.lab"}.get(
            name, f"robot-{name.removeprefix('agent-')}.lab")
        assert cn == expect
        keys_mounted = [v for v in s["volumes"] if v.endswith(".key:ro")]
        assert keys_mounted == [f"./certs/{cn}.key:/certs/{cn}.key:ro"]  # only its own key
    conf = router_config(robots=4, team="lab", secure=True, rest=False)
    assert conf["scouting"]["multicast"]["enabled"] is False
    assert conf["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]
    assert conf["access_control"]["default_permission"] == "deny"
    assert "plugins" not in conf  # REST would bypass the access control
    open_conf = router_config(robots=4, team="lab", secure=False, rest=True)
    assert open_conf["plugins"]["rest"]["http_port"] == 8000


def test_deploy_compose_cli_rejects_bad_input(tmp_path):
    done = subprocess.run([SWARM, "deploy", "compose", "--robots", "1", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2
    assert "robots must be in [2, 200]" in done.stderr
    assert not (tmp_path / "docker-compose.yml").exists()


# ------------------------------------------------------------------------- Dockerfile


def _dockerfile_steps():
    text = (ROOT / "deploy" / "Dockerfile").read_text()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    copies = [ln.split()[1:] for ln in lines if ln.startswith("COPY ")]
    runs = [ln[len("RUN "):] for ln in lines if ln.startswith("RUN ")]
    return copies, runs


@pytest.mark.slow
def test_dockerfile_install_steps_work_in_a_clean_venv(tmp_path):
    copies, runs = _dockerfile_steps()
    src = tmp_path / "src"
    src.mkdir()
    for *sources, dest in copies:  # stage exactly the build context the Dockerfile copies
        for s in sources:
            target = src / dest / Path(s).name if dest.endswith("/") else src / dest
            if (ROOT / s).is_dir():
                shutil.copytree(ROOT / s, target, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(ROOT / s, target)
    install = [r for r in runs if "install.sh" in r]
    assert install == ["sh deploy/install.sh /opt/venv /src"], runs
    venv = tmp_path / "venv"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("VIRTUAL_ENV", "PYTHONPATH"))}
    env["PATH"] = "/usr/local/bin:/usr/bin:/bin"
    done = subprocess.run(["sh", "deploy/install.sh", str(venv), str(src)], cwd=src, env=env,
                          capture_output=True, text=True, timeout=1500, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    out = subprocess.run([str(venv / "bin" / "swarm"), "deploy", "compose", "--robots", "3",
                          "--out", str(tmp_path / "c")], capture_output=True, text=True,
                         timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    assert "/src/" not in (venv / "bin" / "swarm").read_text()  # installed, not linked


# ------------------------------------------------------------------------- two routers


@pytest.mark.parametrize("secure", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_two_linked_routers_carry_one_formation(secure, tmp_path, monkeypatch):
    """Site A: router, shape server, agents 0-1. Site B: router linked to A, agents 2-3, world.

    Secure: both routers enforce the access control, and link to each other with their
    ``router`` certificates over mutual TLS.
    """
    team, robots, duration = "sites", 4, 5.0
    pa, pb = free_tcp_port(), free_tcp_port()
    proto = "tls" if secure else "tcp"
    ea, eb = f"{proto}/127.0.0.1:{pa}", f"{proto}/127.0.0.1:{pb}"
    env = {name: None for name in ("shape", "world", *(f"agent-{i}" for i in range(robots)))}
    router_args = []
    if secure:
        certs = tmp_path / "certs"
        make_team_certs(certs, team=team, robots=robots)
        router_args = ["--cert-dir", str(certs), "--team", team, "--robots", str(robots)]
        env = {"shape": f"shape-server.{team}", "world": f"world-sim.{team}",
               **{f"agent-{i}": f"robot-{i}.{team}" for i in range(robots)}}
        env = {k: tls_env(TlsFiles.in_dir(certs, cn)) for k, cn in env.items()}
        for k, v in tls_env(TlsFiles.in_dir(certs, f"operator.{team}")).items():
            monkeypatch.setenv(k, v)  # this process watches as the operator
    routers = []
    try:
        for argv in (["--listen", ea], ["--listen", eb, "--connect", ea]):
            routers.append(ReadyProcess([SWARM, "deploy", "router", *argv, *router_args],
                                        ready="ready zid=", timeout=WAIT_S, grace=10.0))
            assert re.match(r"ready zid=\w+", routers[-1].ready_line)
        tables = params_to_dict(ControllerParams(gains="fuzzy"), RobotParams())
        cfg = {}
        for site, ep in (("a", ea), ("b", eb)):
            cfg[site] = tmp_path / f"{site}.json"
            cfg[site].write_text(json.dumps({"team": team, "connect": ep, **tables}))
        py = [sys.executable, "-m"]
        with ProcessGroup(tmp_path) as group, open_client(eb) as watcher, \
                LivelinessWatch(watcher, keys.alive_wildcard(team)) as watch:
            group.start("shape", [*py, "shape_server.cli", "--scenario", "S2",
                                  "--config", str(cfg["a"])], env["shape"])
            for i in range(robots):
                site = "a" if i < 2 else "b"
                group.start(f"agent-{i}", [*py, "swarm_agent.cli.agent_cmd", "--id", str(i),
                                           "--robots", str(robots), "--config", str(cfg[site])],
                            env[f"agent-{i}"])
            # Watched from site B: site A's tokens arrive through the router link.
            want = [keys.alive_key(team, "shape", 0)]
            want += [keys.alive_key(team, "agent", i) for i in range(robots)]
            watch.wait_for(want, timeout=WAIT_S,
                           abort=lambda: str(group.exited()) if group.exited() else None)
            out = tmp_path / "run"
            world = group.start("world", [*py, "world_sim.cli", "--scenario", "S2", "--robots",
                                          str(robots), "--duration", repr(duration), "--out",
                                          str(out), "--no-figures", "--config", str(cfg["b"])],
                                env["world"])
            assert world.wait(timeout=300) == 0, group.tail("world")
        summary, _ = read_run_dir(out)
        assert_same_summary(reference("S2", robots, duration, gains="fuzzy"), summary)
        assert summary["distributed"]["missing_commands"] == 0
    finally:
        for router in routers:
            router.close()


# ------------------------------------------------------------------------- systemd units


def test_systemd_units_verify_with_this_installation(tmp_path):
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed (Debian package systemd)")
    bindir = str(Path(sys.executable).parent)
    for unit in ("swarm-agent@.service", "swarm-router.service",
                 "swarm-operator-router.service"):
        text = (ROOT / "deploy" / "systemd" / unit).read_text()
        (tmp_path / unit).write_text(text.replace("/opt/nsb-swarm/venv/bin", bindir))
    units = [str(tmp_path / "swarm-agent@3.service"), str(tmp_path / "swarm-router.service"),
             str(tmp_path / "swarm-operator-router.service")]
    (tmp_path / "swarm-agent@3.service").symlink_to(tmp_path / "swarm-agent@.service")
    done = subprocess.run([analyze, "verify", "--man=no", *units], capture_output=True,
                          text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    broken = tmp_path / "broken" / "swarm-router.service"
    broken.parent.mkdir()
    broken.write_text((tmp_path / "swarm-router.service").read_text().replace(bindir, "/nope"))
    bad = subprocess.run([analyze, "verify", "--man=no", str(broken)], capture_output=True,
                         text=True, timeout=120, check=False)
    assert bad.returncode != 0  # the check can fail
    team = load_config_file(ROOT / "deploy" / "systemd" / "team.toml")
    assert keys.validate_team(team["team"])
    assert team["connect"].startswith("tls/")
