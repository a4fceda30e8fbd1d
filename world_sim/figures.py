"""Figures of a run, after the seed paper's Figs. 4-8, and an animated GIF of the formation.

matplotlib is imported inside the functions, so importing this module (or the CLI) costs
nothing. The figures are drawn on :class:`matplotlib.figure.Figure` objects with an explicit
Agg canvas rather than through ``pyplot`` after ``matplotlib.use("Agg")``: that is the same
Agg backend, but it leaves the process's global backend and figure registry alone.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core import ShapeSchedule, shape_state, slots
from swarm_agent.extras import require

from .engine import TeamLog

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

__all__ = ["FIGURE_NAMES", "write_figures", "write_gif", "write_large_figures"]

Array = NDArray[np.float64]

#: Files written by :func:`write_figures`.
FIGURE_NAMES = ("trajectories.png", "position_errors.png", "sigma2.png", "sigma3.png",
                "wheels.png")
_DPI = 110
#: Up to this many robots, time plots get a legend; above it, a colour bar of robot index.
_LEGEND_MAX = 8
#: Time plots draw a min/max envelope of this many buckets per line (see _envelope).
_BUCKETS = 1000


def _figure(width: float, height: float, dpi: float = 100.0) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _agg_canvas(fig: Figure) -> FigureCanvasAgg:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    if not isinstance(fig.canvas, FigureCanvasAgg):
        raise TypeError(f"expected an Agg canvas, got {type(fig.canvas).__name__}")
    return fig.canvas


def _colours(n: int) -> Any:
    from matplotlib import colormaps

    return colormaps["turbo"](np.linspace(0.05, 0.95, max(n, 1)))


def _robot_key(fig: Figure, axes: Any, n: int, *, legend: bool = True) -> None:
    """Legend of robots for small teams, colour bar of robot index for large ones."""
    if legend and n <= _LEGEND_MAX:
        first = np.atleast_1d(axes).ravel()[0]
        first.legend(loc="upper right", fontsize="small", ncols=2 if n > 4 else 1)
        return
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import BoundaryNorm, ListedColormap

    cmap = ListedColormap(_colours(n))
    sm = ScalarMappable(norm=BoundaryNorm(np.arange(n + 1) - 0.5, n), cmap=cmap)
    fig.colorbar(sm, ax=axes, label="robot index", shrink=0.8,
                 ticks=np.arange(0, n, max(1, round(n / 6))))


def _curve(schedule: ShapeSchedule, t: float, samples: int = 721) -> Array:
    """Boundary of the shape at time ``t``, shape (samples, 2)."""
    phi = np.linspace(0.0, 2.0 * np.pi, samples)
    return slots(shape_state(schedule, t), phi, scale_floor=1e-9).pos


def _envelope(t: Array, y: Array, buckets: int = _BUCKETS) -> tuple[Array, Array]:
    """Min/max decimation of ``y`` (T, n) for drawing: extremes and their order are kept.

    Returns the times and values, both of shape (M, n), ``M <= 2 * buckets + bucket size``.
    A line of 6000 samples is no sharper than the figure's 900 pixels; the envelope draws
    the same picture (chattering stays a band) several times faster.
    """
    steps = y.shape[0]
    if steps <= 2 * buckets:
        idx = np.repeat(np.arange(steps)[:, None], y.shape[1], axis=1)
    else:
        b = -(-steps // buckets)
        nb = steps // b
        blocks = y[: nb * b].reshape(nb, b, -1)
        i_lo, i_hi = blocks.argmin(axis=1), blocks.argmax(axis=1)
        base = (np.arange(nb) * b)[:, None]
        pair = np.stack([base + np.minimum(i_lo, i_hi), base + np.maximum(i_lo, i_hi)], axis=1)
        tail = np.repeat(np.arange(nb * b, steps)[:, None], y.shape[1], axis=1)
        idx = np.concatenate([pair.reshape(2 * nb, -1), tail])
    return t[idx], np.take_along_axis(y, idx, axis=0)


def _time_plot(
    log: TeamLog, series: Array, labels: tuple[str, ...], *, title: str, path: Path,
    limit: float | None = None,
) -> Path:
    """One panel per component of ``series`` (T, n, k), one line per robot.

    ``limit`` draws dashed lines at +-limit, or states it when it is off the scale.
    """
    n, k = series.shape[1], series.shape[2]
    fig = _figure(8.0, 1.2 + 2.0 * k)
    axes = fig.subplots(k, 1, sharex=True, squeeze=False)[:, 0]
    colours = _colours(n)
    for j, ax in enumerate(axes):
        tt, yy = _envelope(log.t, series[:, :, j])
        for i in range(n):
            ax.plot(tt[:, i], yy[:, i], lw=0.8, color=colours[i], label=f"robot {i}")
        ax.set_ylabel(labels[j])
        ax.grid(True, alpha=0.3)
        if limit is not None:
            _limit_lines(ax, series[:, :, j], limit)
    axes[-1].set_xlabel("time t [s]")
    fig.suptitle(title)
    _robot_key(fig, axes, n)
    fig.savefig(path, dpi=_DPI)
    return path


def _limit_lines(ax: Axes, values: Array, limit: float) -> None:
    peak = max(float(np.max(np.abs(values))), 1e-9)
    if peak >= 0.5 * limit:
        for sign in (1.0, -1.0):
            ax.axhline(sign * limit, color="r", ls="--", lw=0.8)
        where = "red dashed"
    else:
        where = "off scale"
    ax.text(0.01, 0.97, f"saturation ±{limit:.0f} ({where})", transform=ax.transAxes,
            fontsize="x-small", va="top", color="r")


def _trajectories(log: TeamLog, *, schedule: ShapeSchedule | None, radius: float,
                  title: str, path: Path) -> Path:
    from matplotlib.collections import EllipseCollection
    from matplotlib.lines import Line2D

    n = log.q.shape[1]
    colours = _colours(n)
    fig = _figure(7.5, 7.6)
    ax: Axes = fig.subplots()
    for i in range(n):
        ax.plot(log.q[:, i, 0], log.q[:, i, 1], lw=0.9, color=colours[i])
    ax.plot(log.q[0, :, 0], log.q[0, :, 1], "o", ms=3, mfc="none", mec="0.4")
    handles = [Line2D([], [], color=colours[n // 2], lw=0.9, label="trajectories"),
               Line2D([], [], ls="none", marker="o", ms=3, mfc="none", mec="0.4",
                      label="start positions")]
    if schedule is not None:
        c0, c1 = _curve(schedule, float(log.t[0])), _curve(schedule, float(log.t[-1]))
        ax.plot(c0[:, 0], c0[:, 1], ":", color="0.55", lw=1.0)
        ax.plot(c1[:, 0], c1[:, 1], "--", color="k", lw=1.2)
        handles += [Line2D([], [], ls=":", color="0.55", label="initial target curve"),
                    Line2D([], [], ls="--", color="k", label="final target curve")]
    ax.plot(log.q_d[-1, :, 0], log.q_d[-1, :, 1], "kx", ms=5)
    handles.append(Line2D([], [], ls="none", marker="x", color="k", label="final slots"))
    final = log.q[-1]
    ax.add_collection(EllipseCollection(
        2 * radius, 2 * radius, 0.0, units="xy", offsets=final[:, :2],
        offset_transform=ax.transData, facecolors="none", edgecolors=colours, linewidths=1.2))
    ax.quiver(final[:, 0], final[:, 1], np.cos(final[:, 2]), np.sin(final[:, 2]),
              color=colours, angles="xy", scale_units="xy", scale=1.0 / (2.0 * radius),
              width=0.004)
    handles.append(Line2D([], [], ls="none", marker="o", ms=8, mfc="none", mec="k",
                          label=f"final pose (footprint r = {radius:g} m, heading)"))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize="small")
    ax.set_title(f"Trajectories and final robot locations, {title}")
    _robot_key(fig, ax, n, legend=False)
    fig.savefig(path, dpi=_DPI)
    return path


def write_figures(out: Path, log: TeamLog, *, schedule: ShapeSchedule | None, radius: float,
                  wheel_limit: float | None, title: str) -> list[Path]:
    """Draw the PNG figures of a run (the paper's Figs. 4-8).

    Parameters
    ----------
    out : Path
        Existing directory; the files are :data:`FIGURE_NAMES`.
    log : TeamLog
        The run.
    schedule : ShapeSchedule or None
        Shape schedule, for the initial and final target curves (omitted when None).
    radius : float
        Footprint radius, m.
    wheel_limit : float or None
        Wheel saturation, m/s, drawn on the wheel-speed figure.
    title : str
        Run label appended to each title, e.g. ``"S2, 21 robots"``.

    Returns
    -------
    list of Path
        The files written.
    """
    require("matplotlib", "sim")
    out = Path(out)
    paths = [_trajectories(log, schedule=schedule, radius=radius, title=title,
                           path=out / FIGURE_NAMES[0])]
    err = np.linalg.norm(log.q[:, :, :2] - log.q_d[:, :, :2], axis=2)[:, :, None] * 1e3
    paths.append(_time_plot(log, err, ("$\\|p - p_d\\|$ [mm]",), title=f"Position errors, {title}",
                            path=out / FIGURE_NAMES[1]))
    for k, name in ((2, FIGURE_NAMES[2]), (3, FIGURE_NAMES[3])):
        series = log.sigma2_err if k == 2 else log.sigma3_err
        labels = tuple(f"$\\tilde{{\\sigma}}_{{{k}{c}}}$ [{u}]"
                       for c, u in (("x", "m"), ("y", "m"), ("\\theta", "rad")))
        paths.append(_time_plot(
            log, series, labels, path=out / name,
            title=f"$\\tilde{{\\sigma}}_{k}$ (x, y scaled by $A^{{-1}}$), {title}"))
    paths.append(_time_plot(
        log, log.wheels * 1e3, ("$v_L$ [mm/s]", "$v_R$ [mm/s]"), title=f"Wheel velocities, {title}",
        path=out / FIGURE_NAMES[4], limit=None if wheel_limit is None else wheel_limit * 1e3))
    return paths


def write_gif(path: Path, log: TeamLog, *, schedule: ShapeSchedule | None, radius: float,
              title: str, frames: int = 100, size_px: int = 400,
              frame_ms: int = 100) -> Path:
    """Draw an animated GIF of the formation (subsampled to at most ``frames`` frames).

    Parameters
    ----------
    path : Path
        Output file.
    log : TeamLog
        The run.
    schedule : ShapeSchedule or None
        Shape schedule; the moving target curve is drawn when given.
    radius : float
        Footprint radius, m.
    title : str
        Run label.
    frames : int
        Maximum number of frames.
    size_px : int
        Width and height of the image, pixels.
    frame_ms : int
        Display time of each frame, ms.

    Returns
    -------
    Path
        ``path``.
    """
    require("matplotlib", "sim")
    require("PIL", "sim")
    from matplotlib.collections import EllipseCollection
    from PIL import Image

    T, n = log.q.shape[0], log.q.shape[1]
    idx = np.unique(np.linspace(0, T - 1, max(2, min(frames, T))).round().astype(int))
    pts = [log.q[:, :, :2].reshape(-1, 2), log.q_d[:, :, :2].reshape(-1, 2)]
    curves = {int(k): _curve(schedule, float(log.t[k]), 241) for k in idx} if schedule else {}
    pts += list(curves.values())
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0) - 2 * radius, allp.max(axis=0) + 2 * radius
    centre, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2
    dpi = 80
    fig = _figure(size_px / dpi, size_px / dpi, dpi)
    fig.set_layout_engine("none")
    ax = fig.add_axes((0.12, 0.1, 0.85, 0.82))
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]", fontsize="small")
    ax.set_ylabel("y [m]", fontsize="small")
    ax.tick_params(labelsize="x-small")
    colours = _colours(n)
    (curve,) = ax.plot([], [], "--", color="k", lw=0.8, animated=True)
    (targets,) = ax.plot([], [], "kx", ms=3, animated=True)
    trails = [ax.plot([], [], lw=0.6, color=colours[i], animated=True)[0] for i in range(n)]
    bodies = EllipseCollection(2 * radius, 2 * radius, 0.0, units="xy", offsets=log.q[0, :, :2],
                               offset_transform=ax.transData, facecolors=colours,
                               edgecolors="k", linewidths=0.4, alpha=0.8, animated=True)
    ax.add_collection(bodies)
    q0 = log.q[0]
    arrows = ax.quiver(q0[:, 0], q0[:, 1], np.cos(q0[:, 2]), np.sin(q0[:, 2]), angles="xy",
                       scale_units="xy", scale=1.0 / (2.0 * radius), width=0.005, animated=True)
    ax.set_title(title, fontsize="small")
    clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize="small",
                    animated=True)
    dynamic = [curve, targets, *trails, bodies, arrows, clock]
    # Blitting: the axes, ticks and labels are drawn once; each frame redraws the artists.
    canvas = _agg_canvas(fig)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    stride = max(1, T // 600)  # trails keep at most about 600 points
    images = []
    for k in idx:
        q = log.q[k]
        if k in curves:
            curve.set_data(curves[int(k)][:, 0], curves[int(k)][:, 1])
        targets.set_data(log.q_d[k, :, 0], log.q_d[k, :, 1])
        trail = np.append(np.arange(0, k, stride), k)
        for i, line in enumerate(trails):
            line.set_data(log.q[trail, i, 0], log.q[trail, i, 1])
        bodies.set_offsets(q[:, :2])
        arrows.set_offsets(q[:, :2])
        arrows.set_UVC(np.cos(q[:, 2]), np.sin(q[:, 2]))
        clock.set_text(f"t = {log.t[k]:.1f} s")
        canvas.restore_region(background)
        for artist in dynamic:
            ax.draw_artist(artist)
        rgba = np.asarray(canvas.buffer_rgba())
        images.append(Image.fromarray(rgba[..., :3]).quantize(
            colors=48, method=Image.Quantize.FASTOCTREE))
    images[0].save(path, save_all=True, append_images=images[1:], duration=frame_ms, loop=0)
    return Path(path)


#: Percentiles over the team drawn for large runs (as bands around the median).
_BANDS = (0.0, 1.0, 10.0, 50.0, 90.0, 99.0, 100.0)


def _band_plot(t: Array, bands: Array, labels: tuple[str, ...], *, title: str, path: Path,
               limit: float | None = None, n: int) -> Path:
    """Percentile bands over the team: ``bands`` (T, k, len(_BANDS))."""
    k = bands.shape[1]
    fig = _figure(8.0, 1.2 + 2.0 * k)
    axes = fig.subplots(k, 1, sharex=True, squeeze=False)[:, 0]
    for j, ax in enumerate(axes):
        b = bands[:, j]
        ax.fill_between(t, b[:, 0], b[:, 6], color="0.85", lw=0, label="min-max")
        ax.fill_between(t, b[:, 1], b[:, 5], color="C0", alpha=0.25, lw=0, label="1-99 %")
        ax.fill_between(t, b[:, 2], b[:, 4], color="C0", alpha=0.45, lw=0, label="10-90 %")
        ax.plot(t, b[:, 3], color="C0", lw=1.0, label="median")
        ax.set_ylabel(labels[j])
        ax.grid(True, alpha=0.3)
        if limit is not None:
            _limit_lines(ax, b[:, [0, 6]], limit)
    axes[0].legend(loc="upper right", fontsize="small", ncols=4)
    axes[-1].set_xlabel("time t [s]")
    fig.suptitle(f"{title} (percentiles over {n} robots)")
    fig.savefig(path, dpi=_DPI)
    return path


def write_large_figures(out: Path, log_path: Path, *, bounds: Array, schedule: ShapeSchedule | None,
                        radius: float, wheel_limit: float | None, title: str,
                        trails: int = 16, bins: int = 240) -> list[Path]:
    """The figures of :func:`write_figures` for a large team, streamed from its columnar log.

    One pass over the row groups of ``log.parquet`` (:mod:`world_sim.columnar`), reading
    only the columns drawn. Memory is O(T + n + bins^2): the trajectories figure is a
    density of every robot's positions with ``trails`` sampled robots' paths on top, and
    the time plots draw percentile bands over the team, not one line per robot.

    Parameters
    ----------
    out : Path
        Existing directory; the files are :data:`FIGURE_NAMES`.
    log_path : Path
        The columnar log.
    bounds : ndarray of shape (4,)
        ``[xmin, ymin, xmax, ymax]`` of the poses and slots (``RunStats.bounds``).
    schedule, radius, wheel_limit, title
        As :func:`write_figures`.
    trails : int
        Robots whose paths are drawn, evenly spaced in index.
    bins : int
        Density bins per axis.

    Returns
    -------
    list of Path
    """
    from matplotlib.colors import LogNorm

    from .columnar import iter_chunks, read_meta

    out = Path(out)
    n = int(read_meta(log_path)["robots"])
    pad = 2.0 * radius
    edges_x = np.linspace(bounds[0] - pad, bounds[2] + pad, bins + 1)
    edges_y = np.linspace(bounds[1] - pad, bounds[3] + pad, bins + 1)
    density = np.zeros((bins, bins))
    picked = np.unique(np.linspace(0, n - 1, min(trails, n)).round().astype(int))
    cols = ("t", "x", "y", "x_d", "y_d", "vL", "vR", "s2x", "s2y", "s2th", "s3x", "s3y", "s3th")
    t_all: list[Array] = []
    paths: list[Array] = []
    bands: dict[str, list[Array]] = {"err": [], "s2": [], "s3": [], "w": []}
    first: Array | None = None
    last: dict[str, Array] = {}
    for c in iter_chunks(log_path, cols):
        t_all.append(c["t"][:, 0])
        h, _, _ = np.histogram2d(c["x"].ravel(), c["y"].ravel(), bins=(edges_x, edges_y))
        density += h
        paths.append(np.stack([c["x"][:, picked], c["y"][:, picked]], axis=2))
        if first is None:
            first = np.stack([c["x"][0], c["y"][0]], axis=1)
        err = np.hypot(c["x"] - c["x_d"], c["y"] - c["y_d"]) * 1e3
        bands["err"].append(np.percentile(err, _BANDS, axis=1).T[:, None])
        for key, names in (("s2", ("s2x", "s2y", "s2th")), ("s3", ("s3x", "s3y", "s3th")),
                           ("w", ("vL", "vR"))):
            scale = 1e3 if key == "w" else 1.0
            bands[key].append(np.stack([np.percentile(c[m] * scale, _BANDS, axis=1).T
                                        for m in names], axis=1))
        last = {m: c[m][-1] for m in ("x", "y", "x_d", "y_d")}
    if first is None:
        raise ValueError(f"{log_path} holds no samples")
    t = np.concatenate(t_all)
    trail = np.concatenate(paths)  # (T, trails, 2)
    fig = _figure(7.5, 7.6)
    ax: Axes = fig.subplots()
    img = ax.pcolormesh(edges_x, edges_y, density.T, cmap="magma_r",
                        norm=LogNorm(vmin=1.0, vmax=max(2.0, float(density.max()))),
                        rasterized=True)
    fig.colorbar(img, ax=ax, shrink=0.8, label="robot-samples per bin")
    colours = _colours(len(picked))
    for j in range(len(picked)):
        ax.plot(trail[:, j, 0], trail[:, j, 1], lw=0.8, color=colours[j])
    if schedule is not None:
        c0, c1 = _curve(schedule, float(t[0])), _curve(schedule, float(t[-1]))
        ax.plot(c0[:, 0], c0[:, 1], ":", color="0.4", lw=1.0, label="initial target curve")
        ax.plot(c1[:, 0], c1[:, 1], "--", color="k", lw=1.0, label="final target curve")
    ax.plot(last["x"], last["y"], ".", ms=1.0, color="C2", label="final positions")
    ax.plot([], [], lw=0.8, color=colours[0], label=f"{len(picked)} sampled robots' paths")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize="small")
    ax.set_title(f"Density of positions and sampled trajectories, {title}")
    fig.savefig(out / FIGURE_NAMES[0], dpi=_DPI)
    files = [out / FIGURE_NAMES[0]]
    files.append(_band_plot(t, np.concatenate(bands["err"]), ("$\\|p - p_d\\|$ [mm]",),
                            title=f"Position errors, {title}", path=out / FIGURE_NAMES[1], n=n))
    for k, key in ((2, "s2"), (3, "s3")):
        labels = tuple(f"$\\tilde{{\\sigma}}_{{{k}{c}}}$ [{u}]"
                       for c, u in (("x", "m"), ("y", "m"), ("\\theta", "rad")))
        files.append(_band_plot(t, np.concatenate(bands[key]), labels, n=n,
                                title=f"$\\tilde{{\\sigma}}_{k}$, {title}",
                                path=out / FIGURE_NAMES[k]))
    files.append(_band_plot(t, np.concatenate(bands["w"]), ("$v_L$ [mm/s]", "$v_R$ [mm/s]"),
                            title=f"Wheel velocities, {title}", path=out / FIGURE_NAMES[4], n=n,
                            limit=None if wheel_limit is None else wheel_limit * 1e3))
    return files
