"""The operator console: a local web page that watches and steers a team over Zenoh."""

from .model import TeamView
from .server import ConsoleConfig, run_console

__all__ = ["ConsoleConfig", "TeamView", "run_console"]
