"""ROS 2 robots over Zenoh: the wire format (pure) and the ``ros2`` backend (needs zenoh).

Importing this package imports zenoh; the pure backends in :mod:`world_sim.backends` do not.
"""

from . import wire
from .backend import Ros2Backend, ros2_factory

__all__ = ["Ros2Backend", "ros2_factory", "wire"]
