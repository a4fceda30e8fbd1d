"""``swarm fuzzy identify``: regenerate the shipped TS rule base."""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

import typer

from .. import rulebase_io

#: ``--check``: largest difference of any number allowed against the shipped file (the
#: shipped coefficients are of order 1; BLAS rounding across CPUs is about 1e-9 here).
CHECK_TOLERANCE = 1e-7


def _largest_difference(a: Any, b: Any) -> float | None:
    """Largest absolute difference of the numbers of two JSON trees.

    None where the trees differ otherwise (keys, lengths, strings).
    """
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return None
        parts = [_largest_difference(a[k], b[k]) for k in a]
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return None
        parts = [_largest_difference(x, y) for x, y in zip(a, b, strict=True)]
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        d = abs(float(a) - float(b))
        return d if math.isfinite(d) else None
    else:
        return 0.0 if a == b else None
    if any(p is None for p in parts):
        return None
    return max((p for p in parts if p is not None), default=0.0)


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
        if not shipped.exists():
            typer.echo("rule base DIFFERS from the shipped file (no shipped file)")
            raise typer.Exit(1)
        if shipped.read_text() == text:
            typer.echo("rule base matches the shipped file, bit for bit")
            raise typer.Exit(0)
        # The ridge fits go through BLAS, whose rounding depends on the CPU's vector kernels:
        # on another CPU the same procedure agrees to rounding, not to the bit.
        worst = _largest_difference(json.loads(shipped.read_text()), json.loads(text))
        if worst is not None and worst <= CHECK_TOLERANCE:
            typer.echo(f"rule base matches the shipped file to rounding (largest difference "
                       f"{worst:.1e}, within {CHECK_TOLERANCE:.0e})")
            raise typer.Exit(0)
        why = "other structure" if worst is None else f"largest difference {worst:.1e}"
        typer.echo(f"rule base DIFFERS from the shipped file ({why})")
        raise typer.Exit(1)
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
