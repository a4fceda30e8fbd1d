"""Counting and rate-limited logging of dropped network messages."""

from __future__ import annotations

import logging
import math
import time

__all__ = ["MAX_SOURCES", "DropCounter"]

#: Distinct sources a :class:`DropCounter` counts separately (a flood of made-up keys
#: cannot grow it without bound).
MAX_SOURCES = 4096


class DropCounter:
    """Count rejected messages per channel and log them at a bounded rate.

    Parameters
    ----------
    logger : logging.Logger
        Where drops are reported (warning level).
    interval_s : float
        At most one log line per channel per interval; the line says how many were held back.
    """

    def __init__(self, logger: logging.Logger, *, interval_s: float = 5.0) -> None:
        self._log = logger
        self._interval = interval_s
        self.counts: dict[str, int] = {}
        #: Drops per source: the key's robot and channel (``robot/3/cmd``), bounded in size.
        self.by_source: dict[str, int] = {}
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    @property
    def total(self) -> int:
        """All drops so far."""
        return sum(self.counts.values())

    def reject(self, channel: str, reason: object, *, source: str | None = None,
               count: int = 1) -> None:
        """Count ``count`` dropped messages (one by default) on ``channel``; maybe log ``reason``.

        ``source`` (the sender as its key names it, e.g. ``robot/3/cmd``) is counted too; at
        most ``MAX_SOURCES`` distinct sources are kept, the rest count under ``"other"``.
        """
        self.counts[channel] = self.counts.get(channel, 0) + count
        if source is not None:
            if source not in self.by_source and len(self.by_source) >= MAX_SOURCES:
                source = "other"
            self.by_source[source] = self.by_source.get(source, 0) + count
        now = time.monotonic()
        if now - self._last.get(channel, -math.inf) >= self._interval:
            held = self._held.pop(channel, 0)
            more = f" ({held} more since the last report)" if held else ""
            self._log.warning("dropped %s message: %s%s", channel, reason, more)
            self._last[channel] = now
        else:
            self._held[channel] = self._held.get(channel, 0) + count
