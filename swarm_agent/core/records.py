"""Records shared by the core's control-step modules: inputs, outputs and diagnostics.

:mod:`.controller` (the entry points), :mod:`.kernel` (the closed forms) and :mod:`.jit` all
speak these types (and the tests' oracle); keeping them here lets each of those modules
import only downward.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    Array = NDArray[np.float64]
    BoolArray = NDArray[np.bool_]
else:
    Array = BoolArray = Any

__all__ = ["FLAG_COLS", "FLOAT_COLS", "ControlInput", "Diagnostics", "KernelIn", "KernelOut",
           "pack_outputs", "store", "unpack_outputs"]


class ControlInput(NamedTuple):
    """What one robot knows at a control instant (batched over robots).

    Attributes
    ----------
    q : ndarray of shape (n, 3)
        Own pose ``[x, y, theta]``.
    wheels : ndarray of shape (n, 2)
        Own current wheel speeds ``[v_L, v_R]``, m/s (input of the fuzzy systems).
    phi : ndarray of shape (n,)
        Own slot angle.
    q_prev, q_next : ndarray of shape (n, 3)
        Poses of the two ring neighbours (robots ``i-1`` and ``i+1``).
    phi_prev, phi_next : ndarray of shape (n,)
        Their slot angles.
    prev_valid, next_valid : ndarray of shape (n,) of bool
        Whether each neighbour's data is fresh.
    obstacle : ndarray of shape (n, 2)
        Closest sensed robot, NaN where none.
    """

    q: Array
    wheels: Array
    phi: Array
    q_prev: Array
    phi_prev: Array
    prev_valid: BoolArray
    q_next: Array
    phi_next: Array
    next_valid: BoolArray
    obstacle: Array


class Diagnostics(NamedTuple):
    """Per-robot diagnostics of one control step.

    Attributes
    ----------
    q_d : ndarray of shape (n, 3)
        Slot pose ``[x_d, y_d, theta_d]``.
    sigma2_err, sigma3_err : ndarray of shape (n, 3)
        ``sigma_tilde_2`` and ``sigma_tilde_3``.
    lam2, lam3 : ndarray of shape (n, 3)
        Gains used.
    contrib : ndarray of shape (n, 3)
        Norm of each task's wheel contribution after projection, m/s.
    task1_active : ndarray of shape (n,) of bool
        Collision avoidance acted.
    saturated : ndarray of shape (n,) of bool
        The guard scaled the command down.
    invalid : ndarray of shape (n,) of bool
        Input or output was not finite; the command is a stop.
    gain_bounded : ndarray of shape (n,) of bool
        The feasibility bound scaled the adapted gains down (``params.gain_bound``).
    raw_peak : ndarray of shape (n,)
        ``max(|v_L|, |v_R|)`` before the guard, m/s.
    """

    q_d: Array
    sigma2_err: Array
    sigma3_err: Array
    lam2: Array
    lam3: Array
    contrib: Array
    task1_active: BoolArray
    saturated: BoolArray
    invalid: BoolArray
    raw_peak: Array
    gain_bounded: BoolArray


class KernelIn(NamedTuple):
    """One control instant's inputs, sanitised (:mod:`.sanitize`): floats or columns ``(n,)``.

    Attributes
    ----------
    q : tuple
        Own pose ``(x, y, theta)``.
    wheels : tuple
        Own wheel speeds ``(v_L, v_R)``, m/s (an input of the fuzzy systems only).
    phi : float or ndarray
        Own slot angle.
    q_prev, q_next : tuple
        Poses of ring neighbours ``i-1`` and ``i+1`` (the robot's own where absent).
    phi_prev, phi_next : float or ndarray
        Their slot angles.
    prev_valid, next_valid : float or ndarray
        1.0 where the neighbour's data is fresh, else 0.0.
    obstacle : tuple
        ``(x, y)`` of the closest sensed robot (a finite placeholder where none).
    present : bool or ndarray
        Whether a closest robot is sensed.
    bad : bool or ndarray
        Own input was not finite: the command is a stop, flagged invalid.
    """

    q: tuple[Any, Any, Any]
    wheels: tuple[Any, Any]
    phi: Any
    q_prev: tuple[Any, Any, Any]
    phi_prev: Any
    prev_valid: Any
    q_next: tuple[Any, Any, Any]
    phi_next: Any
    next_valid: Any
    obstacle: tuple[Any, Any]
    present: Any
    bad: Any


class KernelOut(NamedTuple):
    """Components of the kernel's result (floats or arrays of shape (n,))."""

    wl: Any
    wr: Any
    qd: tuple[Any, Any, Any]
    e2: tuple[Any, Any, Any]
    e3: tuple[Any, Any, Any]
    lam2: tuple[Any, Any, Any]
    lam3: tuple[Any, Any, Any]
    contrib: tuple[Any, Any, Any]
    task1_active: Any
    saturated: Any
    invalid: Any
    raw_peak: Any
    gain_bounded: Any


#: Columns of the packed float outputs: wheels, q_d, sigma2, sigma3, lam2, lam3, contrib, raw_peak.
FLOAT_COLS = 21
#: Columns of the packed flags: task1_active, saturated, invalid, gain_bounded.
FLAG_COLS = 4


def store(o: KernelOut, f: Any, b: Any) -> None:
    """The kernel's output ``o`` into the columns ``f[k]`` (floats) and ``b[k]`` (flags).

    The one text of the packed layout, for every host: ``f`` is the transposed ``(21, n)``
    view of a team's ``(n, 21)`` buffer (each column filled at once, a float broadcast), or
    one robot's row of it in the compiled team loop (:mod:`.jit`).
    """
    f[0], f[1] = o.wl, o.wr
    f[2], f[3], f[4] = o.qd
    f[5], f[6], f[7] = o.e2
    f[8], f[9], f[10] = o.e3
    f[11], f[12], f[13] = o.lam2
    f[14], f[15], f[16] = o.lam3
    f[17], f[18], f[19] = o.contrib
    f[20] = o.raw_peak
    b[0], b[1], b[2], b[3] = o.task1_active, o.saturated, o.invalid, o.gain_bounded


def pack_outputs(o: KernelOut, n: int) -> tuple[Array, BoolArray]:
    """The kernel's output for ``n`` robots as the buffers :func:`unpack_outputs` reads."""
    import numpy as np

    f = np.empty((n, FLOAT_COLS))
    b = np.empty((n, FLAG_COLS), dtype=bool)
    store(o, f.T, b.T)
    return f, b


def unpack_outputs(f: Array, b: BoolArray) -> tuple[Array, Diagnostics]:
    """Wheels and diagnostics as views of the packed outputs.

    ``f`` (n, 21): wheels, q_d, sigma2, sigma3, lam2, lam3, contrib, raw_peak; ``b`` (n, 4):
    task1_active, saturated, invalid, gain_bounded (the layout of :mod:`.jit` too).
    """
    return f[:, 0:2], Diagnostics(
        q_d=f[:, 2:5], sigma2_err=f[:, 5:8], sigma3_err=f[:, 8:11], lam2=f[:, 11:14],
        lam3=f[:, 14:17], contrib=f[:, 17:20], task1_active=b[:, 0], saturated=b[:, 1],
        invalid=b[:, 2], raw_peak=f[:, 20], gain_bounded=b[:, 3])
