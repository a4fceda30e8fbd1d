"""The decentralized NSB controller: one function for one robot or a whole team.

:func:`control_step` implements the loop of the paper's Fig. 2 for a batch of robots: it
evaluates the three task functions and their Jacobians, adapts ``Lambda_2`` and
``Lambda_3`` (TS fuzzy, fixed, or the oracle that teaches the fuzzy system), composes the
task velocities with eq. (8) and passes the result through the saturation guard. The agent
process calls it with ``n = 1``, the in-process simulator with the team.

The algebra is the closed-form kernel of :mod:`.kernel`, run on Python floats for one robot
and on numpy columns for a team, every composition alike.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from .fuzzy import RuleBase
from .kernel import SCALAR, kernel
from .params import ControllerParams, RobotParams
from .records import ControlInput, Diagnostics, KernelOut, pack_outputs, unpack_outputs
from .sanitize import STOP_SHAPE, sanitize_one, sanitize_team, shape_finite
from .shapes import ShapeState

__all__ = ["ControlInput", "Diagnostics", "KernelOut", "control_step", "control_step_one"]

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    Array = NDArray[np.float64]

# numpy (and the compiled back-end) are imported by the team's functions only: the agent's
# path (control_step_one) runs on Python floats and an agent process never loads numpy.

_NAN3 = (math.nan, math.nan, math.nan)
#: The kernel's result for a step that raised: a stop, flagged invalid.
_FAILED = KernelOut(wl=0.0, wr=0.0, qd=_NAN3, e2=_NAN3, e3=_NAN3, lam2=_NAN3, lam3=_NAN3,
                    contrib=_NAN3, task1_active=False, saturated=False, invalid=True,
                    raw_peak=math.inf, gain_bounded=False)


def control_step_one(
    q: Any,
    wheels: Any,
    phi: Any,
    prev: tuple[Any, Any] | None,
    nxt: tuple[Any, Any] | None,
    obstacle: Any,
    shape: ShapeState,
    *,
    params: ControllerParams,
    robot: RobotParams,
    rulebase: RuleBase | None = None,
) -> KernelOut:
    """One robot on Python floats: the agent's hot path, no arrays in or out.

    Same step as :func:`control_step` for ``n = 1`` (``control_step`` calls this).

    Parameters
    ----------
    q, wheels, phi
        Own pose ``(x, y, theta)``, wheel speeds ``(v_L, v_R)`` in m/s and slot angle.
    prev, nxt
        ``(pose, phi)`` of each ring neighbour, or None where its data is not fresh.
    obstacle
        ``(x, y)`` of the closest sensed robot, or None.
    shape, params, robot, rulebase
        As for :func:`control_step`.

    Returns
    -------
    KernelOut
        Floats; ``wl``, ``wr`` are always finite and within ``robot.wheel_max_speed``. Any
        non-finite input gives a stop flagged ``invalid`` (a non-finite neighbour or obstacle
        is treated as absent).
    """
    if params.gains == "fuzzy" and rulebase is None:
        raise ValueError("gains='fuzzy' needs a rulebase")
    inp, shape = sanitize_one(q, wheels, phi, prev, nxt, obstacle, shape)
    try:
        return kernel(inp, xp=SCALAR, shape=shape, params=params, robot=robot, rulebase=rulebase)
    except (ArithmeticError, ValueError):
        # Python floats raise where numpy would return inf or NaN (e.g. a shape exponent
        # that overflows |cos phi|^m): the same outcome as the guard's, a stop flagged invalid.
        return _FAILED


def _row(a: Any) -> list[Any]:
    """First row of an input field as Python values (one ``tolist``, no copies)."""
    import numpy as np

    if not isinstance(a, np.ndarray):
        a = np.asarray(a)
    r = a.tolist()
    return r[0] if a.ndim > 1 else r


def _step_one(inp: ControlInput, params: ControllerParams, robot: RobotParams,
              rulebase: RuleBase | None, shape: ShapeState) -> tuple[Array, Diagnostics]:
    """One robot given as arrays: :func:`control_step_one` on the first rows."""
    prev = (_row(inp.q_prev), _row(inp.phi_prev)[0]) if _row(inp.prev_valid)[0] else None
    nxt = (_row(inp.q_next), _row(inp.phi_next)[0]) if _row(inp.next_valid)[0] else None
    o = control_step_one(_row(inp.q), _row(inp.wheels), _row(inp.phi)[0], prev, nxt,
                         _row(inp.obstacle), shape, params=params, robot=robot, rulebase=rulebase)
    return unpack_outputs(*pack_outputs(o, 1))


def _step_team(inp: ControlInput, shape: ShapeState, bad_all: bool, params: ControllerParams,
               robot: RobotParams, rulebase: RuleBase | None) -> tuple[Array, Diagnostics]:
    """A team on numpy columns (the in-process simulator), or compiled (``SWARM_JIT=1``)."""
    import numpy as np

    from . import jit, xp_numpy

    if jit.enabled(False) and jit.supports(rulebase):
        return unpack_outputs(*jit.team_step(inp, bad_all, shape, params, robot, rulebase))
    with np.errstate(all="ignore"):
        cols = sanitize_team(inp, bad=bad_all)
        o = kernel(cols, xp=xp_numpy, shape=shape, params=params, robot=robot, rulebase=rulebase)
    return unpack_outputs(*pack_outputs(o, np.shape(inp.q)[0]))


def control_step(
    inp: ControlInput,
    shape: ShapeState,
    *,
    params: ControllerParams,
    robot: RobotParams,
    rulebase: RuleBase | None = None,
) -> tuple[Array, Diagnostics]:
    """Compute wheel commands for a batch of robots, eqs. (5)-(19) and section 4.

    Parameters
    ----------
    inp : ControlInput
        Each robot's own state, its two neighbours and its closest sensed robot.
    shape : ShapeState
        Formation parameters at the current time.
    params : ControllerParams
        Controller settings (composition, gain mode, task parameters).
    robot : RobotParams
        Geometry and saturation.
    rulebase : RuleBase, optional
        TS rule base; required when ``params.gains == "fuzzy"``.

    Returns
    -------
    wheels : ndarray of shape (n, 2)
        ``[v_L, v_R]`` in m/s, always finite and within ``robot.wheel_max_speed``.
    diag : Diagnostics
        Task errors, gains, contributions and guard flags.
    """
    import numpy as np

    if params.gains == "fuzzy" and rulebase is None:
        raise ValueError("gains='fuzzy' needs a rulebase")
    if np.shape(inp.q)[0] == 1:
        return _step_one(inp, params, robot, rulebase, shape)
    bad = False
    if not shape_finite(shape):
        # A non-finite shape reaches no wheel: every robot stops, flagged invalid.
        shape, bad = STOP_SHAPE, True
    return _step_team(inp, shape, bad, params, robot, rulebase)
