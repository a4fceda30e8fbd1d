"""Run directories: the logs (per-robot CSV, or one Parquet file), figures and ``summary.json``.

Layout of a run directory::

    robot_00.csv ... robot_NN.csv   one row per sample, columns LOG_COLUMNS (SI units);
                                    teams up to world_sim.columnar.CSV_MAX_ROBOTS
    log.parquet                     larger teams instead: one columnar file, written as the
                                    run goes (world_sim.columnar); `swarm export --csv`
                                    turns it into the CSV files
    *.png, formation.gif            figures (world_sim.figures; no GIF for a Parquet run)
    summary.json                    written last, atomically: its presence marks a
                                    complete run
"""

from __future__ import annotations

import json
import os
import re
import secrets
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core import RobotParams, ShapeSchedule

from .columnar import CSV_HEADER, LOG_COLUMNS, LOG_NAME, ChunkedLog, csv_rows
from .engine import TeamLog
from .summary import ACTIVITY_THRESHOLD

__all__ = [
    "GIF_NAME",
    "LOG_COLUMNS",
    "SUMMARY_NAME",
    "code_version",
    "existing_run",
    "read_run_dir",
    "read_summary",
    "stack_columns",
    "write_run_dir",
]

SUMMARY_NAME = "summary.json"
GIF_NAME = "formation.gif"
_LOG_RE = re.compile(r"robot_(\d+)\.csv")

def existing_run(out: Path) -> str | None:
    """Describe the run already in ``out`` (a summary or robot logs), or None if there is none."""
    out = Path(out)
    if not out.is_dir():
        return None
    found = [SUMMARY_NAME] if (out / SUMMARY_NAME).exists() else []
    logs = sum(1 for p in out.glob("robot_*.csv") if _LOG_RE.fullmatch(p.name))
    if logs:
        found.append(f"{logs} robot log(s)")
    if (out / LOG_NAME).exists():
        found.append(LOG_NAME)
    return ", ".join(found) or None


def code_version() -> str:
    """Return the package version and ``git describe --always --dirty``, or 'unknown'."""
    try:
        version = metadata.version("nsb-swarm")
    except metadata.PackageNotFoundError:
        version = "unknown"
    try:
        done = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=Path(__file__).resolve().parent, capture_output=True, text=True, timeout=10,
            check=True,
        )
        describe = done.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        describe = "unknown"
    return f"nsb-swarm {version}, git {describe}"


def robot_table(log: TeamLog, i: int, rows: slice = slice(None)) -> NDArray[np.float64]:
    """Robot ``i``'s log rows (columns :data:`LOG_COLUMNS`), all or a slice of samples."""
    r = rows
    acts = np.asarray(log.contrib[r, i, 1:]) > ACTIVITY_THRESHOLD
    return np.column_stack([
        log.t[r], log.q[r, i], log.q_d[r, i], log.wheels[r, i],
        log.sigma2_err[r, i], log.sigma3_err[r, i], log.lam2[r, i], log.lam3[r, i],
        log.task1_active[r, i], acts, log.saturated[r, i],
    ]).astype(float)


_robot_table = robot_table


def _write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that readers see either nothing or the whole file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with tmp.open("x", encoding="utf-8") as fh:  # "x": never reuse a stray file
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_run_dir(
    out: Path, log: TeamLog | ChunkedLog, summary: dict[str, Any], *, figures: bool = True,
    gif: bool = True,
) -> Path:
    """Write a run directory: per-robot logs, figures, then ``summary.json``.

    Parameters
    ----------
    out : Path
        Directory; created if needed. An earlier run's files in it are replaced.
    log : TeamLog or ChunkedLog
        The run, in memory (its per-robot CSV logs are written here), or streamed to
        ``out/log.parquet`` already (closed; the figures are drawn from that file).
    summary : dict
        JSON-ready summary (:func:`world_sim.summary.summarize`).
    figures, gif : bool
        Whether to draw the PNG figures and the animated GIF.

    Returns
    -------
    Path
        ``out``.

    Notes
    -----
    An old ``summary.json`` is removed first and the new one is written last, through a
    temporary file and :func:`os.replace`: a crash leaves no summary, never a half-written
    one or one that describes other logs.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / SUMMARY_NAME).unlink(missing_ok=True)
    columnar = isinstance(log, ChunkedLog)
    n = log.n if isinstance(log, ChunkedLog) else log.q.shape[1]
    for old in out.glob("robot_*.csv"):
        m = _LOG_RE.fullmatch(old.name)
        if m and (columnar or int(m.group(1)) >= n):
            old.unlink()
    if isinstance(log, ChunkedLog):
        if log.path != out / LOG_NAME:
            raise ValueError(f"a columnar run's log must be {out / LOG_NAME}, not {log.path}")
    else:
        (out / LOG_NAME).unlink(missing_ok=True)
        _write_csv_logs(out, log)
    if figures or gif:
        from . import figures as fig  # matplotlib is imported only when drawing

        raw = summary.get("schedule")
        schedule = ShapeSchedule.from_dict(raw) if isinstance(raw, dict) else None
        geometry = summary.get("params", {}).get("robot", {})
        radius = float(geometry.get("radius", RobotParams().radius))
        limit = geometry.get("wheel_max_speed")
        wheel_limit = None if limit is None else float(limit)
        title = f"{summary.get('scenario', 'run')}, {n} robots"
        if isinstance(log, ChunkedLog):
            if figures:
                fig.write_large_figures(out, log.path, bounds=log.stats.bounds, schedule=schedule,
                                        radius=radius, wheel_limit=wheel_limit, title=title)
        else:
            if figures:
                fig.write_figures(out, log, schedule=schedule, radius=radius, title=title,
                                  wheel_limit=wheel_limit)
            if gif:
                fig.write_gif(out / GIF_NAME, log, schedule=schedule, radius=radius, title=title)
    _write_atomic(out / SUMMARY_NAME, summary_text(summary))
    return out


#: Lists at least this long are written by :func:`summary_text`'s fast path.
_LONG_LIST = 64
_NUMBER_TYPES = {float, int, type(None)}


def summary_text(summary: dict[str, Any]) -> str:
    """``json.dumps(summary, indent=1, allow_nan=False) + "\\n"``, the same text, faster.

    With an indent, :mod:`json` encodes in Python (about 5 us a number: 3.3 s for the
    per-robot columns of 100,000 robots). Each long list of numbers (floats, ints, None)
    is encoded by json's C encoder on one line instead and its items put one a line, as
    the indented encoder puts them; the rest goes through ``json.dumps`` as before.
    """
    lists: list[list[Any]] = []

    def swap(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: swap(x) for k, x in v.items()}
        if isinstance(v, list):
            if len(v) >= _LONG_LIST and set(map(type, v)) <= _NUMBER_TYPES:
                lists.append(v)
                return f"\x00{len(lists) - 1}\x00"
            return [swap(x) for x in v]
        return v

    text = json.dumps(swap(summary), indent=1, allow_nan=False) + "\n"
    if not lists:
        return text
    parts = re.split(r'"\\u0000(\d+)\\u0000"', text)
    out = [parts[0]]
    for j in range(1, len(parts), 2):
        head = out[-1]
        line = head[head.rfind("\n") + 1:]
        pad = " " * (len(line) - len(line.lstrip(" ")))
        items = json.dumps(lists[int(parts[j])], allow_nan=False)[1:-1].split(", ")
        inner = pad + " "
        out.append("[\n" + inner + (",\n" + inner).join(items) + "\n" + pad + "]")
        out.append(parts[j + 1])
    return "".join(out)


def _write_csv_logs(out: Path, log: TeamLog) -> None:
    n = log.q.shape[1]
    for i in range(n):  # each through a temporary file and a rename: never half a log
        path = out / f"robot_{i:02d}.csv"
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            tmp.write_bytes(CSV_HEADER + csv_rows(_robot_table(log, i)))
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise


def read_summary(path: Path) -> dict[str, Any]:
    """Read a run directory's ``summary.json``.

    Raises
    ------
    ValueError
        If the directory has no summary (an incomplete run) or it is not valid JSON.
    """
    file = Path(path) / SUMMARY_NAME
    try:
        data = json.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{path} is not a complete run directory: no {SUMMARY_NAME}") from None
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read {file}: {exc}") from exc
    if not isinstance(data, dict) or "table1" not in data:
        raise ValueError(f"{file} is not a run summary (no 'table1')")
    return data


def read_run_dir(path: Path) -> tuple[dict[str, Any], list[dict[str, NDArray[np.float64]]]]:
    """Read a run directory back.

    Parameters
    ----------
    path : Path
        A directory written by :func:`write_run_dir`.

    Returns
    -------
    summary : dict
        Content of ``summary.json``.
    logs : list of dict of str to ndarray of shape (T,)
        One dict per robot (``summary["robots"]`` of them), keyed by :data:`LOG_COLUMNS`.

    Raises
    ------
    ValueError
        If the summary or a log is missing or malformed.
    """
    path = Path(path)
    summary = read_summary(path)
    logs: list[dict[str, NDArray[np.float64]]] = []
    if not (path / "robot_00.csv").exists() and (path / LOG_NAME).exists():
        raise ValueError(f"{path} holds a columnar log ({LOG_NAME}); read it with pandas or "
                         "polars, or write the CSV files with `swarm export --csv`")
    for i in range(int(summary["robots"])):
        file = path / f"robot_{i:02d}.csv"
        try:
            with file.open(encoding="utf-8") as fh:
                header = fh.readline().strip().split(",")
                data = np.loadtxt(fh, delimiter=",", ndmin=2)
        except (OSError, ValueError) as exc:
            raise ValueError(f"cannot read {file}: {exc}") from exc
        if tuple(header) != LOG_COLUMNS or data.shape[1] != len(LOG_COLUMNS):
            raise ValueError(f"{file}: unexpected columns {header}")
        logs.append({name: data[:, j] for j, name in enumerate(LOG_COLUMNS)})
    return summary, logs


def stack_columns(
    logs: list[dict[str, NDArray[np.float64]]], columns: tuple[str, ...]
) -> NDArray[np.float64]:
    """Stack columns of per-robot logs into an array of shape (T, n, len(columns))."""
    return np.stack([np.column_stack([r[c] for c in columns]) for r in logs], axis=1)
