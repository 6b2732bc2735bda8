"""Step 7 of Algorithm 1: the attention radius, as a strategy chosen once by ``radius_mode``.

Adding a mode is a class here and one entry in :data:`RADIUS_STRATEGIES`.
"""

from __future__ import annotations

import numpy as np

from darrms_env import DarrmsConfig, V
from darrms_env.checks import fail
from policies.darrms.perception import Neighbour, own_velocity
from policies.radius import RadiusWeights, SafetyTerms, choose_calm_radius, choose_radius


class RadiusStrategy:
    """Each agent's radius: a constant one by default; :meth:`update` re-optimises it (adaptive only)."""

    adapts = False

    def __init__(self, cfg: DarrmsConfig) -> None:
        self.cfg = cfg
        self.radii: dict[str, float] = {}

    def initial(self) -> float:
        raise NotImplementedError

    def radius(self, agent: str) -> float:
        """The agent's radius, starting at :meth:`initial` the first time it is asked."""
        return self.radii.setdefault(agent, self.initial())

    def update(
        self,
        agent: str,
        pose: np.ndarray,
        seen: list[Neighbour],
        sigmas: list[float],
        interacting: bool,
    ) -> int:
        """Re-optimise the agent's radius (every replanning period); constant strategies keep it.

        ``sigmas``: the horizon sigma (:attr:`~policies.prediction.Prediction.sigma`) of each
        non-cooperative agent it tracks now. Returns the bytes of the problem solved (0: none)."""
        return 0


class FixedRadius(RadiusStrategy):
    """The paper's baseline: ``fixed_radius_m``, or the config's ``baseline_radius``."""

    def __init__(self, cfg: DarrmsConfig, fixed_radius_m: float | None) -> None:
        super().__init__(cfg)
        # The world's baseline_radius is checked here, not by the config: an env-only world with r_max < 100 m
        # was refused for the sake of a policy it never runs.
        name, radius = (
            ("fixed_radius_m", fixed_radius_m)
            if fixed_radius_m is not None
            else ("baseline_radius", cfg.baseline_radius)
        )
        if not cfg.r_min <= radius <= cfg.r_max:
            fail(name, radius, f"[r_min, r_max] = [{cfg.r_min}, {cfg.r_max}] m")
        self.fixed_radius_m = fixed_radius_m

    def initial(self) -> float:
        return float(self.fixed_radius_m if self.fixed_radius_m is not None else self.cfg.baseline_radius)


class SensorRadius(RadiusStrategy):
    """Attend everything the sensor sees: ``r_obs`` (within ``r_max``)."""

    def initial(self) -> float:
        return float(min(self.cfg.r_obs, self.cfg.r_max))


class AdaptiveRadius(RadiusStrategy):
    """DARRMS: start wide, then minimise ``J(r)`` every period (:func:`policies.radius.choose_radius`).

    The lower bound allows for the track's convergence at the sensor's noise and,
    while a teammate boxes the agent in (:func:`boxed_in`), for the time it takes to make room.
    """

    adapts = True

    def __init__(self, cfg: DarrmsConfig, weights: RadiusWeights, planner: SafetyTerms, predictor: str) -> None:
        super().__init__(cfg)
        self.weights, self.planner = weights, planner
        # How long a new track takes to converge at this sensor's noise: the lower bound allows for it.
        self.convergence_s = weights.convergence_s(predictor, cfg.pos_noise_std, cfg.vel_noise_std, cfg.dt)

    def initial(self) -> float:
        return float(self.cfg.r_max)  # DARRMS starts wide and shrinks once it has looked around

    def update(
        self,
        agent: str,
        pose: np.ndarray,
        seen: list[Neighbour],
        sigmas: list[float],
        interacting: bool,
    ) -> int:
        cfg = self.cfg
        v_close = max((closing_speed(pose, n) for n in seen), default=0.0)
        boxed = boxed_in(pose, seen, 2.0 * cfg.collision_distance, self.weights.horizon_opt_s)
        sigma = max(sigmas, default=0.0)
        common = dict(n=1 + len(seen), v_self=float(pose[V]), v_max=cfg.v_max, r_min=cfg.r_min, r_max=cfg.r_max)
        common.update(convergence_s=self.convergence_s, boxed_in=boxed)
        if v_close <= 0.0 and sigma == 0.0:  # nothing closing, no sigma: J's minimiser is known (no solve)
            result = choose_calm_radius(self.weights, self.planner, **common)
        else:
            result = choose_radius(
                self.weights,
                self.planner,
                v_close=v_close,
                sigma=sigma,
                interacting=interacting,
                r_prev=self.radii[agent],
                **common,
            )
        self.radii[agent] = result.radius_m
        return result.nbytes


def closing_speed(pose: np.ndarray, n: Neighbour) -> float:
    """How fast ``n`` closes on the agent (m/s; negative when opening)."""
    d = n.pos - pose[:2]
    dist = float(np.linalg.norm(d))
    return 0.0 if dist == 0 else float(-(n.vel - own_velocity(pose)) @ d / dist)


def boxed_in(pose: np.ndarray, seen: list[Neighbour], reach_m: float, horizon_s: float) -> bool:
    """Whether a perceived teammate stays within ``reach_m`` of the agent for the next ``horizon_s``.

    ``reach_m`` is twice the collision distance: a sidestep of one collision
    distance clears a driver coming head-on, and toward a teammate that close it
    would bring contact, so the agent must wait for the teammate to make room.
    A teammate that only passes by (crossing, or left behind) frees the room by
    itself. Relative motion is taken straight, so the distance is convex in time
    and checking both ends of the horizon is exact.
    """
    mates = [n for n in seen if not n.noncoop]
    if not mates:
        return False
    rel = np.array([n.pos for n in mates]) - pose[:2]
    later = rel + horizon_s * (np.array([n.vel for n in mates]) - own_velocity(pose))
    return bool(np.any((np.hypot(*rel.T) <= reach_m) & (np.hypot(*later.T) <= reach_m)))


RADIUS_STRATEGIES = {
    "adaptive": lambda cfg, params: AdaptiveRadius(cfg, params.radius, params.planner, params.predictor),
    "fixed": lambda cfg, params: FixedRadius(cfg, params.fixed_radius_m),
    "sensor": lambda cfg, _params: SensorRadius(cfg),
}
"""``radius_mode`` -> strategy factory ``(env config, DarrmsParams)``: the one place the mode is switched."""


def radius_mode_names() -> tuple[str, ...]:
    return tuple(RADIUS_STRATEGIES)
