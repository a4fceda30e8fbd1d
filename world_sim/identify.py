"""Identification of the TS consequents from a saturation-aware oracle (docs/fuzzy.md).

The paper does not publish its 128 rules' coefficients ("tuned by the fuzzy identification
process of [16]"). This module regenerates them by a fixed, seeded procedure:

1. Run the in-process simulator with ``gains="oracle"`` on S1 (two seeds), S2, S3 and S4.
   At every step the oracle takes, per robot, the largest common scale ``s`` in [0, 1] of
   the gain bounds for which the composed wheel command stays below
   ``saturation_margin * wheel_max_speed`` (closed form: the command is affine in ``s``).
2. Record the fuzzy inputs (``sigma_tilde``, current wheel speeds) and the oracle's gains.
3. Fit every rule's first-order consequent by regularised least squares on the TS
   regressors (firing strength times normalised inputs), pulling rules that see no data
   toward the mean gain.
4. Dataset aggregation (DAgger): run the same scenarios closed-loop with the fitted fuzzy
   gains, label every visited state with the oracle's gains (the oracle is evaluated in the
   fuzzy loop's states, it does not act), add these samples and refit. Repeat
   ``dagger_rounds`` times. The oracle alone never visits the states where the fitted
   system over-asks (large errors with wheels near the limit); these rounds teach them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core import ControllerParams, FuzzySystem, RobotParams, RuleBase, get_scenario
from swarm_agent.core.fuzzy import N_RULES

from .engine import simulate

__all__ = ["IDENTIFICATION_LAW", "IDENTIFICATION_RUNS", "fit_system", "identify"]

Array = NDArray[np.float64]

#: (scenario, seed, duration s) of the closed-loop oracle runs.
IDENTIFICATION_RUNS: tuple[tuple[str, int, float], ...] = (
    ("S1", 11, 120.0), ("S1", 12, 120.0), ("S2", 0, 300.0), ("S3", 0, 300.0), ("S4", 0, 300.0),
)
#: The control law of the identification's runs: the default controller with the departures
#: that came after the shipped rule base's identification turned off (issue 28: the deadlock
#: resolution and its committed branch, the far-from-slot gain floor, the reach bound, the
#: headway's capped closing speed and the detour's moving side). Under this law ``swarm fuzzy
#: identify`` regenerates the shipped rule base; the default's later switches change how a
#: rule base is used, not which one. Recorded in the rule base's ``meta["law"]``.
IDENTIFICATION_LAW: dict[str, float | bool] = {
    "deadlock_turn": 0.0,
    "approach_gain": 0.0,
    "headway_cap": False,
    "detour_moving_side": False,
    "deadlock_commit": False,
    "reach_period": 0.0,
}
ERROR_UNIVERSE_2 = (30.0, 30.0, float(np.pi))
ERROR_UNIVERSE_3 = (60.0, 60.0, float(np.pi))
WHEEL_UNIVERSE = 2.0  # m/s: the paper's +-2000 mm/s
#: Rounds of dataset aggregation after the oracle-only fit.
DAGGER_ROUNDS = 0


def fit_system(
    errors: Array,
    wheels: Array,
    targets: Array,
    *,
    error_universe: tuple[float, float, float],
    wheel_universe: float,
    ridge: float = 1e-3,
    over_weight: float = 30.0,
    iterations: int = 6,
) -> tuple[FuzzySystem, dict[str, float]]:
    """Least-squares fit of the 128 first-order consequents.

    Parameters
    ----------
    errors : ndarray of shape (N, 3)
        Task errors.
    wheels : ndarray of shape (N, 2)
        Wheel speeds at the same samples, m/s.
    targets : ndarray of shape (N, 3)
        Gains to reproduce.
    error_universe, wheel_universe
        Universes of discourse (half-widths).
    ridge : float
        Weight of the pull toward a constant consequent equal to the mean target.
    over_weight : float
        Weight of samples where the fit overestimates the target (a gain above the oracle's
        risks saturation; one below only slows convergence), applied by iterative
        reweighting.
    iterations : int
        Number of reweighted least-squares passes (1 is plain least squares).

    Returns
    -------
    system : FuzzySystem
        The fitted system.
    stats : dict
        RMSE and the share of overestimating samples per output, and the sample count.
    """
    probe = FuzzySystem(error_universe, wheel_universe, np.zeros((N_RULES, 3, 6)))
    chunks = []
    for lo in range(0, errors.shape[0], 20000):
        w, x1 = probe.regressors(errors[lo:lo + 20000], wheels[lo:lo + 20000])
        chunks.append((w[:, :, None] * x1[:, None, :]).reshape(w.shape[0], -1))
    Phi = np.concatenate(chunks)
    prior = np.zeros((N_RULES, 6))
    coef = np.zeros((N_RULES * 6, 3))
    for k in range(3):
        sw = np.ones(Phi.shape[0])
        for _ in range(iterations):
            A = Phi.T @ (Phi * sw[:, None])
            b = Phi.T @ (sw * targets[:, k])
            prior[:, 5] = targets[:, k].mean()
            mu = ridge * max(1.0, float(np.trace(A)) / A.shape[0])
            coef[:, k] = np.linalg.solve(A + mu * np.eye(A.shape[0]), b + mu * prior.reshape(-1))
            sw = np.where(Phi @ coef[:, k] > targets[:, k], over_weight, 1.0)
    system = FuzzySystem(error_universe, wheel_universe, coef.reshape(N_RULES, 6, 3).transpose(0, 2, 1).copy())
    resid = Phi @ coef - targets
    rmse = np.sqrt(np.mean(resid**2, axis=0))
    over = np.mean(resid > 0.05, axis=0)
    return system, {"rmse_x": float(rmse[0]), "rmse_y": float(rmse[1]),
                    "rmse_theta": float(rmse[2]), "over_0.05_x": float(over[0]),
                    "over_0.05_y": float(over[1]), "over_0.05_theta": float(over[2]),
                    "samples": int(errors.shape[0])}


def identify(
    *,
    params: ControllerParams | None = None,
    robot: RobotParams | None = None,
    dt: float = 0.1,
    stride: int = 5,
    runs: tuple[tuple[str, int, float], ...] = IDENTIFICATION_RUNS,
    dagger_rounds: int = DAGGER_ROUNDS,
    progress: Callable[[str], None] | None = None,
) -> RuleBase:
    """Regenerate the rule base; deterministic for fixed arguments.

    Parameters
    ----------
    params : ControllerParams, optional
        Controller settings; ``gains`` is forced to ``"oracle"``. None: the default
        controller with ``IDENTIFICATION_LAW`` applied.
    robot : RobotParams, optional
        Robot geometry.
    dt : float
        Control period of the training runs, s.
    stride : int
        Keep every ``stride``-th step of each run.
    runs : tuple
        ``(scenario, seed, duration)`` of each training run.
    dagger_rounds : int
        Rounds of dataset aggregation after the first fit (0: oracle runs only).
    progress : callable, optional
        Called with a line of text before each training run and after each fit.

    Returns
    -------
    RuleBase
        Both systems, with the procedure and fit statistics in ``meta``.
    """
    p = (params or ControllerParams().replace(**IDENTIFICATION_LAW)).replace(gains="oracle")
    r = robot or RobotParams()
    e2, e3, wh, l2, l3 = [], [], [], [], []

    total = len(runs) * (1 + dagger_rounds)
    done = [0]

    def collect(rulebase: RuleBase | None) -> None:
        for name, seed, duration in runs:
            done[0] += 1
            if progress is not None:
                which = "oracle" if rulebase is None else "fuzzy"
                progress(f"run {done[0]}/{total}: {name} seed {seed}, {duration:g} s ({which})")
            sc = get_scenario(name)
            fuzzy = rulebase is not None
            log = simulate(sc, robots=sc.robots, duration=duration, dt=dt, seed=seed,
                           params=p.replace(gains="fuzzy") if fuzzy else p, robot=r,
                           rulebase=rulebase, teacher=p if fuzzy else None)
            lam2 = log.lam2_teacher if log.lam2_teacher is not None else log.lam2
            lam3 = log.lam3_teacher if log.lam3_teacher is not None else log.lam3
            now = np.concatenate([np.zeros((1, sc.robots, 2)), log.wheels[:-1]], axis=0)
            sel = slice(0, None, stride)
            e2.append(log.sigma2_err[sel].reshape(-1, 3))
            e3.append(log.sigma3_err[sel].reshape(-1, 3))
            wh.append(now[sel].reshape(-1, 2))
            l2.append(lam2[sel].reshape(-1, 3))
            l3.append(lam3[sel].reshape(-1, 3))

    def fit() -> tuple[RuleBase, dict[str, float], dict[str, float]]:
        wheels = np.concatenate(wh)
        sys2, st2 = fit_system(np.concatenate(e2), wheels, np.concatenate(l2),
                               error_universe=ERROR_UNIVERSE_2, wheel_universe=WHEEL_UNIVERSE)
        sys3, st3 = fit_system(np.concatenate(e3), wheels, np.concatenate(l3),
                               error_universe=ERROR_UNIVERSE_3, wheel_universe=WHEEL_UNIVERSE)
        return RuleBase(lambda2=sys2, lambda3=sys3, meta={}), st2, st3

    collect(None)
    rb, st2, st3 = fit()
    for rnd in range(dagger_rounds):
        if progress is not None:
            progress(f"round {rnd}: {st2['samples']} samples, rmse_x {st2['rmse_x']:.4f}")
        collect(rb)
        rb, st2, st3 = fit()
    meta: dict[str, Any] = {
        "procedure": "closed-loop oracle runs, ridge least squares, dataset aggregation "
                     "(world_sim/identify.py)",
        "runs": [list(x) for x in runs],
        "dagger_rounds": dagger_rounds,
        "dt": dt,
        "stride": stride,
        "law": {k: getattr(p, k) for k in IDENTIFICATION_LAW},
        "saturation_margin": p.saturation_margin,
        "tracking_gain_max": p.tracking_gain_max,
        "sync_gain_max": p.sync_gain_max,
        "fit_lambda2": st2,
        "fit_lambda3": st3,
        "units": {"sigma2_xy": "m (scaled by A^-1)", "sigma_theta": "rad", "wheels": "m/s"},
    }
    return RuleBase(lambda2=rb.lambda2, lambda3=rb.lambda3, meta=meta)
