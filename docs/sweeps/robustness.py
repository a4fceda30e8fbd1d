"""Issue 28's like-for-like table and robustness study: run the sweeps, summarise the rows.

Runs (each resumable; finished cells are kept)::

    python docs/sweeps/robustness.py run          # the four specs below, 2 workers, nice

then summarises every row group (one box of the sweep's plots) over its seeds: the share
of converged seeds (issue 28's acceptance: Table 1 abs error < 10 mm, every robot < 50 mm,
0 saturation events, 0 collisions, minimum separation >= 0.50 m), the time to converge
(first time from which the team error stays under 10 mm, over the converged seeds), the
abs error's median, p90 and max::

    python docs/sweeps/robustness.py summarize    # markdown on stdout, JSON and PNGs written

The JSON (``docs/data/robustness-<date>.json``) holds every raw row, the summary, the date
and the commit; the box plots go to ``docs/figures/robustness/``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SPECS = ("robustness", "robustness-paper", "robustness-sizes", "like-for-like")


def _commit() -> str:
    out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                         capture_output=True, text=True, check=False).stdout.strip()
    return out or "unknown"


def run(runs: Path, workers: int) -> None:
    """Run every spec of :data:`SPECS` into ``runs/sweep-<name>`` (niced)."""
    swarm = Path(sys.executable).parent / "swarm"
    for name in SPECS:
        cmd = ["nice", "-n", "10", str(swarm), "sweep", str(ROOT / f"docs/sweeps/{name}.toml"),
               "--workers", str(workers), "--quiet", "--out", str(runs / f"sweep-{name}")]
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, check=False)


def _q(v: list[float], p: float) -> float | None:
    return float(np.percentile(v, p)) if v else None


def summarize_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One summary per row group (world_sim.sweep.plots.group_label), in first-seen order."""
    from world_sim.sweep.plots import group_label

    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(group_label(r), []).append(r)
    out = []
    for label, rs in groups.items():
        ok = [r for r in rs if r.get("status") == "ok"]
        conv = [r for r in ok if r.get("converged")]
        err = [float(r["abs_error_mm"]) for r in ok]
        tc = [float(r["converge_time_s"]) for r in conv if r.get("converge_time_s") is not None]
        odo = [float(r["abs_error_odometry_mm"]) for r in ok
               if r.get("abs_error_odometry_mm") is not None]
        first = rs[0]
        out.append({
            "group": label.replace("\n", " "), "scenario": first["scenario"],
            "start": first.get("start"), "backend": first.get("backend"),
            "robots": int(first["robots"]), "controller": first["controller"],
            "impairment": first.get("impairment"), "cells": len(rs), "ok": len(ok),
            "seeds": sorted(int(r["seed"]) for r in ok),
            "converged": len(conv), "share_converged": len(conv) / len(ok) if ok else None,
            "failed_seeds": sorted(int(r["seed"]) for r in ok if not r.get("converged")),
            "abs_error_mm_median": _q(err, 50), "abs_error_mm_p90": _q(err, 90),
            "abs_error_mm_max": max(err) if err else None,
            "seeds_above_50mm": sum(e > 50 for e in err),
            "worst_robot_mm_median": _q([float(r["worst_robot_abs_error_mm"]) for r in ok], 50),
            "converge_time_s_median": _q(tc, 50), "converge_time_s_p10": _q(tc, 10),
            "converge_time_s_p90": _q(tc, 90),
            "saturation_events_median": _q([float(r["saturation_events"]) for r in ok], 50),
            "seeds_with_collisions": sum(float(r["collisions"]) > 0 for r in ok),
            "min_separation_m_min": min((float(r["min_separation_m"]) for r in ok), default=None),
            "abs_error_odometry_mm_median": _q(odo, 50),
            "seeds_odometry_below_10mm": sum(e < 10.0 for e in odo) if odo else None,
            **{f"{k}_median": _q([float(r[k]) for r in ok], 50) for k in _WHEELS},
            "within_25pct_median": _q([float(_within(r)) for r in ok], 50),
        })
    return out


_WHEELS = ("vL_min_mm_s", "vL_max_mm_s", "vR_min_mm_s", "vR_max_mm_s", "travelled_mm")


def _within(r: dict[str, Any]) -> int:
    """How many of Table 1's five columns (wheel extremes, travel) are within 25 % of it.

    Against the paper's row of the run's scenario, as the readings of docs/results.md count.
    """
    from swarm_agent.core.scenarios import PAPER_TABLE1

    paper = PAPER_TABLE1[r["scenario"]]
    return sum(abs(float(r[k]) - p) <= 0.25 * abs(p) for k, p in zip(_WHEELS, paper, strict=False))


def markdown_table1(summary: list[dict[str, Any]]) -> str:
    """The like-for-like rows beside Table 1: medians of its columns over the seeds."""
    from swarm_agent.core.scenarios import PAPER_TABLE1

    lines = ["| run | seeds | vL min | vL max | vR min | vR max | travelled mm | abs err mm, median "
             "/ p90 / max | seeds > 50 mm | converged | within 25 % (of 5), median | sat. events, "
             "median | seeds with overlap | min sep. m | odometry abs err mm, median |",
             "|" + "---|" * 15]
    last = None
    for s in summary:
        if last is not None and s["scenario"] != last:
            p = PAPER_TABLE1[last]
            lines.append(f"| Table 1, {last} | | {' | '.join(f'{v:.1f}' for v in p[:5])} | "
                         f"{p[5]:.1f} | | | | | | | |")
        last = s["scenario"]
        lines.append(
            f"| {s['group']} | {s['ok']} | "
            + " | ".join(_f(s[f"{k}_median"]) for k in _WHEELS)
            + f" | {_f(s['abs_error_mm_median'])} / {_f(s['abs_error_mm_p90'])} / "
            f"{_f(s['abs_error_mm_max'])} | {s['seeds_above_50mm']} | {s['converged']} of "
            f"{s['ok']} | {_f(s['within_25pct_median'], '.0f')} | "
            f"{_f(s['saturation_events_median'], '.0f')} | {s['seeds_with_collisions']} | "
            f"{_f(s['min_separation_m_min'], '.3f')} | {_f(s['abs_error_odometry_mm_median'])} |")
    if last is not None:
        p = PAPER_TABLE1[last]
        lines.append(f"| Table 1, {last} | | {' | '.join(f'{v:.1f}' for v in p[:5])} | "
                     f"{p[5]:.1f} | | | | | | | |")
    return "\n".join(lines)


def _f(v: Any, fmt: str = ".1f") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def markdown(summary: list[dict[str, Any]]) -> str:
    """The summary as a markdown table."""
    head = ("| row | seeds | converged | time to converge s, median [p10, p90] | abs err mm, "
            "median / p90 / max | seeds > 50 mm | worst robot mm, median | sat. events, "
            "median | seeds with collisions | min sep. m | odometry abs err mm, median (seeds < 10 mm) |")
    lines = [head, "|" + "---|" * 11]
    for s in summary:
        lines.append(
            f"| {s['group']} | {s['ok']} | {s['converged']} of {s['ok']} "
            f"| {_f(s['converge_time_s_median'])} [{_f(s['converge_time_s_p10'])}, "
            f"{_f(s['converge_time_s_p90'])}] "
            f"| {_f(s['abs_error_mm_median'])} / {_f(s['abs_error_mm_p90'])} / "
            f"{_f(s['abs_error_mm_max'])} | {s['seeds_above_50mm']} "
            f"| {_f(s['worst_robot_mm_median'])} | {_f(s['saturation_events_median'], '.0f')} "
            f"| {s['seeds_with_collisions']} | {_f(s['min_separation_m_min'], '.3f')} "
            f"| {_f(s['abs_error_odometry_mm_median'])}"
            + (f" ({s['seeds_odometry_below_10mm']})" if s["seeds_odometry_below_10mm"] is not None
               else "") + " |")
    return "\n".join(lines)


def _short(labels: list[str]) -> tuple[dict[str, str], str]:
    """Each label without the words every label shares, and the shared words (the title)."""
    split = {g: g.replace("\n", " ").split(" ") for g in labels}
    common = set.intersection(*(set(w) for w in split.values())) if len(split) > 1 else set()
    short = {g: "\n".join(w for w in words if w not in common) or "exact link"
             for g, words in split.items()}
    shared = [w for w in next(iter(split.values()), []) if w in common]
    return short, " ".join(shared)


def plots(name: str, rows: list[dict[str, Any]], figures: Path, commit: str) -> list[Path]:
    """Box plots of one sweep: time to converge (converged seeds) and final abs error."""
    from world_sim.sweep.plots import box_plot, group_values

    figures.mkdir(parents=True, exist_ok=True)
    out = []
    err = group_values(rows, "abs_error_mm")
    short, shared = _short(list(err))
    tc = group_values([r for r in rows if r.get("converged")], "converge_time_s")
    tc = {f"{short[g]}\n({len(tc.get(g, []))} of {len(v)})": tc.get(g, []) for g, v in err.items()}
    if any(tc.values()):
        out.append(box_plot(figures / f"{name}-converge_time_s.png", tc, "time to converge [s]",
                            title=f"{name} ({shared}): time to converge of the converged seeds "
                                  f"(converged of all), at {commit}"))
    out.append(box_plot(figures / f"{name}-abs_error_mm.png",
                        {short[g]: v for g, v in err.items()},
                        "Table 1 abs error at the end [mm]", log=True,
                        title=f"{name} ({shared}): final team abs error over seeds, at {commit}"))
    return out


def summarize(runs: Path, data: Path, figures: Path, commit: str) -> None:
    """Summarise every finished sweep of :data:`SPECS` under ``runs``."""
    from world_sim.sweep import load_results

    today = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    doc: dict[str, Any] = {"date": today, "commit": commit, "sweeps": {}}
    for name in SPECS:
        d = runs / f"sweep-{name}"
        if not (d / "results.csv").exists():
            print(f"<!-- {name}: not run -->")
            continue
        rows = load_results(d)
        summ = summarize_rows(rows)
        doc["sweeps"][name] = {"spec": f"docs/sweeps/{name}.toml", "summary": summ,
                               "rows": rows}
        figs = plots(name, [r for r in rows if r["status"] == "ok"], figures, commit)
        print(f"\n### {name} ({sum(r['status'] == 'ok' for r in rows)} of {len(rows)} cells)\n")
        print(markdown(summ))
        if name == "like-for-like":
            print("\n" + markdown_table1(summ))
        print("\n" + "\n".join(f"![{p.stem}]({os.path.relpath(p, ROOT / 'docs')})"
                               for p in figs))
    data.mkdir(parents=True, exist_ok=True)
    path = data / f"robustness-{today}.json"
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    print(f"\n<!-- rows and summary: {os.path.relpath(path, ROOT)} -->")


def main() -> None:
    """``run`` or ``summarize``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("run", "summarize"))
    ap.add_argument("--runs", type=Path, default=ROOT / "runs")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--data", type=Path, default=ROOT / "docs/data")
    ap.add_argument("--figures", type=Path, default=ROOT / "docs/figures/robustness")
    ap.add_argument("--commit", default=None, help="commit the cells ran at [default: HEAD]")
    a = ap.parse_args()
    if a.what == "run":
        run(a.runs, a.workers)
    else:
        summarize(a.runs, a.data, a.figures, a.commit or _commit())


if __name__ == "__main__":
    main()
