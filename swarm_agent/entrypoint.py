"""Helpers shared by the process entry points (agent, world-sim, shape server, launcher)."""

from __future__ import annotations

import logging
import math
import os
import socket
import sys
import threading
from pathlib import Path
from typing import Any, NoReturn

from swarm_agent.config_io import load_config_file, merge_options
from swarm_agent.extras import MissingExtraError

__all__ = [
    "check_cert_dir",
    "check_file",
    "check_listen",
    "check_port",
    "check_seconds",
    "check_writable_dir",
    "fail",
    "options",
    "parse_ids",
    "run_app",
    "setup_logging",
    "watch_parent",
]


def fail(prog: str, message: str, *, code: int = 2) -> NoReturn:
    """Print one error line on stderr and exit (2: bad input, 1: runtime failure)."""
    import typer  # here, not at import: the agent's entry point does not load typer
    from rich.console import Console  # nor rich

    Console(stderr=True, highlight=False, soft_wrap=True).print(
        f"{prog}: error: {message}", markup=False)
    raise typer.Exit(code=code)


def setup_logging(verbose: bool) -> None:
    """Log to stderr: INFO with ``--verbose``, WARNING otherwise."""
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")


def parse_ids(text: str) -> tuple[int, ...]:
    """Parse ``"2,4"`` into ``(2, 4)``.

    Raises
    ------
    ValueError
        If an item is not a non-negative integer.
    """
    try:
        ids = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise ValueError(f"expected comma-separated robot ids such as 2,4; got {text!r}") from None
    if any(i < 0 for i in ids):
        raise ValueError(f"robot ids must be >= 0; got {text!r}")
    return ids


def options(config: Path | None, flags: dict[str, Any], *, allowed: set[str]) -> dict[str, Any]:
    """Merge a config file (``controller`` and ``robot`` tables allowed too) with flags."""
    return merge_options(load_config_file(config), flags,
                         allowed=allowed | {"controller", "robot"})


def watch_parent(pid: int | None, stop: threading.Event) -> None:
    """Set ``stop`` once this process's parent is no longer ``pid`` (the launcher died).

    A daemon thread polls ``os.getppid()`` every 0.5 s; nothing happens for None.
    """
    if pid is None:
        return

    def poll() -> None:
        while not stop.wait(0.5):
            if os.getppid() != pid:
                logging.getLogger(__name__).warning("parent %d is gone; stopping", pid)
                stop.set()

    threading.Thread(target=poll, name="parent-watch", daemon=True).start()


# ----------------------------------------------------------------- checks of the command line
# Each raises ValueError with one line: the flag, what is wrong, what is allowed.


def check_writable_dir(path: Path, flag: str) -> Path:
    """Create ``path`` if needed and check that a file can be made in it."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {p} is a file, not a directory; give a directory to write to")
    try:
        p.mkdir(parents=True, exist_ok=True)
        import tempfile  # here, not at the top: an agent process never writes a directory

        with tempfile.TemporaryFile(dir=p):
            pass
    except OSError as exc:
        raise ValueError(f"{flag} {p} is not a writable directory "
                         f"({exc.strerror or exc}); give a directory you may write to") from None
    return p


def check_file(path: Path, flag: str, what: str = "file") -> Path:
    """Check that ``path`` is an existing regular file that can be read."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{flag} {p} does not exist; give an existing {what}")
    if not p.is_file():
        raise ValueError(f"{flag} {p} is not a file; give a {what}")
    if not os.access(p, os.R_OK):
        raise ValueError(f"{flag} {p} cannot be read; give a readable {what}")
    return p


def check_cert_dir(path: Path, names: list[str], flag: str = "--cert-dir") -> Path:
    """Check a folder of ``swarm deploy certs``: ``ca.pem`` and ``{name}.pem/.key`` for each name."""
    p = Path(path)
    hint = "give the folder written by `swarm deploy certs`"
    if not p.exists():
        raise ValueError(f"{flag} {p} does not exist; {hint}")
    if not p.is_dir():
        raise ValueError(f"{flag} {p} is a file, not a directory; {hint}")
    need = ["ca.pem"] + [f"{n}{ext}" for n in names for ext in (".pem", ".key")]
    missing = [n for n in need if not (p / n).is_file()]
    if missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise ValueError(f"{flag} {p} lacks {', '.join(missing[:3])}{more}; {hint} "
                         "for this team and size")
    return p


def check_port(port: int, flag: str, *, allow_zero: bool = False) -> int:
    """Check a TCP port number: [1, 65535] (or 0, a free one, with ``allow_zero``)."""
    lo = 0 if allow_zero else 1
    if not lo <= port <= 65535:
        raise ValueError(f"{flag} must be a port number in [{lo}, 65535], got {port}")
    return port


def check_listen(host: str, port: int | None, *, host_flag: str, port_flag: str) -> None:
    """Check that ``host`` resolves and, if given, that ``port`` is free on it."""
    try:
        infos = socket.getaddrinfo(host, port or 0, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise ValueError(f"{host_flag} {host!r} does not resolve ({exc}); give an address "
                         "of this machine, e.g. 127.0.0.1 or 0.0.0.0") from None
    if port is None:
        return
    check_port(port, port_flag)
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the router binds
        try:
            s.bind(addr)
        except OSError as exc:
            raise ValueError(f"{port_flag} {port} on {host} is not free ({exc.strerror or exc}); "
                             "choose another port, or leave it out for a free one") from None


def check_seconds(value: float, flag: str, *, lo: float = 0.0, hi: float = 3600.0,
                  lo_open: bool = True) -> float:
    """Check a duration: a finite number in (lo, hi] (or [lo, hi])."""
    if not math.isfinite(value):
        raise ValueError(f"{flag} must be a finite number of seconds in "
                         f"{'(' if lo_open else '['}{lo:g}, {hi:g}], got {value}")
    if (value <= lo if lo_open else value < lo) or value > hi:
        raise ValueError(f"{flag} must be in {'(' if lo_open else '['}{lo:g}, {hi:g}] s, "
                         f"got {value:g}")
    return value


def run_app(app: Any, prog: str, argv: list[str] | None = None) -> NoReturn:
    """Run a typer app; a usage error (a non-number, an unknown option) is one line, exit 2.

    typer's own report is a usage block in a box; here it is ``prog: error: <what is
    wrong> (see prog --help)``. Help, ``--help`` and a command's exit code are unchanged.
    """
    import typer


    command = typer.main.get_command(app)
    try:
        rv = command.main(args=argv, prog_name=prog, standalone_mode=False)
    except MissingExtraError as exc:  # an optional extra is not installed
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except typer.TyperException as exc:  # typer's click: UsageError, BadParameter, ...
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ == "NoArgsIsHelpError":  # `swarm` alone: the help, as before
            print(exc.format_message(), file=sys.stderr)
            raise SystemExit(exc.exit_code) from None
        where = ctx.command_path if ctx is not None else prog
        one = " ".join(exc.format_message().split())
        hint = f" (see {where} --help)" if exc.exit_code == 2 else ""
        print(f"{where}: error: {one}{hint}", file=sys.stderr)
        raise SystemExit(exc.exit_code) from None
    except typer.Abort:
        raise SystemExit(130) from None
    raise SystemExit(rv if isinstance(rv, int) else 0)
