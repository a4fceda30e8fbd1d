"""Every command's ``--help`` is clean: no stray spaces, no ``<bool>``, no reST marks.

The whole ``swarm`` command tree is walked from typer's click command, so a command added
later is checked too; the stand-alone entry points run as real processes.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from swarm_agent.cli.main import app

BIN = Path(sys.executable).parent
#: What must not show in a help text, and why.
BAD = [
    (re.compile(r"\S \.(\s|$)|\S ,"), "a space before . or , (a removed default?)"),
    (re.compile(r"<bool>"), "a flag shown with a <bool> value"),
    (re.compile(r"``|:(func|mod|class|meth|attr|data):`"), "literal reStructuredText"),
    (re.compile(r"\[\s*\]|\(\s*\)"), "an empty bracket"),
]


def _commands(cmd, path=()):
    yield path, cmd
    if hasattr(cmd, "commands"):  # a group (typer ships its own click)
        for name, sub in sorted(cmd.commands.items()):
            yield from _commands(sub, (*path, name))


def _problems(text):
    return [f"{why}: {line.strip()!r}" for line in text.splitlines()
            for rx, why in BAD if rx.search(line)]


def test_every_swarm_command_has_a_clean_help():
    root = typer.main.get_command(app)
    runner = CliRunner()
    seen, bad = [], {}
    for path, cmd in _commands(root):
        done = runner.invoke(app, [*path, "--help"], terminal_width=100)
        assert done.exit_code == 0, (path, done.output)
        text = done.output
        seen.append(" ".join(path))
        if problems := _problems(text):
            bad[" ".join(path) or "swarm"] = problems
        for p in cmd.params:  # every option says what it is
            if p.param_type_name == "option" and p.name != "help":
                assert p.help, f"swarm {' '.join(path)} {p.opts[0]} has no help"
    assert not bad, bad
    assert {"run", "sim", "console", "foxglove", "record", "export", "report", "stop",
            "shape set", "fuzzy identify", "deploy certs"} <= set(seen)


@pytest.mark.parametrize("exe", ["world-sim", "shape-server", "swarm-agent"])
def test_entry_points_have_a_clean_help(exe):
    done = subprocess.run([str(BIN / exe), "--help"], capture_output=True, text=True,
                          timeout=60, env={"COLUMNS": "100", "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    assert _problems(done.stdout) == []


def test_a_bad_text_is_caught():  # the checks themselves
    assert _problems("--robots <int> Team size .")
    assert _problems("--quiet <bool> No bar.")
    assert _problems("until ``swarm stop --release``.")
    assert _problems("see :func:`send_stop`")
    assert not _problems("--robots <int> Team size [default: preset's]. Run length, s.")


def test_each_command_module_registers_the_names_the_lazy_entry_routes():
    """``swarm NAME`` builds the app of NAME's module only (cli.main.COMMANDS).

    The names must be those the module registers, and their help the same as in the tree.
    """
    from swarm_agent.cli import main as cli_main

    whole = set(typer.main.get_command(app).commands)
    assert whole == {n for names in cli_main.COMMANDS.values() for n in names}
    runner = CliRunner()
    for mod, names in cli_main.COMMANDS.items():
        part = cli_main.build((mod,))
        assert set(typer.main.get_command(part).commands) == set(names), mod
        for name in names:
            one = runner.invoke(part, [name, "--help"], terminal_width=100)
            assert one.exit_code == 0, (mod, name, one.output)
            assert one.output == runner.invoke(app, [name, "--help"], terminal_width=100).output


def test_swarm_sim_does_not_import_the_bus():
    """A sim's start-up pays for the simulator's imports only (zenoh, the console's are not)."""
    code = ("import sys; sys.argv = ['swarm', 'sim', '--help']\n"
            "from swarm_agent.cli.main import main\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('zenoh', 'swarm_agent.bus.session', 'numpy.ma') "
            "if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]"


def test_quiet_swarm_sim_imports_only_what_it_runs(tmp_path):
    """``swarm sim S2 --quiet --no-figures``: no progress bar, table, figures, k-d tree or numba.

    The peer bench times this command end to end (docs/benchmarks.md, issue 31): rich's
    progress and table, matplotlib, scipy (the k-d tree of teams above 256 robots) and
    numba (``--jit``) are not imported by a run that does not use them.
    """
    out = tmp_path / "run"
    code = ("import sys\n"
            f"sys.argv = ['swarm', 'sim', 'S2', '--duration', '0.5', '--quiet', '--no-figures',"
            f" '--out', {str(out)!r}]\n"
            "from swarm_agent.cli.main import main\n"
            "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
            "print(sorted(m for m in ('rich.progress', 'rich.table', 'matplotlib', 'scipy', "
            "'numba') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, check=False, env={**os.environ, "SWARM_JIT": "0"})
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]"
    assert (out / "summary.json").is_file()
    assert (out / "robot_20.csv").is_file()
