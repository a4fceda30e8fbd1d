"""Certificates of the secure profile: a team's router, one team per folder, safe key files.

Real certificates (``swarm deploy certs`` and :mod:`swarm_agent.deploy.certs`), a real
router on loopback, real client sessions. Every wait is bounded and on a message.
"""

import shutil
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh
from cryptography.hazmat.primitives import serialization

from swarm_agent.bus import keys, schema
from swarm_agent.bus.security import TlsFiles, secure_client_config, secure_router
from swarm_agent.deploy.certs import common_name, make_team_certs, read_common_name

SWARM = str(Path(sys.executable).parent / "swarm")
ROOT = Path(__file__).resolve().parents[1]
WAIT_S = 60.0


def _certs(*argv):
    return subprocess.run([SWARM, "deploy", "certs", *argv], capture_output=True, text=True,
                          timeout=60, check=False, stdin=subprocess.DEVNULL)


@pytest.mark.zenoh
def test_another_teams_router_certificate_has_no_right_on_this_team(tmp_path):
    # Two teams under one CA: team "ut" got its certificates from the same ca.key.
    t_dir, u_dir = tmp_path / "tt", tmp_path / "ut"
    make_team_certs(t_dir, team="tt", robots=2)
    u_dir.mkdir()
    for name in ("ca.pem", "ca.key"):
        shutil.copy2(t_dir / name, u_dir / name)
    make_team_certs(u_dir, team="ut", robots=2)
    u_router = TlsFiles.in_dir(u_dir, common_name("router", "ut"))
    assert read_common_name(u_router.cert) == "router.ut"

    seen, cond = [], threading.Condition()

    def on(sample):
        with cond:
            seen.append((str(sample.key_expr), sample.payload.to_bytes()))
            cond.notify_all()

    stop = schema.encode_stop(schema.StopMsg(True, 0.0, "intruder", "forged"))
    with secure_router(TlsFiles.in_dir(t_dir, common_name("router", "tt")), team="tt",
                       robots=2) as router:
        opened = []
        try:
            def open_(files):
                s = zenoh.open(secure_client_config(router.endpoint, files))
                opened.append(s)
                return s

            observer = open_(TlsFiles.in_dir(t_dir, "operator.tt"))
            sub = observer.declare_subscriber("swarm/tt/**", on)
            intruder = open_(u_router)  # connects: same CA
            intruder.put(keys.stop_key("tt"), stop)
            intruder.put(keys.robot_key("tt", 0, "cmd"), b"forged")
            intruder.liveliness().declare_token(keys.alive_key("tt", "agent", 0))
            robot0 = open_(TlsFiles.in_dir(t_dir, "robot-0.tt"))
            robot0.put(keys.robot_key("tt", 0, "diag"), b"marker")  # after the forgeries
            with cond:
                assert cond.wait_for(lambda: any(p == b"marker" for _, p in seen), WAIT_S)
            assert [p for _, p in seen] == [b"marker"]
            # Control: this team's own router certificate (a linked site) may send the stop.
            site = open_(TlsFiles.in_dir(t_dir, common_name("router", "tt")))
            site.put(keys.stop_key("tt"), stop)
            with cond:
                assert cond.wait_for(lambda: any(p == stop for _, p in seen), WAIT_S)
            sub.undeclare()
        finally:
            for s in opened:
                s.close()


def test_deploy_certs_refuses_to_mix_teams_in_one_folder(tmp_path):
    d = tmp_path / "certs"
    assert _certs("--robots", "2", "--team", "tt", "--out", str(d)).returncode == 0
    router_t = sorted(p for p in d.glob("router*.pem"))
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    done = _certs("--robots", "2", "--team", "ut", "--out", str(d), "--overwrite")
    assert done.returncode == 2, done.stdout
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "another team" in done.stderr
    assert "--mix-teams" in done.stderr
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before  # nothing re-issued
    done = _certs("--robots", "2", "--team", "ut", "--out", str(d), "--only", "robot-0.ut")
    assert done.returncode == 2
    assert "another team" in done.stderr
    # Asked for explicitly, the mix is allowed, and each router keeps its own name.
    done = _certs("--robots", "2", "--team", "ut", "--out", str(d), "--mix-teams")
    assert done.returncode == 0, done.stderr
    assert [read_common_name(p) for p in router_t] == ["router.tt"]
    assert read_common_name(d / "router.ut.pem") == "router.ut"
    assert (d / "router.tt.pem").read_bytes() == before["router.tt.pem"]


def test_rotation_replaces_key_files_with_mode_600_and_never_writes_through_a_link(tmp_path):
    d = tmp_path / "certs"
    assert _certs("--robots", "2", "--team", "tt", "--out", str(d)).returncode == 0
    loose = d / "robot-0.tt.key"
    loose.chmod(0o644)
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    linked = d / "robot-1.tt.key"
    linked.unlink()
    linked.symlink_to(victim)
    cert_link = d / "robot-1.tt.pem"
    cert_victim = tmp_path / "victim-cert.txt"
    cert_victim.write_text("also precious")
    cert_link.unlink()
    cert_link.symlink_to(cert_victim)
    for cn in ("robot-0.tt", "robot-1.tt"):
        done = _certs("--robots", "2", "--team", "tt", "--out", str(d), "--only", cn,
                      "--overwrite")
        assert done.returncode == 0, done.stderr
    for key in (loose, linked):
        st = key.lstat()
        assert stat.S_ISREG(st.st_mode), key  # a new file, not the link
        assert stat.S_IMODE(st.st_mode) == 0o600, oct(st.st_mode)
        serialization.load_pem_private_key(key.read_bytes(), password=None)
    assert not cert_link.is_symlink()
    assert read_common_name(cert_link) == "robot-1.tt"
    assert victim.read_text() == "precious"
    assert cert_victim.read_text() == "also precious"
    assert sorted(p.name for p in d.iterdir() if p.name.startswith(".")) == []  # no temp left


def test_ignore_files_exclude_certificate_folders_and_keys():
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs the git checkout")
    paths = ["certs/ca.key", "deploy/lab/certs/robot-0.lab.pem", "site/certs/ca.pem",
             "robot-3.lab.key"]
    done = subprocess.run(["git", "-C", str(ROOT), "check-ignore", "--no-index", *paths],
                          capture_output=True, text=True, check=False, timeout=30)
    assert sorted(done.stdout.split()) == sorted(paths), done.stdout
    docker = {line.strip() for line in (ROOT / ".dockerignore").read_text().splitlines()}
    assert {"**/certs", "**/*.key"} <= docker


def test_session_and_security_import_one_way():
    import ast

    import swarm_agent.bus.security as security
    import swarm_agent.bus.session as session

    def imported(module):
        tree = ast.parse(Path(module.__file__).read_text())
        out = set()
        for node in ast.walk(tree):  # also imports inside functions
            if isinstance(node, ast.ImportFrom):
                out.add(("." * node.level) + (node.module or ""))
            elif isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
        return out

    assert ".security" in imported(session)  # session picks the profile
    assert not {".session", "swarm_agent.bus.session"} & imported(security)
