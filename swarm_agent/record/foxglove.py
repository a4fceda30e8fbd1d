"""Foxglove message types as JSON, with the JSON Schemas Foxglove recognises by name.

Only the fields this project fills are spelled out; the schemas follow Foxglove's
published definitions (``foxglove.PoseInFrame``, ``foxglove.PosesInFrame``,
``foxglove.SceneUpdate``), so Foxglove's 3D panel draws them and its Plot panel plots
every number of the plain JSON channels.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = [
    "FRAME",
    "SCHEMAS",
    "arrow",
    "line_strip",
    "pose",
    "pose_in_frame",
    "poses_in_frame",
    "scene_entity",
    "sphere",
    "stamp",
]

#: The fixed frame every pose is given in.
FRAME = "world"

_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}


def _obj(**props: Any) -> dict[str, Any]:
    return {"type": "object", "properties": props}


def _arr(item: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": item}


_ARROW = _obj(pose=_POSE, shaft_length={"type": "number"}, shaft_diameter={"type": "number"},
              head_length={"type": "number"}, head_diameter={"type": "number"}, color=_COLOR)
_SPHERE = _obj(pose=_POSE, size=_VEC3, color=_COLOR)
_LINE = _obj(type={"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
             pose=_POSE, thickness={"type": "number"}, scale_invariant={"type": "boolean"},
             points=_arr(_VEC3), color=_COLOR, colors=_arr(_COLOR),
             indices=_arr({"type": "integer"}))
_TEXT = _obj(pose=_POSE, billboard={"type": "boolean"}, font_size={"type": "number"},
             scale_invariant={"type": "boolean"}, color=_COLOR, text={"type": "string"})
_ENTITY = _obj(timestamp=_TIME, frame_id={"type": "string"}, id={"type": "string"},
               lifetime=_TIME, frame_locked={"type": "boolean"},
               metadata=_arr(_obj(key={"type": "string"}, value={"type": "string"})),
               arrows=_arr(_ARROW), cubes=_arr(_SPHERE), spheres=_arr(_SPHERE),
               cylinders=_arr(_SPHERE), lines=_arr(_LINE), triangles=_arr(_obj()),
               texts=_arr(_TEXT), models=_arr(_obj()))

#: JSON Schemas by Foxglove schema name.
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": _obj(timestamp=_TIME, frame_id={"type": "string"}, pose=_POSE),
    "foxglove.PosesInFrame": _obj(timestamp=_TIME, frame_id={"type": "string"},
                                  poses=_arr(_POSE)),
    "foxglove.SceneUpdate": _obj(
        deletions=_arr(_obj(timestamp=_TIME, type={"type": "integer"}, id={"type": "string"})),
        entities=_arr(_ENTITY)),
}


def stamp(t_ns: int) -> dict[str, int]:
    """A Foxglove time from nanoseconds."""
    return {"sec": int(t_ns // 1_000_000_000), "nsec": int(t_ns % 1_000_000_000)}


def pose(x: float, y: float, theta: float, z: float = 0.0) -> dict[str, Any]:
    """A planar pose: heading ``theta`` (rad, CCW from +x) as a quaternion about +z."""
    return {"position": {"x": x, "y": y, "z": z},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2.0),
                            "w": math.cos(theta / 2.0)}}


def pose_in_frame(t_ns: int, x: float, y: float, theta: float) -> dict[str, Any]:
    """A ``foxglove.PoseInFrame``."""
    return {"timestamp": stamp(t_ns), "frame_id": FRAME, "pose": pose(x, y, theta)}


def poses_in_frame(t_ns: int, poses: list[tuple[float, float, float]]) -> dict[str, Any]:
    """A ``foxglove.PosesInFrame``."""
    return {"timestamp": stamp(t_ns), "frame_id": FRAME,
            "poses": [pose(x, y, th) for x, y, th in poses]}


def _rgba(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def arrow(x: float, y: float, theta: float, *, length: float,
          color: tuple[float, ...]) -> dict[str, Any]:
    """An arrow primitive pointing along ``theta``."""
    return {"pose": pose(x, y, theta, 0.05), "shaft_length": 0.6 * length,
            "shaft_diameter": 0.25 * length, "head_length": 0.4 * length,
            "head_diameter": 0.5 * length, "color": _rgba(*color)}


def sphere(x: float, y: float, *, diameter: float, color: tuple[float, ...]) -> dict[str, Any]:
    """A sphere primitive (a disc seen from above)."""
    return {"pose": pose(x, y, 0.0), "size": {"x": diameter, "y": diameter, "z": 0.05},
            "color": _rgba(*color)}


def line_strip(points: list[tuple[float, float]], *, thickness: float,
               color: tuple[float, ...]) -> dict[str, Any]:
    """A line strip through planar points."""
    return {"type": 0, "pose": pose(0.0, 0.0, 0.0), "thickness": thickness,
            "scale_invariant": False, "points": [{"x": x, "y": y, "z": 0.0} for x, y in points],
            "color": _rgba(*color), "colors": [], "indices": []}


def scene_entity(t_ns: int, ident: str, **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    """A ``foxglove.SceneEntity`` with the given primitive lists (``arrows=[...]``...)."""
    out: dict[str, Any] = {
        "timestamp": stamp(t_ns), "frame_id": FRAME, "id": ident,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
        "triangles": [], "texts": [], "models": []}
    out.update(primitives)
    return out
