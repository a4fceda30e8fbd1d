"""Per-agent backends of the world: ideal kinematics, an emulated Pioneer 3-DX, ROS 2 robots.

The pure backends live here (numpy only); the zenoh-dependent ``ros2`` backend lives in
:mod:`world_sim.ros2`. See :mod:`world_sim.backends.base` for the interface.
"""

from .base import Backend, sanitize_wheels
from .ideal import IdealBackend
from .pioneer import PioneerBackend, PioneerParams
from .team import KINDS, BackendAssignment, BackendTeam, default_specs, parse_backends

__all__ = [
    "KINDS",
    "Backend",
    "BackendAssignment",
    "BackendTeam",
    "IdealBackend",
    "PioneerBackend",
    "PioneerParams",
    "default_specs",
    "parse_backends",
    "sanitize_wheels",
]
