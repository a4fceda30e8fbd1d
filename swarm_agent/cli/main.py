"""The umbrella ``swarm`` command. Each sub-command lives in its own module."""

from __future__ import annotations

import typer

from . import (
    bench_cmd,
    console_cmd,
    deploy_cmd,
    foxglove_cmd,
    fuzzy_cmd,
    record_cmd,
    run_cmd,
    shape_cmd,
    sim_cmd,
    stop_cmd,
)

app = typer.Typer(
    name="swarm",
    rich_markup_mode=None,  # plain help: brackets, flags and docstrings print as written
    help="Decentralized NSB formation control of differential-drive robot teams.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
sim_cmd.register(app)
fuzzy_cmd.register(app)
run_cmd.register(app)
shape_cmd.register(app)
stop_cmd.register(app)
console_cmd.register(app)
foxglove_cmd.register(app)
record_cmd.register(app)
deploy_cmd.register(app)
bench_cmd.register(app)
