"""A recorded run as console frames, for the page's timeline (``swarm console --recording``).

A recording (an MCAP file of ``swarm record`` or ``swarm export``, or a run directory,
exported on the fly) is played once through a :class:`~swarm_agent.console.model.TeamView`
whose clock is the recording's log time, and a frame is kept at every tick (at most
``max_frames``, evenly spaced). The page then scrubs through them: the same frames, the
same drawing and the same metrics as live.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from swarm_agent.bus import schema
from swarm_agent.record.mcap_io import decode_key, iter_raw, team_of_recording

from .model import TeamView

__all__ = ["MAX_FRAMES", "recorded_frames"]

#: Frames kept of a recording (evenly spaced ticks).
MAX_FRAMES = 600


def _frames_of_mcap(path: Path, max_frames: int) -> tuple[str, list[dict[str, Any]]]:
    team = team_of_recording(path)
    ticks = sum(1 for key, _, _ in iter_raw(path) if key == f"swarm/{team}/tick")
    if ticks == 0:
        raise ValueError(f"{path} holds no tick: nothing to scrub")
    stride = max(1, math.ceil(ticks / max_frames))
    now = [0.0]
    view = TeamView(team, stale_s=0.5, clock=lambda: now[0])
    frames: list[dict[str, Any]] = []
    seen = 0
    sinks: dict[str, Callable[[int, Any], None]] = {
        "state": view.on_state, "cmd": view.on_cmd, "diag": view.on_health}
    for key, payload, t_ns in iter_raw(path):
        now[0] = t_ns / 1e9
        try:
            channel, rid, msg = decode_key(team, key, payload)
        except schema.SchemaError:
            view.on_drop()
            continue
        if rid is not None and channel in sinks:
            sinks[channel](rid, msg)
        elif channel == "shape":
            view.on_shape(msg)
        elif channel == "stop":
            view.on_stop(msg)
        elif channel == "tick":
            view.on_tick(msg)
            if seen % stride == 0 or msg.final:
                frames.append(view.snapshot())
            seen += 1
    return team, frames


def recorded_frames(path: Path, *, max_frames: int = MAX_FRAMES) -> tuple[str, list[dict[str, Any]]]:
    """The team name and the frames of a recording or a run directory.

    Raises
    ------
    ValueError
        If ``path`` is neither a readable recording nor a complete run directory.
    """
    path = Path(path)
    if path.is_dir():
        from swarm_agent.record import export_run_dir

        with tempfile.TemporaryDirectory(prefix="console-rec-") as tmp:
            mcap = Path(tmp) / "run.mcap"
            export_run_dir(path, mcap, team="run")
            return _frames_of_mcap(mcap, max_frames)
    if not path.is_file():
        raise ValueError(f"{path} is neither a recording (.mcap) nor a run directory")
    return _frames_of_mcap(path, max_frames)
