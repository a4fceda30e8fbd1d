"""Box plots of a sweep's figures over seeds, one box per (scenario, robots, controller, variant)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["BOX_FIGURES", "box_plot", "group_label", "group_values", "write_box_plots"]

#: Figures drawn, with their axis labels (issue 18's robustness figures).
BOX_FIGURES = {
    "abs_error_mm": "abs error [mm]",
    "saturation_events": "saturation events",
    "gain_bound_events": "gain-bound events",
    "min_separation_m": "minimum separation [m]",
    "converge_time_s": "time to converge [s] (converged runs)",
}


def group_label(r: dict[str, Any]) -> str:
    """A row's box label.

    Scenario, start, backend, team size, controller, parameter and impairment sets; the
    axes left at their defaults are not named.
    """
    head = r["scenario"]
    if r.get("start") not in (None, "", "preset"):
        head += f" {r['start']}"
    if r.get("backend"):
        head += f" {r['backend']}"
    tail = f"{r['controller']}/{r['variant']}"
    if r.get("impairment") not in (None, "", "none"):
        tail += f"\n{r['impairment']}"
    return f"{head} n={int(r['robots'])}\n{tail}"


def group_values(rows: list[dict[str, Any]], key: str) -> dict[str, list[float]]:
    """Finite values of ``key`` of the finished rows, by group label (in first-seen order)."""
    import math

    groups: dict[str, list[float]] = {}
    for r in rows:
        label = group_label(r)
        groups.setdefault(label, [])
        v = r.get(key)
        if r.get("status") == "ok" and v is not None and math.isfinite(float(v)):
            groups[label].append(float(v))
    return groups


def box_plot(path: Path, groups: dict[str, list[float]], label: str, *, title: str = "",
             log: bool = False) -> Path:
    """Draw one box per group (``showmeans``) into the PNG ``path``; return it.

    Raises
    ------
    ValueError
        If no group has a value (an empty figure says nothing).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    groups = {g: v for g, v in groups.items() if v}
    if not groups:
        raise ValueError(f"{path.name}: no values to draw")
    fig = Figure(figsize=(max(4.0, 1.2 * len(groups) + 1.5), 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.boxplot(list(groups.values()), tick_labels=list(groups), showmeans=True)
    counts = [len(v) for v in groups.values()]
    ax.set_ylabel(label)
    if not title:
        title = (f"{label} over seeds ({min(counts)}-{max(counts)} runs per box)"
                 if min(counts) != max(counts) else f"{label} over {counts[0]} seeds")
    ax.set_title(title, fontsize="medium")
    if log:
        ax.set_yscale("log")
    ax.grid(True, axis="y", alpha=0.3)
    ax.tick_params(axis="x", labelsize="small", labelrotation=90 if len(groups) > 8 else 0)
    fig.savefig(path, dpi=110)
    return path


def write_box_plots(out: Path, rows: list[dict[str, Any]]) -> list[Path]:
    """Draw ``box_<figure>.png`` for each of :data:`BOX_FIGURES`; return the files."""
    paths = []
    for key, label in BOX_FIGURES.items():
        groups = {g: v for g, v in group_values(rows, key).items() if v}
        if groups:
            paths.append(box_plot(Path(out) / f"box_{key}.png", groups, label))
    return paths
