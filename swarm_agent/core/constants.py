"""The float constants of the step's arithmetic, once: as floats and as read-only 0-d arrays.

On numpy columns an operand that is a 0-d float64 array costs numpy about 0.3 us less a call
than a Python float (no conversion of a weak scalar, NEP 50), for the same float64
arithmetic, so the team's code reads its constants as arrays. This table holds each
constant once, by name, in both forms:

* :data:`CONSTANTS`, the floats: the back-ends of :mod:`.kernel` expose them as ``xp.zero``,
  ``xp.half`` ... (the literal on :data:`.kernel.SCALAR`, which the float generator
  :mod:`._gen_scalar` writes back into ``kernel_float.py``);
* :data:`ARRAYS`, the same values as 0-d float64 arrays, read-only (a step cannot change
  what the next one reads): :data:`.kernel.VECTOR`'s ``xp.zero`` ..., and the numpy-only
  code without a back-end (:func:`.kernel_tasks.wrap_team`, :mod:`.fuzzy`,
  :mod:`.kinematics`).

It imports nothing of the package, so every module of the core can read it.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

__all__ = ["ARRAYS", "CONSTANTS", "FLOATS", "Constants"]


class Constants(NamedTuple):
    """The step's constants by name (floats in :data:`FLOATS`, 0-d arrays in :data:`ARRAYS`)."""

    zero: Any
    half: Any
    one: Any
    two: Any
    three: Any
    minus_one: Any
    tiny: Any  # a distance below which a direction is not defined (task 1's detour, obstacle)
    tiny_sq: Any  # (1e-12)^2: a squared distance at which task 2 is at its slot
    half_pi: Any
    pi: Any
    two_pi: Any


FLOATS = Constants(0.0, 0.5, 1.0, 2.0, 3.0, -1.0, 1e-9, 1e-24, 0.5 * math.pi, math.pi,
                   2.0 * math.pi)


def _frozen(v: float) -> Any:
    a = np.array(v)
    a.flags.writeable = False
    return a


ARRAYS = Constants(*(_frozen(v) for v in FLOATS))
#: ``name -> float``: the ``xp.<name>`` constants the float generator writes as literals.
CONSTANTS: dict[str, float] = FLOATS._asdict()
