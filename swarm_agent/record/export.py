"""``swarm export RUN_DIR --mcap``: a run directory as the bus traffic that made it.

Each sample ``k`` of the run's logs becomes the messages the world-sim and the agents
exchanged for it: every robot's state (its pose and the previous command, as the
world-sim publishes them), every robot's command with the logged diagnostics, and the
tick; the run's initial schedule opens the file. They go through the same
:class:`~swarm_agent.record.mcap_io.McapTeamWriter` as a live recording, so the raw and
the Foxglove channels of both have one format, and ``swarm replay`` plays either.

Notes
-----
The logs do not hold the per-task wheel contributions, the raw peak wheel speed or the
sensed obstacle, so the exported commands carry nil for ``contrib`` and ``raw_peak_m_s``
and no sensed messages are written. A run reshaped live holds its new slots in the
logs' ``x_d``, ``y_d``, ``theta_d`` (which the commands carry), but its shape channel has
only the scenario's initial schedule.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

from swarm_agent.bus import keys, schema
from swarm_agent.core import ShapeSchedule, slot_angles
from world_sim.rundir import SUMMARY_NAME, read_run_dir

from .mcap_io import McapTeamWriter

__all__ = ["export_run_dir"]

_NAN3 = (math.nan, math.nan, math.nan)


def export_run_dir(run_dir: Path, out: Path, *, team: str = "run",
                   progress: Callable[[int, int], None] | None = None) -> dict[str, int]:
    """Write a run directory's logs to an MCAP file.

    Parameters
    ----------
    run_dir : Path
        A complete run directory (``summary.json`` present).
    out : Path
        The MCAP file to write.
    team : str
        Team namespace of the raw channels (what ``swarm replay`` publishes under unless
        told otherwise).
    progress : callable, optional
        Called with ``(ticks done, ticks in all)`` as the export goes.

    Returns
    -------
    dict of str to int
        Messages written per topic.

    Raises
    ------
    ValueError
        If the run directory is incomplete or malformed.
    """
    summary, logs = read_run_dir(run_dir)
    n = len(logs)
    T = len(logs[0]["t"])
    dt = float(summary["dt_s"])
    mode = str(summary.get("distributed", {}).get("mode", "lockstep"))
    phi = slot_angles(n)
    end_ns = int(os.stat(Path(run_dir) / SUMMARY_NAME).st_mtime_ns)
    base_ns = max(0, end_ns - round(float(logs[0]["t"][-1]) * 1e9))
    schedule = ShapeSchedule.from_dict(summary["schedule"])
    tmp = out.with_name(f".{out.name}.tmp")
    with open(tmp, "wb") as fh:
        w = McapTeamWriter(fh, team)
        w.write(keys.shape_key(team), schema.encode_shape(
            schema.ShapeMsg(0, base_ns / 1e9, schedule)), base_ns)
        for k in range(T):
            t = float(logs[0]["t"][k])
            t_ns = base_ns + round(t * 1e9)
            stamp = t_ns / 1e9
            for i, g in enumerate(logs):
                prev = (0.0, 0.0) if k == 0 else (float(g["vL"][k - 1]), float(g["vR"][k - 1]))
                w.write(keys.robot_key(team, i, "state"), schema.encode_state(schema.StateMsg(
                    i, k, t, stamp, (float(g["x"][k]), float(g["y"][k]), float(g["theta"][k])),
                    prev, float(phi[i]))), t_ns)
            for i, g in enumerate(logs):
                diag = schema.CmdDiag(
                    q_d=(float(g["x_d"][k]), float(g["y_d"][k]), float(g["theta_d"][k])),
                    sigma2_err=(float(g["s2x"][k]), float(g["s2y"][k]), float(g["s2th"][k])),
                    sigma3_err=(float(g["s3x"][k]), float(g["s3y"][k]), float(g["s3th"][k])),
                    lam2=(float(g["l2x"][k]), float(g["l2y"][k]), float(g["l2th"][k])),
                    lam3=(float(g["l3x"][k]), float(g["l3y"][k]), float(g["l3th"][k])),
                    contrib=_NAN3, task1_active=bool(g["task1"][k]),
                    saturated=bool(g["saturated"][k]), invalid=False, raw_peak=math.nan)
                w.write(keys.robot_key(team, i, "cmd"), schema.encode_cmd(schema.CmdMsg(
                    i, k, t, stamp, (float(g["vL"][k]), float(g["vR"][k])), 0, diag)), t_ns)
            w.write(keys.tick_key(team), schema.encode_tick(schema.TickMsg(
                k, t, stamp, dt, n, mode if mode in schema.MODES else "lockstep",
                k == T - 1)), t_ns)
            if progress is not None:
                progress(k + 1, T)
        w.finish(source=f"export of {Path(run_dir).resolve()}", robots=str(n), samples=str(T))
    os.replace(tmp, out)
    return dict(w.counts)
