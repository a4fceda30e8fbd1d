"""swarm_agent: the robot side of the NSB swarm (core math, messaging, agent process, CLI)."""

__version__ = "0.1.0"
