"""Team-size bounds, in one place for every host: swarm sim, swarm run, world-sim, agents.

A team is a ring of at least two robots (each robot has a previous and a next neighbour
that are not itself). Ids are 0 .. ``MAX_ROBOTS - 1``: four digits in a key expression
(``swarm/{team}/robot/{id}/...``, :mod:`swarm_agent.bus.keys`).
"""

from __future__ import annotations

__all__ = ["MAX_ROBOTS", "MAX_SIM_ROBOTS", "MIN_ROBOTS", "check_team_size"]

#: Smallest team: a ring needs two robots.
MIN_ROBOTS = 2
#: Largest team on the bus (swarm run, world-sim, swarm-agent): ids have at most four digits.
MAX_ROBOTS = 10_000
#: Largest team of the in-process simulator (swarm sim), which puts no id on a key; a run is
#: also refused when its memory estimate exceeds what is available (swarm sim).
MAX_SIM_ROBOTS = 1_000_000


def check_team_size(robots: object, *, what: str = "--robots", hi: int = MAX_ROBOTS,
                    lo: int = MIN_ROBOTS) -> int:
    """Return ``robots`` if it is an integer in [lo, hi] (default [MIN_ROBOTS, MAX_ROBOTS]).

    ``lo = 0`` checks a number of robots out of a team (e.g. how many get their own channels).

    Raises
    ------
    ValueError
        Naming ``what`` and the allowed range.
    """
    ok = isinstance(robots, int) and not isinstance(robots, bool)
    if not (ok and lo <= robots <= hi):  # type: ignore[operator]
        raise ValueError(f"{what} must be an integer in [{lo}, {hi}], "
                         f"got {robots!r}")
    return int(robots)  # type: ignore[call-overload]
