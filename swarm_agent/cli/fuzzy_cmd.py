"""``swarm fuzzy identify``: regenerate the shipped TS rule base."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import typer

from .. import rulebase_io


def _identify(out: Path | None, check: bool, dagger_rounds: int | None = None) -> None:
    from world_sim.identify import DAGGER_ROUNDS, identify


    rounds = DAGGER_ROUNDS if dagger_rounds is None else dagger_rounds
    if check and rounds != DAGGER_ROUNDS:
        typer.echo(f"error: --check compares the default procedure ({DAGGER_ROUNDS} rounds)", err=True)
        raise typer.Exit(2)
    text = rulebase_io.dump_rulebase(identify(dagger_rounds=rounds,
                                  progress=lambda line: typer.echo(line, err=True)))
    shipped = Path(str(resources.files("swarm_agent.core").joinpath("data", rulebase_io.DEFAULT_RULEBASE)))
    if check:
        same = shipped.exists() and shipped.read_text() == text
        typer.echo("rule base matches the shipped file" if same else "rule base DIFFERS from the shipped file")
        raise typer.Exit(0 if same else 1)
    target = out or Path(rulebase_io.DEFAULT_RULEBASE)  # the working directory, never the package
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_suffix(target.suffix + ".tmp")
        tmp.write_text(text)
        tmp.replace(target)
    except OSError as exc:
        typer.echo(f"error: cannot write {target}: {exc}", err=True)
        raise typer.Exit(2) from exc
    typer.echo(f"wrote {target}")


def register(app: typer.Typer) -> None:
    """Attach the ``fuzzy`` command group to ``app``."""
    fuzzy = typer.Typer(rich_markup_mode=None, help="TS fuzzy rule base: identification.", no_args_is_help=True)

    @fuzzy.command("identify")
    def identify_cmd(
        out: Path | None = typer.Option(
            None, "--out", help="Where to write the rule base (default: ./rulebase.json; "
                                "the shipped file is never overwritten unless named here)."),
        check: bool = typer.Option(False, "--check", help="Only compare with the shipped file."),
        dagger_rounds: int | None = typer.Option(
            None, "--dagger-rounds", min=0, max=10,
            help="Rounds of dataset aggregation after the oracle fit (default: the shipped "
                 "procedure's, docs/fuzzy.md)."),
    ) -> None:
        """Regenerate the rule base from the seeded oracle runs (docs/fuzzy.md).

        Prints one line per training run (minutes in all). To replace the shipped file in
        a source checkout, pass --out swarm_agent/core/data/ followed by its name.
        """
        _identify(out, check, dagger_rounds)

    app.add_typer(fuzzy, name="fuzzy")
