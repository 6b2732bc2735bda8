"""The attention radius: ``r_att = argmin_r J(r; sigma, n, gamma)`` on ``[R_min, R_max]`` with ``sigma(r) <= Sigma_max``.

This is step 7 of the DARRMS policy (DESIGN.md section 4; paper eq. (resource-optimization)
and section "Convergence"). The cost, in metres, is ::

    J(r) = alpha * n_eff * r**2  +  w_risk * s * softplus((d_req - r) / s)
    d_req = v_close * horizon_s + d_safe + kappa * sigma
    n_eff = max(1, n)

- ``alpha * n_eff * r**2`` is the resource cost of perceiving and processing an area
  that grows as ``r**2``, scaled by the number of agents the agent expects to process.
- The softplus is a smooth hinge on "the radius falls short of the required distance"
  ``d_req``: the distance covered at the closing speed over the look-ahead, plus the
  safety distance, plus ``kappa`` standard deviations of prediction uncertainty.
  ``s`` (``softness_m``) is the width of the hinge's bend.
- The strategy ``gamma`` ("opt": goal-seeking, "star": the Stackelberg interaction)
  enters only through the look-ahead ``horizon_s``; :func:`radius_cost` picks
  ``horizon_opt_s`` or the longer ``horizon_star_s``.

Derivatives, with ``p = sigmoid((d_req - r) / s)``::

    J'(r)  = 2 alpha n_eff r - w_risk p
    J''(r) = 2 alpha n_eff + (w_risk / s) p (1 - p)

so ``mu = 2 alpha n_eff <= J'' <= 2 alpha n_eff + w_risk / (4 s) = L``. ``J`` is
``mu``-strongly convex (hence PL with constant ``mu`` and with a unique minimiser on any
interval, the paper's Theorems 1 and 2) and ``L``-smooth, both constants in closed form.

The constraint ``sigma(r) <= Sigma_max`` uses the unseen risk
``sigma_unseen(r) = max(0, (v_max + v_self) * horizon_s + d_safe - r)``: a worst-case agent
just beyond ``r`` closing at ``v_max + v_self``. It is non-increasing in ``r``, so the
constraint is the lower bound ``r >= r_sigma`` (:func:`radius_lower_bound`), and the
feasible set is the interval ``[max(R_min, r_sigma), R_max]``.

:func:`optimise_radius` runs projected gradient descent with ``eta = 1 / L``. In one
dimension the map ``r -> r - J'(r) / L`` has slope ``1 - J''/L`` in ``[0, 1 - mu/L]``, and
projection onto an interval is non-expansive, so every step contracts the distance to the
constrained minimiser by at least ``1 - mu/L`` and iterates never overshoot it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import lru_cache
from typing import Protocol

import numpy as np
from scipy.special import expit

from darrms_env.checks import ParamSet, fail, fail_type, flag, integer, param, real
from policies.planning.config import PlannerConfig
from policies.prediction import make_predictor

# --- helpers ------------------------------------------------------------------------------


def _sigmoid(z: float) -> float:
    """Logistic function on a Python float without overflow (the solver loop is scalar)."""
    if z >= 0.0:
        return 1.0 / (1.0 + math.exp(-z))
    e = math.exp(z)
    return e / (1.0 + e)


def _as_output(x: np.ndarray) -> float | np.ndarray:
    return float(x) if x.ndim == 0 else x


# --- required distance and the unseen-risk constraint --------------------------------------


def required_distance(v_close: float, horizon_s: float, sigma: float, d_safe: float, kappa: float) -> float:
    """``d_req = v_close * horizon_s + d_safe + kappa * sigma`` in metres.

    ``v_close`` is the closing speed (m/s, >= 0), ``sigma`` the prediction uncertainty (m),
    ``d_safe`` the safety distance (m), ``kappa`` (>= 0) how many sigmas to add.
    """
    v_close = real("v_close", v_close, 0.0)
    horizon_s = real("horizon_s", horizon_s, 0.0)
    sigma = real("sigma", sigma, 0.0)
    d_safe = real("d_safe", d_safe, 0.0)
    kappa = real("kappa", kappa, 0.0)
    return v_close * horizon_s + d_safe + kappa * sigma


def _unseen_reach(v_self: float, v_max: float, horizon_s: float, d_safe: float) -> float:
    v_self = real("v_self", v_self, 0.0)
    v_max = real("v_max", v_max, 0.0)
    horizon_s = real("horizon_s", horizon_s, 0.0)
    d_safe = real("d_safe", d_safe, 0.0)
    return (v_max + v_self) * horizon_s + d_safe


def sigma_unseen(
    r: float | np.ndarray, v_self: float, v_max: float, horizon_s: float, d_safe: float
) -> float | np.ndarray:
    """Unseen risk ``max(0, (v_max + v_self) * horizon_s + d_safe - r)`` in metres (vectorised over r).

    How far a worst-case agent, unseen just beyond ``r`` and closing at ``v_max + v_self``,
    would get inside the safety distance within the look-ahead. Non-increasing in ``r``.
    """
    reach = _unseen_reach(v_self, v_max, horizon_s, d_safe)
    return _as_output(np.maximum(0.0, reach - np.asarray(r, dtype=float)))


def radius_lower_bound(sigma_max: float, v_self: float, v_max: float, horizon_s: float, d_safe: float) -> float:
    """``r_sigma``: the smallest radius with ``sigma_unseen(r) <= sigma_max``, in closed form.

    ``max(0, reach - r) <= sigma_max`` with ``sigma_max >= 0`` holds exactly when
    ``r >= reach - sigma_max``. The result may be negative (no constraint in effect);
    :func:`optimise_radius` takes ``max(R_min, r_sigma)``.
    """
    sigma_max = real("sigma_max", sigma_max, 0.0)
    return _unseen_reach(v_self, v_max, horizon_s, d_safe) - sigma_max


@lru_cache(maxsize=64)
def convergence_time_s(
    predictor: str,
    pos_noise_std: float,
    vel_noise_std: float,
    dt_s: float,
    horizon_s: float,
    sigma_max: float,
    speed_m_s: float = 10.0,
    max_s: float = 10.0,
) -> float:
    """Seconds from a track's first reading until its estimate is good to ``sigma_max`` over ``horizon_s``.

    Runs the predictor itself on one reading per ``dt_s`` at the stated sensor
    noise and returns the time of the first reading after which
    :meth:`~policies.prediction.Prediction.estimation_sigma` at ``horizon_s``
    (where the estimated agent may be, from the filtered state's own
    uncertainty) is ``<= sigma_max``. A Kalman filter's covariance does not
    depend on the readings, so noiseless readings of an agent at
    ``speed_m_s`` give it exactly (the polar filters: to their linearisation).
    Capped at ``max_s``. 0 when one reading already suffices.
    """
    p = make_predictor(predictor, meas_std_m=pos_noise_std, vel_std_m_s=vel_noise_std)
    vel = np.array([speed_m_s, 0.0])
    for k in range(int(round(max_s / dt_s)) + 1):
        p.update(vel * k * dt_s, dt_s, velocity_xy=vel)
        if float(p.predict(1, dt_s).estimation_sigma(horizon_s)) <= sigma_max:
            return k * dt_s
    return max_s


# --- the cost ------------------------------------------------------------------------------


@dataclass(frozen=True)
class RadiusCost:
    """``J(r; sigma, n, gamma)`` with every parameter a field (see the module docstring).

    Fields (units): ``alpha`` (cost per m^2, > 0), ``n`` (agents processed, counting the
    agent itself: 1 + the agents currently attended or in its interaction set; ``n_eff =
    max(1, n)``), ``w_risk`` (risk weight, >= 0; cost per metre of shortfall far below
    ``d_req``), ``softness_m`` (> 0), ``v_close`` (m/s, >= 0), ``horizon_s`` (s, >= 0; the
    strategy's look-ahead), ``sigma`` (m, >= 0), ``d_safe_m`` (m, >= 0), ``kappa`` (>= 0).
    Invalid values raise ``ValueError`` naming the field, its value and the allowed range.
    """

    alpha: float
    n: int
    w_risk: float
    softness_m: float
    v_close: float
    horizon_s: float
    sigma: float
    d_safe_m: float
    kappa: float

    def __post_init__(self) -> None:
        checked = {
            "alpha": real("alpha", self.alpha, 0.0, open_low=True),
            "n": integer("n", self.n, 0),
            "w_risk": real("w_risk", self.w_risk, 0.0),
            "softness_m": real("softness_m", self.softness_m, 0.0, open_low=True),
            "v_close": real("v_close", self.v_close, 0.0),
            "horizon_s": real("horizon_s", self.horizon_s, 0.0),
            "sigma": real("sigma", self.sigma, 0.0),
            "d_safe_m": real("d_safe_m", self.d_safe_m, 0.0),
            "kappa": real("kappa", self.kappa, 0.0),
        }
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    @property
    def n_eff(self) -> int:
        return max(1, self.n)

    @property
    def d_req_m(self) -> float:
        """Required distance ``v_close * horizon_s + d_safe + kappa * sigma``."""
        return self.v_close * self.horizon_s + self.d_safe_m + self.kappa * self.sigma

    @property
    def mu(self) -> float:
        """Strong-convexity (hence PL) constant ``2 alpha n_eff``."""
        return 2.0 * self.alpha * self.n_eff

    @property
    def L(self) -> float:  # noqa: N802 - the paper's symbol
        """Smoothness constant ``2 alpha n_eff + w_risk / (4 s)``: the supremum of ``J''``."""
        return self.mu + self.w_risk / (4.0 * self.softness_m)

    def _z(self, r: float | np.ndarray) -> np.ndarray:
        return (self.d_req_m - np.asarray(r, dtype=float)) / self.softness_m

    def value(self, r: float | np.ndarray) -> float | np.ndarray:
        """``J(r)``."""
        r = np.asarray(r, dtype=float)
        risk = self.w_risk * self.softness_m * np.logaddexp(0.0, self._z(r))
        return _as_output(self.alpha * self.n_eff * r * r + risk)

    def grad(self, r: float | np.ndarray) -> float | np.ndarray:
        """``J'(r) = 2 alpha n_eff r - w_risk sigmoid((d_req - r) / s)``."""
        r = np.asarray(r, dtype=float)
        return _as_output(self.mu * r - self.w_risk * expit(self._z(r)))

    def hess(self, r: float | np.ndarray) -> float | np.ndarray:
        """``J''(r) = 2 alpha n_eff + (w_risk / s) p (1 - p)``, in ``[mu, L]``."""
        p = expit(self._z(r))
        return _as_output(self.mu + (self.w_risk / self.softness_m) * p * (1.0 - p))

    def grad_scalar(self, r: float) -> float:
        """``J'(r)`` for one float, without numpy overhead (used in the solver loop)."""
        return self.mu * r - self.w_risk * _sigmoid((self.d_req_m - r) / self.softness_m)


# --- the solver ----------------------------------------------------------------------------


@dataclass(frozen=True)
class RadiusResult:
    """What :func:`optimise_radius` found.

    ``radius_m``: the chosen radius. ``iterations``: gradient steps taken. ``converged``:
    the stopping test certified ``|radius_m - r*| <= tol`` (False when infeasible, since
    nothing is solved). ``feasible``: ``max(R_min, r_sigma) <= R_max``. ``iterates``: the
    start point then every iterate (read-only). ``lower_bound_m``: ``max(R_min, r_sigma)``,
    which exceeds ``radius_m`` exactly when infeasible. ``nbytes``: the problem's data, as a
    solve's are counted (DESIGN §5): its cost parameters, feasible interval and warm start
    taken in, and the radius made, 8 B each.
    """

    radius_m: float
    iterations: int
    converged: bool
    feasible: bool
    iterates: np.ndarray = field(repr=False, compare=False)
    lower_bound_m: float
    nbytes: int = 0


PROBLEM_NBYTES = 8 * (len(fields(RadiusCost)) + 4)
"""One radius update's data (:attr:`RadiusResult.nbytes`): the cost's parameters, ``[lower, r_max]`` and ``r0``
in, the radius out; the same at every update, so sized once."""


def _check_solver_args(r_min: float, r_max: float, r0: float, r_sigma: float, max_iter: int, tol: float) -> tuple:
    r_min = real("r_min", r_min, 0.0)
    r_max = real("r_max", r_max, 0.0)
    if r_min >= r_max:
        fail("r_min", r_min, f"r_min < r_max (= {r_max})")
    r0 = real("r0", r0)  # clipped into the feasible interval
    r_sigma = real("r_sigma", r_sigma, allow_inf=True)
    max_iter = integer("max_iter", max_iter, 0)
    tol = real("tol", tol, 0.0, open_low=True)
    return r_min, r_max, r0, r_sigma, max_iter, tol


def optimise_radius(
    cost: RadiusCost,
    r_min: float,
    r_max: float,
    r0: float,
    r_sigma: float = -math.inf,
    max_iter: int = 200,
    tol: float = 1e-6,
) -> RadiusResult:
    """Projected gradient descent, ``eta = 1/L``, on ``[max(r_min, r_sigma), r_max]``.

    ``r0`` is the warm start (normally the previous radius); it is clipped into the
    feasible interval first. If ``r_sigma > r_max`` no radius meets the unseen-risk bound:
    the result is ``r_max`` with ``feasible=False`` (a runtime situation, never an error).

    Stopping: each step contracts the error by ``q = 1 - mu/L``, so after a step of length
    ``d``, ``|x_new - r*| <= q/(1-q) * d = (L/mu - 1) * d``. The loop stops, ``converged``,
    once that certified bound is ``<= tol`` (metres). With ``w_risk = 0`` one step is exact.
    """
    if not isinstance(cost, RadiusCost):
        fail_type("cost", cost, "a RadiusCost")
    r_min, r_max, r0, r_sigma, max_iter, tol = _check_solver_args(r_min, r_max, r0, r_sigma, max_iter, tol)
    lower = max(r_min, r_sigma)
    nbytes = PROBLEM_NBYTES
    if lower > r_max:
        return RadiusResult(r_max, 0, False, False, _frozen([r_max]), lower, nbytes)

    eta = 1.0 / cost.L
    error_per_step = cost.L / cost.mu - 1.0
    x = min(max(r0, lower), r_max)
    iterates = [x]
    converged = False
    for _ in range(max_iter):
        x_new = min(max(x - eta * cost.grad_scalar(x), lower), r_max)
        iterates.append(x_new)
        step = abs(x_new - x)
        x = x_new
        if error_per_step * step <= tol:
            converged = True
            break
    return RadiusResult(x, len(iterates) - 1, converged, True, _frozen(iterates), lower, nbytes)


def _frozen(values: list[float]) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    arr.setflags(write=False)
    return arr


# --- the weights the DARRMS policy uses ----------------------------------------------------


class SafetyTerms(Protocol):
    """The planner's safety terms the radius derives its own from (a :class:`PlannerConfig` has them)."""

    d_safe_m: float
    kappa: float

    @property
    def horizon_s(self) -> float: ...


@dataclass(frozen=True)
class RadiusWeights(ParamSet):
    """Tunable weights of ``J`` with defaults calibrated to the env defaults (``--set radius.NAME=VALUE``).

    The safety distance, kappa and the interacting horizon have their home in
    the planner (:class:`PlannerConfig`); the radius derives its own from them:

    - interacting look-ahead ``horizon_star_s`` = the planner's ``horizon_s``
      (the planned interaction must see the other agent over its whole horizon);
    - ``d_safe_m`` = the planner's ``d_safe_m + d_buffer_m`` (8 m): the radius
      reaches a little beyond the distance the planner keeps;
    - ``kappa`` = ``kappa_gain *`` the planner's ``kappa`` (2 sigma).

    With ``v_max = 12 m/s`` and ``R in [10, 150] m`` the defaults give about 23 m when calm
    (nothing closing, ``n = 1``), 34 m at full speed from the unseen-risk bound (70 m while
    boxed in by a teammate, ``boxed_in_s``), and
    110-135 m for a head-on closing at 20-24 m/s with sigma of a few metres while
    interacting. ``w_risk / (2 alpha n_eff)`` caps the radius (``J' > 0`` beyond it): 500 m
    for ``n = 1``, 125 m for ``n = 4``.
    """

    SECTION = "radius"

    alpha: float = param(1e-4, "1/m^2", "resource weight; alpha * R_max^2 = 2.25 at 150 m", 0.0, open_low=True)
    w_risk: float = param(0.1, "-", "risk weight: cost per metre of shortfall below d_req", 0.0)
    softness_m: float = param(
        5.0, "m", "width of the softplus bend; smaller is closer to a hinge but raises L", 0.0, open_low=True
    )
    horizon_opt_s: float = param(
        1.5, "s", "look-ahead of gamma_opt (goal seeking); also the unseen-risk bound's horizon", 0.0
    )
    d_buffer_m: float = param(2.0, "m", "radius safety distance beyond the planner's: d_safe_m = planner's + this", 0.0)
    kappa_gain: float = param(2.0, "-", "radius kappa as a multiple of the planner's kappa", 0.0)
    sigma_max_m: float = param(10.0, "m", "Sigma_max, the unseen risk tolerated", 0.0)
    boxed_in_s: float = param(
        1.5,
        "s",
        "unseen-risk look-ahead added while a teammate boxes the agent in: it must make room first (0: off)",
        0.0,
    )

    def d_safe_m(self, planner: SafetyTerms) -> float:
        """Safety distance added to ``d_req`` and to the unseen reach: the planner's plus ``d_buffer_m``."""
        return planner.d_safe_m + self.d_buffer_m

    def kappa(self, planner: SafetyTerms) -> float:
        """Sigmas of prediction uncertainty added to ``d_req``: ``kappa_gain`` times the planner's."""
        return self.kappa_gain * planner.kappa

    def horizon_s(self, planner: SafetyTerms, interacting: bool) -> float:
        """The strategy's look-ahead: the planner's horizon if interacting (gamma*), else ``horizon_opt_s``."""
        return planner.horizon_s if interacting else self.horizon_opt_s

    def lower_bound(
        self,
        planner: SafetyTerms,
        v_self: float,
        v_max: float,
        convergence_s: float = 0.0,
        boxed_in: bool = False,
    ) -> float:
        """``r_sigma`` for these weights: unseen-risk horizon ``horizon_opt_s`` plus the track's convergence time.

        An agent first seen at ``r`` closes at up to ``v_max + v_self`` while its
        new track converges (``convergence_s``, :func:`convergence_time_s`) and
        then over the reaction look-ahead, so ``r >= (v_max + v_self) *
        (convergence_s + horizon_opt_s) + d_safe - sigma_max``.

        ``boxed_in`` (a teammate leaves no room to sidestep) adds ``boxed_in_s``
        to the look-ahead: the agent can evade only once the teammate has moved.
        With 1.5 s of warning, agents flying abreast in a 32-agent ``symmetric``
        crossing were grazed by a driver they saw in time but could not dodge.
        """
        convergence_s = real("convergence_s", convergence_s, 0.0)
        horizon_s = self.horizon_opt_s + convergence_s + (self.boxed_in_s if flag("boxed_in", boxed_in) else 0.0)
        return radius_lower_bound(self.sigma_max_m, v_self, v_max, horizon_s, self.d_safe_m(planner))

    def convergence_s(self, predictor: str, pos_noise_std: float, vel_noise_std: float, dt_s: float) -> float:
        """The convergence time at this sensor noise: estimate good to ``sigma_max_m`` over ``horizon_opt_s``.

        The same look-ahead and tolerance as the unseen-risk bound: a new track is
        "seen" once it is known as well as that bound assumes of an agent.
        """
        return convergence_time_s(predictor, pos_noise_std, vel_noise_std, dt_s, self.horizon_opt_s, self.sigma_max_m)


DEFAULT_PLANNER = PlannerConfig()


def radius_cost(
    weights: RadiusWeights,
    planner: SafetyTerms = DEFAULT_PLANNER,
    *,
    v_close: float,
    sigma: float,
    n: int,
    interacting: bool,
) -> RadiusCost:
    """The cost the DARRMS policy minimises every replanning period.

    ``planner`` holds the safety terms the radius derives from (the policy's
    planner config). ``v_close``: the largest closing speed (m/s) among attended
    agents; an opening speed (negative range rate) carries no closing risk and
    is taken as 0. ``sigma``: prediction uncertainty (m). ``n``: 1 + agents
    attended or in the interaction set. ``interacting`` selects ``gamma*``
    (True) or ``gamma_opt`` (False) and hence the horizon.
    """
    interacting = flag("interacting", interacting)
    v_close = real("v_close", v_close)
    return RadiusCost(
        alpha=weights.alpha,
        n=n,
        w_risk=weights.w_risk,
        softness_m=weights.softness_m,
        v_close=max(0.0, v_close),
        horizon_s=weights.horizon_s(planner, interacting),
        sigma=sigma,
        d_safe_m=weights.d_safe_m(planner),
        kappa=weights.kappa(planner),
    )


def choose_radius(
    weights: RadiusWeights,
    planner: SafetyTerms = DEFAULT_PLANNER,
    *,
    v_close: float,
    sigma: float,
    n: int,
    interacting: bool,
    v_self: float,
    v_max: float,
    r_min: float,
    r_max: float,
    r_prev: float,
    convergence_s: float = 0.0,
    boxed_in: bool = False,
    max_iter: int = 200,
    tol: float = 1e-6,
) -> RadiusResult:
    """:func:`radius_cost` + :meth:`RadiusWeights.lower_bound` + :func:`optimise_radius`, warm-started at ``r_prev``.

    ``convergence_s``: the time a new track needs to converge at the sensor's noise
    (:meth:`RadiusWeights.convergence_s`), added to the lower bound's look-ahead;
    ``boxed_in``: a teammate leaves the agent no room to sidestep (:meth:`RadiusWeights.lower_bound`).
    """
    cost = radius_cost(weights, planner, v_close=v_close, sigma=sigma, n=n, interacting=interacting)
    r_sigma = weights.lower_bound(planner, v_self, v_max, convergence_s, boxed_in)
    return optimise_radius(cost, r_min, r_max, r_prev, r_sigma=r_sigma, max_iter=max_iter, tol=tol)


CALM_NBYTES = 8 * 3
"""A calm update's data (:func:`choose_calm_radius`) with no one perceived: the agent's speed and the calm radius in,
the radius out; with others perceived, their number ``n`` is read too (8 B more)."""


@lru_cache(maxsize=256)
def calm_radius(weights: RadiusWeights, planner: SafetyTerms, r_min: float, r_max: float, n: int = 1) -> float:
    """The minimiser of ``J`` on ``[r_min, r_max]`` with nothing closing and no sigma, for ``n`` agents.

    It depends on the weights and ``n`` alone, so it is solved once for each, not at every update. To 1e-9 m
    where projected gradient descent converges within its 100,000 iterations, as at the default weights; a
    near-flat ``J`` converges slower (at ``alpha = 1e-8``: 64.286 m for a true 64.306 m)."""
    cost = radius_cost(weights, planner, v_close=0.0, sigma=0.0, n=n, interacting=False)
    return optimise_radius(cost, r_min, r_max, r_min, max_iter=100_000, tol=1e-9).radius_m


def choose_calm_radius(
    weights: RadiusWeights,
    planner: SafetyTerms = DEFAULT_PLANNER,
    *,
    n: int = 1,
    v_self: float,
    v_max: float,
    r_min: float,
    r_max: float,
    convergence_s: float = 0.0,
    boxed_in: bool = False,
) -> RadiusResult:
    """:func:`choose_radius` when nothing closes on the agent and it tracks no one (``sigma = 0``), without a solve.

    ``J`` then depends on ``n`` alone (the horizon multiplies a closing speed of
    0), so its minimiser is :func:`calm_radius`, one number per ``n``; ``J`` is
    strongly convex, so its minimiser on ``[max(R_min, r_sigma), R_max]`` is
    that number's projection, and only the lower bound moves, with the agent's
    own speed (and ``boxed_in``). The radius is the solver's, to the solver's
    tolerance; the update reads the speed, ``n`` (when above 1) and the calm
    radius and writes the radius (:data:`CALM_NBYTES`), where a solve reads its
    whole problem.
    """
    r_min, r_max, *_ = _check_solver_args(r_min, r_max, r_min, -math.inf, 0, 1.0)
    n = integer("n", n, 0)
    lower = max(r_min, weights.lower_bound(planner, v_self, v_max, convergence_s, boxed_in))
    r = min(max(calm_radius(weights, planner, r_min, r_max, n), lower), r_max)
    feasible = lower <= r_max  # the projection is exact: converged wherever a radius is feasible
    return RadiusResult(r, 0, feasible, feasible, _frozen([r]), lower, CALM_NBYTES + (8 if n > 1 else 0))
