"""The world-sim's command book: which command each robot gets (pure).

The book holds what the world-sim knows of its agents and decides every rule about their
messages, the way the agent's :class:`~swarm_agent.agent.latch.InputLatch` does for a robot:

- **identity**: a command or a health report counts for the robot its key names
  (canonically); a body that names another id, an id outside the team or a key that is
  not canonical is dropped and counted (:func:`~swarm_agent.bus.inbound.decode_robot`);
- **the wheel limit**: a command faster than the robot's ``wheel_max_speed`` is dropped;
- **lockstep collection**: :meth:`CommandBook.expect` opens tick ``k``; the first valid
  command of each robot for ``k`` is kept, one for another tick is counted as late, and
  :meth:`CommandBook.pending` names the live robots still missing;
- **real-time latest**: each robot's newest valid command and its arrival, and
  :meth:`CommandBook.latest_commands` gives the ones to apply, a stop (none) for a robot
  whose command is older than ``cmd_timeout_s`` or whose token is gone;
- **the roster**: the live agents from their liveliness tokens (canonical ids of the
  team only), :meth:`CommandBook.roster_now` the roster they make;
- **the team's control messages**: the latched emergency stop and the newest shape;
- **conflicting publishers** on the command keys (:class:`~swarm_agent.bus.inbound.SourceWatch`).

No zenoh, no clock, no lock, no thread: the caller passes every receive time and holds its
own lock, so ``tests/test_command_book.py`` drives it with plain calls.
:class:`world_sim.world_bus.WorldBus` moves the bytes.
"""

from __future__ import annotations

import logging
import math
from typing import Any, cast

from swarm_agent.bus import DropCounter, keys, schema
from swarm_agent.bus.inbound import SourceWatch, decode_or_drop, decode_robot, source_of
from swarm_agent.core import RobotParams, ShapeSchedule
from swarm_agent.core.roster import Roster, make_roster

__all__ = ["CommandBook"]

_log = logging.getLogger("world_sim.process")

#: The per-step counts of :meth:`CommandBook.latest_commands`.
LATEST_COUNTS = ("dead_robot_ticks", "stale_commands", "missing_commands")


class CommandBook:
    """The commands, health reports, live agents and control state of one world-sim.

    Parameters
    ----------
    team : str
        The team, whose stop and shape keys the book recognises.
    robots : int
        Team size ``n``; ids at or above it are not the team's.
    mode : str
        ``"lockstep"`` (collect tick by tick) or ``"realtime"`` (keep the latest).
    robot : RobotParams
        Gives ``wheel_max_speed``, the fastest command accepted.
    cmd_timeout_s : float
        Real time: a command older than this is a stop, s.
    roster_policy : str
        The slot policy of the rosters the live set makes.
    drops : DropCounter, optional
        Where rejected messages are counted (a new one if not given).
    """

    def __init__(self, team: str, robots: int, *, mode: str, robot: RobotParams,
                 cmd_timeout_s: float, roster_policy: str,
                 drops: DropCounter | None = None) -> None:
        self.team, self.robots, self.mode = team, robots, mode
        self.robot, self.cmd_timeout_s, self.roster_policy = robot, cmd_timeout_s, roster_policy
        self.drops = drops if drops is not None else DropCounter(_log)
        self._stop_key, self._shape_key = keys.stop_key(team), keys.shape_key(team)
        self.live: set[int] = set()  # ids of the live agents' tokens
        self.want_k: int | None = None  # lockstep: the tick whose commands are collected
        self.got: dict[int, schema.CmdMsg] = {}  # lockstep: commands for ``want_k``
        self.late_commands = 0  # lockstep: commands for another tick (ignored)
        self.latest: dict[int, tuple[schema.CmdMsg, float]] = {}  # real time: latest, arrival
        self.agent_drops: dict[int, int] = {}
        self.agent_health: dict[int, dict[str, Any]] = {}
        self.estop = False
        self.schedule: ShapeSchedule | None = None
        self.conflicts = SourceWatch(_log)

    # ------------------------------------------------------------------ liveliness
    def alive(self, key: str, up: bool) -> bool:
        """Note an agent token's change; True if it is a canonical token of the team."""
        parts = keys.parse_alive_key(key)  # canonical ids only: ``alive/agent/01`` is none
        if parts is None or parts[1] != "agent":
            self.drops.reject("alive", f"not a canonical agent token: {key[:120]!r}",
                              source="non-canonical")
            return False
        rid = int(parts[2])
        if rid >= self.robots:
            self.drops.reject("alive", f"robot id {rid} is not in a team of {self.robots}",
                              source=f"alive/agent/{rid}")
            return False
        (self.live.add if up else self.live.discard)(rid)
        return True

    def roster_now(self) -> Roster:
        """The roster of the live agents (the world-sim publishes it when it changes)."""
        return make_roster(self.robots, self.live, self.roster_policy)

    # ------------------------------------------------------------------ receipt
    def offer(self, key: str, payload: bytes, recv: float) -> schema.CmdMsg | None:
        """Take one message; return it if it is a valid command of a robot of the team.

        A valid command goes to the lockstep collection or, in real time, becomes its
        robot's latest; stop and shape messages update :attr:`estop` and
        :attr:`schedule`; health reports update :attr:`agent_health`.
        """
        cmd = self._handle(key, payload, recv)
        if cmd is None:
            return None
        if self.mode == "realtime":
            self.latest[cmd.id] = (cmd, recv)
        elif cmd.k != self.want_k:
            self.late_commands += 1
        elif cmd.id not in self.got:
            self.got[cmd.id] = cmd
        return cmd

    def _handle(self, key: str, payload: bytes, recv: float) -> schema.CmdMsg | None:
        if key == self._stop_key:
            stop = decode_or_drop(schema.decode_stop, payload, self.drops, "stop")
            if stop is not None:
                if stop.engaged != self.estop:
                    _log.warning("world-sim: emergency stop %s by %r (%s)",
                                 "ENGAGED" if stop.engaged else "released", stop.source,
                                 stop.reason)
                self.estop = stop.engaged
            return None
        if key == self._shape_key:
            shape = decode_or_drop(schema.decode_shape, payload, self.drops, "shape")
            if shape is not None:
                self.schedule = shape.schedule
            return None
        got = decode_robot(key, payload, self.drops, robots=self.robots)  # identity: the key
        if got is None:
            return None
        rid, channel, msg = got
        if channel == "diag":
            if msg.role != "agent":
                self.drops.reject(channel, f"role {msg.role!r} on an agent's diag key",
                                  source=source_of(rid, channel))
                return None
            timing = {k: v if math.isfinite(v) else None for k, v in msg.timing.items()}
            self.agent_health[rid] = {"drops": msg.drops, "counters": msg.counters,
                                      "timing": timing}
            return None
        if channel != "cmd":
            self.drops.reject(channel, f"the world-sim takes no {channel} message",
                              source=source_of(rid, channel))
            return None
        limit = self.robot.wheel_max_speed * (1.0 + 1e-12)
        if max(abs(msg.wheels[0]), abs(msg.wheels[1])) > limit:
            self.drops.reject(channel, f"wheel speed beyond {self.robot.wheel_max_speed} m/s",
                              source=source_of(rid, channel))
            return None
        self.conflicts.observe(source_of(rid, channel), msg.src, msg.seq, recv, msg.k)
        self.agent_drops[rid] = msg.drops
        return cast(schema.CmdMsg, msg)

    # ------------------------------------------------------------------ lockstep
    def expect(self, k: int) -> None:
        """Collect the commands for tick ``k`` from now on (before its states go out)."""
        self.want_k, self.got = k, {}

    def pending(self) -> set[int]:
        """Live robots whose command for the expected tick is missing."""
        return {i for i in self.live if i < self.robots and i not in self.got}

    def complete(self) -> bool:
        """Lockstep: no live robot's command for the expected tick is missing.

        :meth:`pending` is empty; decided without building the set while fewer commands
        than live robots are in (every command but the tick's last).
        """
        return len(self.got) >= len(self.live) and not self.pending()

    def take(self) -> dict[int, schema.CmdMsg]:
        """The commands collected for the expected tick, by robot id; closes the tick."""
        got, self.want_k, self.got = self.got, None, {}
        return got

    # ------------------------------------------------------------------ real time
    def latest_commands(self, now: float, live: tuple[int, ...]
                        ) -> tuple[dict[int, schema.CmdMsg], dict[str, int]]:
        """Each robot of ``live``'s latest command, unless older than ``cmd_timeout_s``.

        A robot not in ``live`` (its token is gone) loses its held command, so that it
        stops at once.

        Returns
        -------
        got : dict of int to CmdMsg
            The commands to apply, by robot id.
        counts : dict of str to int
            This step's ``dead_robot_ticks``, ``stale_commands`` and ``missing_commands``.
        """
        alive = set(live)
        got: dict[int, schema.CmdMsg] = {}
        counts = dict.fromkeys(LATEST_COUNTS, 0)
        for i in range(self.robots):
            held = self.latest.get(i)
            if i not in alive:
                self.latest.pop(i, None)
                counts["dead_robot_ticks"] += 1
                continue
            if held is None or now - held[1] > self.cmd_timeout_s:
                counts["stale_commands" if held else "missing_commands"] += 1
                continue
            got[i] = held[0]
        return got, counts

    # ------------------------------------------------------------------ reports
    def conflict_report(self) -> dict[str, int]:
        """Conflicting publishers per key: the commands seen here, the states the agents saw.

        An agent reports its own counts in its health counters as ``conflict/robot/{j}/...``;
        where several agents saw one key (neighbours share a state key) the largest count
        stands.
        """
        out = dict(self.conflicts.conflicts)
        for health in self.agent_health.values():
            for name, count in health["counters"].items():
                if name.startswith("conflict/") and count > 0:
                    key = name.removeprefix("conflict/")
                    out[key] = max(out.get(key, 0), count)
        return dict(sorted(out.items()))
