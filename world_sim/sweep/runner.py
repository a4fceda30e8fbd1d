"""Run a sweep's cells on ``dask.distributed``; collect one results table.

The sweep directory holds::

    cells/<key>.json      one finished cell (settings and figures), written atomically
    results.csv           one row per cell of the spec, in spec order (always)
    results.parquet       the same table (when pyarrow is installed)
    box_<figure>.png      box plots over seeds (world_sim.sweep.plots)

A cell whose ``cells/<key>.json`` says ``ok`` is skipped on the next run of the same spec
(resume). A failed cell is recorded with its error and run again next time. The client
writes every file: workers only compute, so a remote cluster needs no shared file system.
"""

from __future__ import annotations

import csv
import json
import os
import secrets
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm_agent.core import TABLE1_KEYS

from .cell import CONVERGE_KEYS, RESULT_KEYS, run_cell
from .plots import write_box_plots
from .spec import Cell, SweepSpec

__all__ = ["COLUMNS", "SweepReport", "load_results", "run_sweep", "write_results"]

#: Columns of the results table.
COLUMNS = ("key", "scenario", "start", "backend", "robots", "controller", "variant", "impairment",
           "seed", "duration_s", "dt_s", "status", "error", *TABLE1_KEYS, *RESULT_KEYS,
           *CONVERGE_KEYS, "wall_s", "worker")


@dataclass(frozen=True)
class SweepReport:
    """What a sweep did: cells run now, skipped (finished before) and failed."""

    total: int
    ran: int
    skipped: int
    failed: int
    out: Path
    table: Path


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _finished(out: Path) -> dict[str, dict[str, Any]]:
    """Cells recorded in ``out/cells`` (unreadable files are ignored: they are run again)."""
    found: dict[str, dict[str, Any]] = {}
    for p in (out / "cells").glob("*.json"):
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(data, dict) and data.get("key") == p.stem:
            found[p.stem] = data
    return found


def _client(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    from dask.distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s"), None
    cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                           processes=True, dashboard_address=":0")
    return Client(cluster), cluster


def run_sweep(
    spec: SweepSpec, out: Path, *, scheduler: str | None = None, workers: int | None = None,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
    plots: bool = True,
) -> SweepReport:
    """Run every unfinished cell of ``spec`` and write the results table.

    Parameters
    ----------
    spec : SweepSpec
        The checked grid.
    out : Path
        Sweep directory (created).
    scheduler : str, optional
        Address of a running ``dask scheduler`` (``tcp://HOST:8786``); default a local
        cluster of ``workers`` processes (one thread each).
    workers : int, optional
        Local cluster size; default all cores.
    progress : callable, optional
        ``progress(done, total, row)`` after each cell.
    plots : bool
        Draw the box plots.

    Returns
    -------
    SweepReport
    """
    out = Path(out)
    (out / "cells").mkdir(parents=True, exist_ok=True)
    done = {k: v for k, v in _finished(out).items() if v.get("status") == "ok"}
    # Seed by seed: a sweep stopped halfway has every other axis at the same seeds.
    order = {s: i for i, s in enumerate(dict.fromkeys(c.seed for c in spec.cells))}
    todo = sorted((c for c in spec.cells if c.key not in done), key=lambda c: order[c.seed])
    ran = failed = 0
    if todo:
        from dask.distributed import as_completed

        client, cluster = _client(scheduler, workers)
        try:
            futures = {client.submit(run_cell, c.to_dict(), key=f"cell-{c.key}", pure=False): c
                       for c in todo}
            for fut in as_completed(futures):
                cell = futures[fut]
                try:
                    row = fut.result()
                except Exception as exc:  # the worker died, or the task could not run
                    row = {"key": cell.key, "status": "failed", "worker": None, "wall_s": None,
                           "error": f"{type(exc).__name__}: {exc}"}
                row = {**_settings(cell), **row}
                _write_atomic(out / "cells" / f"{cell.key}.json",
                              json.dumps(row, indent=1, allow_nan=False) + "\n")
                ran += 1
                failed += row["status"] != "ok"
                if progress is not None:
                    progress(len(done) + ran, len(spec.cells), row)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    rows = table_rows(spec.cells, _finished(out))
    table = write_results(out, rows)
    if plots:
        write_box_plots(out, rows)
    return SweepReport(total=len(spec.cells), ran=ran, skipped=len(spec.cells) - len(todo),
                       failed=failed, out=out, table=table)


def _settings(cell: Cell) -> dict[str, Any]:
    return {"scenario": cell.scenario, "start": cell.start, "backend": cell.backend,
            "robots": cell.robots, "controller": cell.controller, "variant": cell.variant,
            "impairment": cell.impair_variant, "seed": cell.seed, "duration_s": cell.duration,
            "dt_s": cell.dt, "params": cell.params, "impair": cell.impair}


def table_rows(cells: Iterable[Cell], found: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per cell of the spec (labels from the spec; ``missing`` where not run)."""
    rows = []
    for c in cells:
        rec = found.get(c.key, {"status": "missing"})
        row = {k: rec.get(k) for k in COLUMNS}
        row.update(_settings(c), key=c.key)
        row.pop("params")
        row.pop("impair")
        rows.append(row)
    return rows


def write_results(out: Path, rows: list[dict[str, Any]]) -> Path:
    """Write ``results.csv`` (and ``results.parquet`` with pyarrow); return the main table."""
    csv_path = out / "results.csv"
    tmp = csv_path.with_name(f".results.{os.getpid()}.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: "" if r.get(k) is None else r[k] for k in COLUMNS})
    os.replace(tmp, csv_path)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return csv_path
    table = pa.Table.from_pylist([{k: r.get(k) for k in COLUMNS} for r in rows],
                                 schema=_schema(pa))
    path = out / "results.parquet"
    tmp = path.with_name(f".results.{os.getpid()}.parquet.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return path


def _schema(pa: Any) -> Any:
    types = {"robots": pa.int64(), "seed": pa.int64(), "saturation_events": pa.int64(),
             "gain_bound_events": pa.int64(), "collisions": pa.int64(),
             "converged": pa.bool_()}
    strings = _TEXT
    return pa.schema([(k, pa.string() if k in strings else types.get(k, pa.float64()))
                      for k in COLUMNS])


def load_results(out: Path) -> list[dict[str, Any]]:
    """Read ``results.csv`` of a sweep directory back (numbers as floats, empty as None)."""
    with (Path(out) / "results.csv").open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return [{k: _cell_value(k, v) for k, v in r.items()} for r in rows]


_TEXT = ("key", "scenario", "start", "backend", "controller", "variant", "impairment", "status",
         "error", "worker")


def _cell_value(key: str, text: str) -> Any:
    """One CSV field back.

    Text columns as text, ``converged`` as a bool, numbers as floats, empty as None.
    """
    if key in _TEXT:
        return text
    if text == "":
        return None
    if key == "converged":
        return text == "True"
    return float(text)
