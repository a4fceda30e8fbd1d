"""The README's companion-command session, copied out of README.md and run as written.

Also: ``swarm run`` says where its team is (stdout and ``endpoint.json``), and ``--run DIR``
rejects bad input with one line.
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from prockit import end_run

from swarm_agent.endpoint import Endpoint, read_endpoint, write_endpoint

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
MARKER = "<!-- readme-session:"


def readme_session() -> str:
    """The ```bash block that follows the marker in README.md, verbatim."""
    text = (ROOT / "README.md").read_text()
    after = text[text.index(MARKER):]
    m = re.search(r"```bash\n(.*?)```", after, flags=re.S)
    assert m is not None, "README.md: no ```bash block after the readme-session marker"
    return m.group(1)


def test_the_readme_session_is_found_and_uses_the_run_directory():
    block = readme_session()
    assert block.splitlines()[0].startswith("swarm run S2 ")
    assert "--run runs/readme" in block
    assert "--connect" not in block


@pytest.mark.slow  # tens of seconds on 2 cores: the slow tier (CI runs it)
@pytest.mark.zenoh
def test_readme_session_runs_as_written(tmp_path):
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}",
           "SWARM_TLS_CA": "", "SWARM_TLS_CERT": "", "SWARM_TLS_KEY": ""}
    proc = subprocess.Popen(["bash", "-e", "-c", readme_session()], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=300)
    finally:  # the launcher tears its team down on SIGTERM; its children watch its pid
        end_run(proc, grace=30.0)
    assert proc.returncode == 0, f"{out[-2000:]}\n{err[-3000:]}"
    run = tmp_path / "runs" / "readme"
    # swarm run said where its team is, before the team started, and wrote it down
    assert re.search(r"^router: tcp/127\.0\.0\.1:\d+$", out, flags=re.M), out
    assert "team: run" in out
    assert "run directory: runs/readme" in out
    where = json.loads((run / "endpoint.json").read_text())
    assert where["team"] == "run"
    assert where["connect"].startswith("tcp/127.0.0.1:")
    assert f"router: {where['router']}" in out
    # the companions reached it through --run alone
    assert '"seq"' in out  # swarm shape set printed the new schedule
    assert "stop engaged on team run: 4 agent(s) acknowledged" in out
    assert "stop released on team run: 4 agent(s) acknowledged" in out
    summary = json.loads((run / "summary.json").read_text())
    assert summary["distributed"]["missing_commands"] >= 0
    report = out[out.rindex("stop released"):]
    assert "readme" in report, report  # swarm report's row of the run


def _swarm(*args, cwd=None):
    return subprocess.run([str(BIN / "swarm"), *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd, check=False)


def test_run_option_rejects_bad_input_with_one_line(tmp_path):
    both = _swarm("stop", "--run", str(tmp_path), "--team", "x")
    assert both.returncode == 2
    assert "not both" in both.stderr
    assert len(both.stderr.strip().splitlines()) == 1
    (tmp_path / "endpoint.json").write_text("{not json")
    bad = _swarm("shape", "set", "--a", "5", "--run", str(tmp_path))
    assert bad.returncode == 2, bad.stderr
    assert "cannot read it" in bad.stderr, bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    # a run whose launcher is gone: exit 1, one line, no attempt to connect
    write_endpoint(tmp_path, Endpoint(connect="tcp/127.0.0.1:9", router="tcp/127.0.0.1:9",
                                      team="run", run_dir=str(tmp_path), pid=2 ** 22 + 12345))
    ended = _swarm("stop", "--run", str(tmp_path), "--wait-s", "0")
    assert ended.returncode == 1, ended.stderr
    assert "has ended" in ended.stderr, ended.stderr
    assert len(ended.stderr.strip().splitlines()) == 1


def test_endpoint_record_round_trips_and_validates(tmp_path):
    e = Endpoint(connect="tls/127.0.0.1:7447", router="tls/0.0.0.0:7447", team="lab",
                 run_dir="runs/x", console="http://127.0.0.1:8080/", cert_dir="runs/x/certs",
                 pid=os.getpid())
    write_endpoint(tmp_path, e)
    assert read_endpoint(tmp_path) == e
    assert e.alive()
    assert e.tls_env()["SWARM_TLS_CERT"].endswith("operator.lab.pem")
    (tmp_path / "endpoint.json").write_text(json.dumps({"connect": "nope", "team": "lab"}))
    with pytest.raises(ValueError, match="endpoint"):
        read_endpoint(tmp_path)
    with pytest.raises(ValueError, match="not found"):
        read_endpoint(tmp_path / "missing")


def _commands_block() -> list[str]:
    """The command lines of the README's "Commands" block (``swarm ...``, ``swarm-agent ...``)."""
    text = (ROOT / "README.md").read_text()
    after = text[text.index("## Commands"):]
    block = re.search(r"```\n(.*?)```", after, flags=re.S)
    assert block is not None, "README.md: no ``` block under ## Commands"
    lines = [ln.split("#", 1)[0].strip() for ln in block.group(1).splitlines()]
    return [ln for ln in lines if ln.startswith(("swarm ", "swarm-agent "))]


def test_every_option_the_readme_commands_name_exists():
    """Each ``--option`` of a README command is one its ``--help`` lists.

    A renamed or missing option is caught here, not by a user.
    """
    lines = _commands_block()
    assert len(lines) > 30
    helps: dict[tuple[str, ...], str] = {}
    missing = []
    for line in lines:
        words = line.split()
        prog, rest = words[0], words[1:]
        sub = []
        for w in rest:  # the subcommand path: the words before the first option or argument
            if w.startswith("-") or "/" in w or "." in w or w[:1].isupper() or w[:1].isdigit():
                break
            sub.append(w)
        key = (prog, *sub)
        if key not in helps:
            r = subprocess.run([str(BIN / prog), *sub, "--help"], capture_output=True,
                               text=True, timeout=120, check=False)
            assert r.returncode == 0, f"{' '.join(key)} --help: {r.stderr[-500:]}"
            helps[key] = r.stdout
        for opt in re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", line):
            if opt not in helps[key]:
                missing.append(f"{line}: {opt}")
    assert missing == []
