"""Real time: which robots' states the world publishes at a step (pure).

In real time the world steps every ``dt`` (20 Hz by default) while each agent runs its own
loop at its own rate (10 Hz): a state published between two cycles of its agent is
superseded before the agent reads it. The world therefore publishes each robot's state
once every ``every`` steps (``WorldConfig.state_every``), and it picks, per robot, *which*
step of the ``every``: the last one whose state reaches the agent before its cycle, so
that the cycle finds a state at most about one step old, as it would at the full rate.

It learns an agent's phase from its commands alone (no clock is compared across hosts, and
nothing on the wire changes). The world takes the commands at the start of each step,
before it publishes; a command new at step ``k`` was sent, right after its cycle, between
the starts of steps ``k - 1`` and ``k``, and it names the tick of the state it used:

- it used the state of step ``k - 1``: the phase is right;
- the state of step ``k - 1`` was published but the command used an older one: the cycle
  came before that state arrived (within the world's publishing time after a step's
  start), so the step before, ``k - 2``, is the one to publish on; that later phase is
  remembered as *too late* and not tried again for a while (``forget`` new commands, a
  minute at 10 Hz);
- the state of step ``k - 1`` was not published: publishing on ``k - 1`` would be fresher.

A phase moves only after ``confirm`` new commands in a row ask for the same other phase (8
at 10 Hz: an agent's jitter around a boundary does not make it flip, and an agent that
restarted with another phase is followed within about a second), and a robot whose agent
has sent no command yet keeps phase 0. Since the world sees commands only at its steps, an
agent whose cycle falls within the world's jitter of a boundary still sometimes finds the
older state: up to one period old (100 ms) where the full rate gives one step (50 ms).
"""

from __future__ import annotations

__all__ = ["StatePhases"]


class StatePhases:
    """Each robot's publication phase among ``every`` steps, learnt from its commands.

    Parameters
    ----------
    robots : int
        Team size.
    every : int
        Steps between two publications of one robot's state (1: every step).
    confirm : int
        New commands in a row that must ask for one other phase before it moves.
    forget : int
        New commands after which a phase found too late may be tried again.
    """

    def __init__(self, robots: int, every: int, *, confirm: int = 8, forget: int = 600) -> None:
        if every < 1 or confirm < 1 or forget < 1:
            raise ValueError(f"every, confirm and forget must be >= 1, got {every}, {confirm}, "
                             f"{forget}")
        self.every = every
        self.confirm = confirm
        self.forget = forget
        self.phase = [0] * robots
        #: The two latest steps at which each robot's state was published (older, newer).
        self._published: list[tuple[int, int]] = [(-1, -1)] * robots
        self._seen: list[object] = [None] * robots
        self._votes = [0] * robots
        self._wanted = [0] * robots
        self._too_late: list[int | None] = [None] * robots
        self._too_late_age = [0] * robots
        #: Phase changes, for the run's statistics.
        self.moves = 0

    def due(self, k: int) -> list[int] | None:
        """The robots whose state step ``k`` publishes (recorded as published); None: all."""
        if self.every == 1:
            return None
        r = k % self.every
        out = [i for i, p in enumerate(self.phase) if p == r]
        for i in out:
            self._published[i] = (self._published[i][1], k)
        return out

    def observe(self, k: int, newest: dict[int, tuple[object, int]]) -> None:
        """Step ``k``'s newest command per robot, as ``(marker, tick)`` pairs.

        ``marker`` tells one command from the next (its ``stamp``), ``tick`` is its ``k``:
        the state it was computed from. Call it with the commands taken at the start of
        step ``k``, before :meth:`due` for ``k`` (step ``k``'s publications are not yet
        out when those commands were sent), or after it: the publication at ``k`` is left
        out either way.
        """
        if self.every == 1:
            return
        for i, (marker, tick) in newest.items():
            if marker == self._seen[i]:
                continue
            self._seen[i] = marker
            older, newer = self._published[i]
            last = newer if newer < k else older  # published before the command was sent
            if self._too_late[i] is not None:
                self._too_late_age[i] += 1
                if self._too_late_age[i] >= self.forget:
                    self._too_late[i] = None
            if tick >= k - 1:  # it used the state of the step before it: the phase is right
                self._votes[i] = 0
                continue
            if last == k - 1:  # published in time for the world, too late for the cycle
                want = (k - 2) % self.every
                self._too_late[i], self._too_late_age[i] = (k - 1) % self.every, 0
            else:
                want = (k - 1) % self.every
                if want == self._too_late[i]:
                    self._votes[i] = 0
                    continue
            if want != self._wanted[i]:  # a vote for another phase than the last one
                self._wanted[i], self._votes[i] = want, 0
            self._votes[i] += 1
            if self._votes[i] >= self.confirm:
                self.phase[i] = want
                self._votes[i] = 0
                self.moves += 1
