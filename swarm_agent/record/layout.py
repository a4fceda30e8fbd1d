"""The Foxglove layout of docs/foxglove-layout.json, built with foxglove-sdk's layout types.

``python -m swarm_agent.record.layout > docs/foxglove-layout.json`` regenerates the file;
a test fails when it is stale. The layout has the 3D scene in the ``world`` frame, and plots
of the slot error (per robot and the worst), the minimum separation, the wheel speeds
against their limit, task activity and the gains, on the topics of
:class:`~swarm_agent.record.foxglove.TeamChannels` (live or in a recording alike).
"""

from __future__ import annotations

import json
from typing import Any

from .foxglove import FRAME

__all__ = ["ROBOTS_PLOTTED", "layout_json"]

#: Robots whose own series the plots carry (Foxglove layouts name topics one by one).
ROBOTS_PLOTTED = 6
_COLORS = ("#1e88e5", "#e53935", "#43a047", "#fb8c00", "#8e24aa", "#00897b")


def _plot(title: str, series: list[tuple[str, str]], *, y_label: str,
          y_min: float | None = None, y_max: float | None = None) -> Any:
    from foxglove import layouts as fl

    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=path, label=label, enabled=True,
                             color=_COLORS[i % len(_COLORS)],
                             timestamp_method="receiveTime")
               for i, (path, label) in enumerate(series)],
        show_legend=True, legend_display="top", y_axis_label=y_label,
        min_y_value=y_min, max_y_value=y_max, is_synced=True, x_axis_val="timestamp"))


def layout_json(robots: int = ROBOTS_PLOTTED) -> str:
    """The layout as Foxglove imports it (``Import layout`` takes this JSON)."""
    from foxglove import layouts as fl

    ids = range(robots)
    scene = fl.ThreeDeePanel(title="Team (world)", config=fl.ThreeDeeConfig(
        fixed_frame=FRAME, follow_mode="follow-none", topics={
            "/team/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    plots = [
        _plot("Slot error, m", [("/team/metrics.max_slot_error", "worst"),
                                ("/team/metrics.mean_slot_error", "mean")] + [
            (f"/robot/{i}/slot_error.slot_error", f"robot {i}") for i in ids],
            y_label="m", y_min=0.0),
        _plot("Minimum separation, m", [("/team/metrics.min_separation", "min separation")],
              y_label="m", y_min=0.0),
        _plot("Wheel speeds, m/s (limit 2.2)", [("/robot/0/wheels.limit", "limit")] + [
            (f"/robot/{i}/wheels.{w}", f"robot {i} {w}") for i in ids for w in ("v_l", "v_r")],
            y_label="m/s", y_min=-2.4, y_max=2.4),
        _plot("Task contributions, m/s", [
            (f"/robot/{i}/tasks.task{j}_m_s", f"robot {i} task {j}")
            for i in ids for j in (1, 2, 3)], y_label="m/s", y_min=0.0),
        _plot("Gains lambda2", [(f"/robot/{i}/gains.lam2_x", f"robot {i} x") for i in ids],
              y_label="gain"),
    ]
    split = fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=0.55, content=scene),
        fl.SplitItem(proportion=0.45, content=fl.TabContainer(selected_tab_index=0, tabs=[
            fl.TabItem(title="Errors", content=fl.SplitContainer(direction="column", items=[
                fl.SplitItem(proportion=0.5, content=plots[0]),
                fl.SplitItem(proportion=0.5, content=plots[1])])),
            fl.TabItem(title="Wheels", content=fl.SplitContainer(direction="column", items=[
                fl.SplitItem(proportion=0.6, content=plots[2]),
                fl.SplitItem(proportion=0.4, content=plots[3])])),
            fl.TabItem(title="Gains", content=plots[4]),
        ])),
    ])
    return json.dumps(json.loads(fl.Layout(content=split).to_json()), indent=1) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
