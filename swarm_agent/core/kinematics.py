"""Differential-drive kinematics, eqs. (1)-(2) of the seed paper.

The wheel sign convention is the paper's: ``theta_dot = (v_L - v_R) / (2 l)``. It is kept
throughout the core; conversion to the usual convention (ROS ``Twist``) happens at the edges,
with :func:`wheels_to_twist` and :func:`twist_to_wheels`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import xp_numpy

__all__ = [
    "integrate_twist",
    "integrate_unicycle",
    "twist_to_wheels",
    "wheels_to_twist",
    "wrap_angle",
]

Array = NDArray[np.float64]

_EPS = float(np.finfo(np.float64).eps)  # np.sinc's stand-in for 0


def wrap_angle(angle: Array | float) -> Array:
    """Wrap angles to the interval [-pi, pi).

    Parameters
    ----------
    angle : ndarray or float
        Angles in rad.

    Returns
    -------
    ndarray
        The same angles, wrapped.
    """
    return (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def wheels_to_twist(v_left: Array, v_right: Array, *, half_axle: float) -> tuple[Array, Array]:
    """Map wheel speeds to (v, omega) with eq. (1).

    Parameters
    ----------
    v_left, v_right : ndarray
        Wheel speeds in the paper's convention, m/s.
    half_axle : float
        ``l``, m.

    Returns
    -------
    v, omega : ndarray
        Forward speed (m/s) and counter-clockwise yaw rate (rad/s).
    """
    v_left = np.asarray(v_left, dtype=float)
    v_right = np.asarray(v_right, dtype=float)
    return 0.5 * (v_left + v_right), (v_left - v_right) / (2.0 * half_axle)


def twist_to_wheels(v: Array, omega: Array, *, half_axle: float) -> tuple[Array, Array]:
    """Map (v, omega) to the paper's wheel pair, the inverse of :func:`wheels_to_twist`.

    Parameters
    ----------
    v, omega : ndarray
        Forward speed (m/s) and counter-clockwise yaw rate (rad/s).
    half_axle : float
        ``l``, m.

    Returns
    -------
    v_left, v_right : ndarray
        Wheel speeds in the paper's convention, m/s.
    """
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    return v + half_axle * omega, v - half_axle * omega


def integrate_unicycle(q: Array, wheels: Array, *, dt: float, half_axle: float) -> Array:
    """Integrate eq. (1) exactly over one step with constant wheel speeds.

    Parameters
    ----------
    q : ndarray of shape (n, 3)
        Poses ``[x, y, theta]``.
    wheels : ndarray of shape (n, 2)
        ``[v_L, v_R]`` held over the step, m/s.
    dt : float
        Step, s.
    half_axle : float
        ``l``, m.

    Returns
    -------
    ndarray of shape (n, 3)
        Poses after the step; headings wrapped to [-pi, pi).

    Notes
    -----
    The wheels map to (v, omega) by eq. (1); :func:`integrate_twist` moves the robot.
    """
    v, omega = wheels_to_twist(wheels[..., 0], wheels[..., 1], half_axle=half_axle)
    return integrate_twist(q, v, omega, dt=dt)


def arc(xp: Any, *, x: Any, y: Any, theta: Any, v: Any, omega: Any, dt: float) -> tuple[Any, ...]:
    """The pose after ``dt`` on the exact arc of a constant ``(v, omega)`` (:func:`integrate_twist`).

    On a back-end ``xp`` of :mod:`.kernel` (floats, numpy columns or compiled). The chord
    ``v dt sin(h) / h`` of the half-angle ``h = omega dt / 2`` as ``np.sinc(h / pi)``
    computes it (``h`` read as eps where it is 0); the heading wrapped to ``[-pi, pi)``.
    """
    half = 0.5 * omega * dt
    u = np.pi * (half / np.pi)
    u = xp.where(u != 0.0, u, _EPS)
    chord = v * dt * (xp.sin(u) / u)
    mid = theta + half
    return (x + chord * xp.cos(mid), y + chord * xp.sin(mid),
            (theta + omega * dt + np.pi) % (2.0 * np.pi) - np.pi)


def integrate_twist(q: Array, v: Array, omega: Array, *, dt: float) -> Array:
    """Move poses along the exact arc of a constant (v, omega) over one step.

    Parameters
    ----------
    q : ndarray of shape (n, 3)
        Poses ``[x, y, theta]``.
    v, omega : ndarray of shape (n,)
        Forward speed, m/s, and counter-clockwise yaw rate, rad/s, held over the step.
    dt : float
        Step, s.

    Returns
    -------
    ndarray of shape (n, 3)
        Poses after the step; headings wrapped to [-pi, pi).

    Notes
    -----
    The robot moves on a circular arc (a straight line when omega = 0):

    .. math:: x' = x + v\\,\\Delta t\\,\\mathrm{sinc}(\\omega\\Delta t/2)\\cos(\\theta+\\omega\\Delta t/2)

    Odometry models (the ``pioneer`` backend) scale v and omega separately, so this takes
    them apart rather than as a wheel pair.
    """
    x, y, th = arc(xp_numpy, x=q[..., 0], y=q[..., 1], theta=q[..., 2], v=v, omega=omega,
                   dt=float(dt))
    out = np.empty_like(q)
    out[..., 0], out[..., 1], out[..., 2] = x, y, th
    return out
