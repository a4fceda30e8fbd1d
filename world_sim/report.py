"""Rows of Table 1 against the paper, as ``swarm report`` and ``swarm paper`` print them.

Pure formatting of ``summary.json`` contents: no I/O. The CLI (``swarm report``) and the
paper generator (:mod:`world_sim.paper`) share it, so docs/results.md and the terminal show
the same figures.
"""

from __future__ import annotations

from typing import Any

from swarm_agent.core import TABLE1_KEYS, get_scenario

from .summary import paper_comparison

__all__ = ["EXTRA_HEADINGS", "HEADINGS", "fmt", "markdown_table", "paper_mismatch", "report_rows"]

#: Column headings of the Table 1 keys.
HEADINGS = {
    "vL_min_mm_s": "vL min", "vL_max_mm_s": "vL max", "vR_min_mm_s": "vR min",
    "vR_max_mm_s": "vR max", "travelled_mm": "travelled mm", "abs_error_mm": "abs err mm",
    "rel_error_pct": "rel err %",
}
#: Headings of the safety columns after the Table 1 keys.
EXTRA_HEADINGS = ("sat. events", "collisions", "min sep. m")


def fmt(x: float | None, *, sign: bool = False, digits: int = 1) -> str:
    """Format a figure with ``digits`` decimals (``-`` for a missing one)."""
    if x is None:
        return "-"
    return f"{x:+.{digits}f}" if sign else f"{x:.{digits}f}"


def report_rows(summary: dict[str, Any], name: str) -> list[list[str]]:
    """Rows of the report for one run: the run, the paper's row and the differences.

    Each row is ``[run, row kind, *Table 1 values, saturation events, collisions,
    minimum separation]``; the paper's rows leave the last three empty. The difference row
    adds the percentage for travelled distance and absolute error.
    """
    cmp = paper_comparison(summary)
    sep = summary.get("min_separation_m")
    rows = [[name, f"{summary.get('scenario', '?')} ({cmp['label']})",
             *(fmt(cmp["run"].get(k)) for k in TABLE1_KEYS),
             str(summary.get("saturation_events", "-")), str(summary.get("collisions", "-")),
             fmt(sep, digits=3)]]
    # Real robots are compared with the paper's E row; the odometry row is what the robots
    # reported (as the paper's data), the simulated row is the rest of the team.
    for key, label in (("odometry", "hardware, odometry"), ("simulated", "simulated robots")):
        if cmp.get(key):
            rows.append(["", label, *(fmt(cmp[key].get(k)) for k in TABLE1_KEYS), "", "", ""])
    if cmp["paper"] is not None:
        rows.append(["", "paper", *(fmt(cmp["paper"][k]) for k in TABLE1_KEYS), "", "", ""])
        diffs = []
        for k in TABLE1_KEYS:
            text = fmt(cmp["diff"][k], sign=True)
            if cmp["diff_pct"].get(k) is not None:
                text += f" ({cmp['diff_pct'][k]:+.1f}%)"
            diffs.append(text)
        rows.append(["", "difference", *diffs, "", "", ""])
    return rows


def markdown_table(head: list[str], rows: list[list[str]]) -> str:
    """A markdown table: a heading line, the rule, one line per row."""
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def paper_mismatch(summary: dict[str, Any]) -> str | None:
    """Why a run is not the setting of the paper's row it is compared with, or None.

    The paper's row of a preset holds for the preset's team size and duration (Table 1);
    a run with another team size or a shorter or longer duration is compared all the same,
    with this warning.
    """
    if summary.get("paper_table1") is None:
        return None
    try:
        sc = get_scenario(str(summary.get("scenario")))
    except ValueError:
        return None
    robots, duration = summary.get("robots"), summary.get("duration_s")
    differs = []
    if isinstance(robots, int) and robots != sc.robots:
        differs.append(f"{robots} robots, the paper's row has {sc.robots}")
    if isinstance(duration, (int, float)) and abs(float(duration) - sc.duration) > 1e-6:
        differs.append(f"{float(duration):g} s, the paper's row has {sc.duration:g} s")
    if not differs:
        return None
    return f"the run differs from the paper's {sc.name} row: " + "; ".join(differs)
