"""The umbrella ``swarm`` command. Each sub-command lives in its own module.

``swarm NAME ...`` imports only the module of ``NAME`` (:data:`COMMANDS`): a command's
start-up does not pay for the imports of the others (``swarm sim`` does not import the bus,
zenoh or the console). ``swarm`` alone, ``swarm --help`` and an unknown name get the
whole tree, :data:`app`.
"""

from __future__ import annotations

import gc
import importlib
import sys
from typing import Any

import typer

from swarm_agent.entrypoint import run_app

#: Command modules, in the order of ``swarm --help``, with the names each registers.
COMMANDS: dict[str, tuple[str, ...]] = {
    "sim_cmd": ("sim", "report"),
    "fuzzy_cmd": ("fuzzy",),
    "paper_cmd": ("paper",),
    "run_cmd": ("run",),
    "shape_cmd": ("shape",),
    "stop_cmd": ("stop",),
    "console_cmd": ("console",),
    "foxglove_cmd": ("foxglove",),
    "record_cmd": ("record", "export", "replay"),
    "deploy_cmd": ("deploy",),
    "bench_cmd": ("bench",),
    "sweep_cmd": ("sweep",),
}
_MODULE_OF = {name: mod for mod, names in COMMANDS.items() for name in names}


class _Swarm(typer.Typer):
    """The console script calls ``app()``: run it so that a usage error is one line."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if args or kwargs:
            return super().__call__(*args, **kwargs)
        run_app(self, "swarm")


def build(modules: tuple[str, ...] | None = None) -> _Swarm:
    """The ``swarm`` app with the commands of ``modules`` (default: all of :data:`COMMANDS`)."""
    new = _Swarm(
        name="swarm",
        rich_markup_mode=None,  # plain help: brackets, flags and docstrings print as written
        help="Decentralized NSB formation control of differential-drive robot teams.",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
    )
    for mod in COMMANDS if modules is None else modules:
        importlib.import_module(f"{__package__}.{mod}").register(new)
    if modules is not None:
        @new.callback()
        def _group() -> None:  # a group even with one command: `swarm NAME ...` as in the tree
            """Decentralized NSB formation control of differential-drive robot teams."""
    return new


def __getattr__(name: str) -> Any:
    """``app``, the whole tree, built on first use (tests, ``python -m``, the docs)."""
    if name == "app":
        whole = build()
        globals()["app"] = whole
        return whole
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main() -> None:
    """Console-script entry point (``swarm``): a usage error is one line, exit 2."""
    mod = _MODULE_OF.get(sys.argv[1]) if len(sys.argv) > 1 else None
    try:
        run_app(build(None if mod is None else (mod,)), "swarm")
    finally:
        # The command is done (its files written and closed): the interpreter's exit then
        # frees every object by reference count, and its last cyclic collections skip the
        # ones alive now. With numba loaded that collection cost 0.2-0.3 s of CPU, a third
        # of a 21-robot `swarm sim --jit` (25 Dec 2026).
        gc.freeze()
