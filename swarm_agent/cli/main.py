"""The umbrella ``swarm`` command. Each sub-command lives in its own module."""

from __future__ import annotations

from typing import Any

import typer

from swarm_agent.entrypoint import run_app

from . import (
    bench_cmd,
    console_cmd,
    deploy_cmd,
    foxglove_cmd,
    fuzzy_cmd,
    paper_cmd,
    record_cmd,
    run_cmd,
    shape_cmd,
    sim_cmd,
    stop_cmd,
    sweep_cmd,
)


class _Swarm(typer.Typer):
    """The console script calls ``app()``: run it so that a usage error is one line."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if args or kwargs:
            return super().__call__(*args, **kwargs)
        run_app(self, "swarm")


app = _Swarm(
    name="swarm",
    rich_markup_mode=None,  # plain help: brackets, flags and docstrings print as written
    help="Decentralized NSB formation control of differential-drive robot teams.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
sim_cmd.register(app)
fuzzy_cmd.register(app)
paper_cmd.register(app)
run_cmd.register(app)
shape_cmd.register(app)
stop_cmd.register(app)
console_cmd.register(app)
foxglove_cmd.register(app)
record_cmd.register(app)
deploy_cmd.register(app)
bench_cmd.register(app)
sweep_cmd.register(app)


def main() -> None:
    """Console-script entry point (``swarm``): a usage error is one line, exit 2."""
    run_app(app, "swarm")
