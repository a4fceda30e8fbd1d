"""Real time: which robots' states the world publishes at a step (pure).

In real time the world steps every ``dt`` (20 Hz by default) while each agent runs its own
loop at its own rate (10 Hz): a state published between two cycles of its agent is
superseded before the agent reads it. The world therefore publishes each robot's state
once every ``every`` steps (``WorldConfig.state_every``), and it picks, per robot, *which*
step of the ``every``: the one just before that robot's agent cycle, so that the cycle
finds a state at most one step old, as it would at the full rate.

It learns an agent's phase from its commands alone (no clock is compared across hosts, and
nothing on the wire changes): a command that is new at step ``k`` was sent, right after
its cycle, between the world's steps ``k - 1`` and ``k``, so the freshest state for that
cycle is the one of step ``k - 1``. The phase moves only after ``confirm`` new commands
in a row say so (a cycle's jitter around a step's boundary does not make it flip; 8 at
10 Hz: an agent that restarted with another phase is followed within 0.8 s), and a
robot whose agent has sent no command yet keeps phase 0. The world sees a command only at
its steps, so an agent whose cycle falls within the world's jitter of a step's boundary
sometimes finds the older state: up to one period old (100 ms) where the full rate gives
one step (50 ms).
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
        New commands in a row that must show another phase before it moves.
    """

    def __init__(self, robots: int, every: int, *, confirm: int = 8) -> None:
        if every < 1 or confirm < 1:
            raise ValueError(f"every and confirm must be >= 1, got {every}, {confirm}")
        self.every = every
        self.confirm = confirm
        self.phase = [0] * robots
        self._seen: list[object] = [None] * robots
        self._votes = [0] * robots
        self._wanted = [0] * robots
        #: Phase changes, for the run's statistics.
        self.moves = 0

    def due(self, k: int) -> list[int] | None:
        """The robots whose state step ``k`` publishes; None: every robot."""
        if self.every == 1:
            return None
        r = k % self.every
        return [i for i, p in enumerate(self.phase) if p == r]

    def observe(self, k: int, newest: dict[int, object]) -> None:
        """Step ``k``'s newest command marker per robot (a command's ``seq`` or ``stamp``).

        A marker that differs from the one seen at the previous step is a command sent
        since then: its agent's cycle fell between steps ``k - 1`` and ``k``.
        """
        if self.every == 1:
            return
        want = (k - 1) % self.every
        for i, marker in newest.items():
            if marker == self._seen[i]:
                continue
            self._seen[i] = marker
            if want == self.phase[i]:
                self._votes[i] = 0
                continue
            if want != self._wanted[i]:  # a vote for another phase than the last one
                self._wanted[i], self._votes[i] = want, 0
            self._votes[i] += 1
            if self._votes[i] >= self.confirm:
                self.phase[i] = want
                self._votes[i] = 0
                self.moves += 1
