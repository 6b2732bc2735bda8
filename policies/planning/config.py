"""Every knob of the follower planner, declared once with its unit, meaning and range."""

from __future__ import annotations

from dataclasses import dataclass

from darrms_env.checks import ParamSet, param
from policies.planning.backends import backend_names


@dataclass(frozen=True)
class PlannerConfig(ParamSet):
    """The follower planner's parameters (``--set planner.NAME=VALUE``).

    ``horizon_s = n_knots * knot_dt_s`` is the planning horizon: 5 s with
    these defaults, 4 s as the DARRMS policy runs it (knots of 0.2 s, on env
    steps). The safety distance lives here (``d_safe_m``, with ``kappa``);
    the radius derives its own from it (:class:`policies.radius.RadiusWeights`).
    """

    SECTION = "planner"

    n_knots: int = param(20, "-", "control intervals N over the horizon", 2, 500)
    # At most 2 s: a knot is one RK4 step of the unicycle, and longer ones misstate its turns. At 5 s every
    # solve of a plain crossing fell back; at 1000 s a fatrop solve never returned, past any timeout.
    knot_dt_s: float = param(0.25, "s", "length of one interval; the horizon is n_knots * knot_dt_s", 1e-3, 2.0)
    d_safe_m: float = param(
        6.0, "m", "required centre distance to another player: collision distance 4 m plus a 2 m margin", 0.0
    )
    kappa: float = param(1.0, "-", "inflation of d_safe_m per metre of the leader's sigma: d_safe_m + kappa*sigma", 0.0)
    max_obstacles: int = param(
        8, "-", "most earlier players one problem avoids; one solver is compiled per active count", 0, 64
    )
    w_goal: float = param(1.0, "1/m", "weight per knot on the pseudo-Huber distance to the goal", 0.0)
    w_terminal: float = param(5.0, "1/m", "extra weight on the last knot's distance to the goal", 0.0)
    goal_delta_m: float = param(5.0, "m", "pseudo-Huber smoothing length", 1e-3)
    w_accel: float = param(0.05, "s^4/m^2", "weight on a^2 per knot", 0.0)
    w_turn: float = param(0.5, "s^2", "weight on omega^2 per knot", 0.0)
    w_speed: float = param(0.01, "s^2/m^2", "weight on (v - v_max)^2 per knot, a nudge against dawdling", 0.0)
    slack_weight: float = param(
        300.0, "1/m", "L1 penalty per metre of safety slack (per knot and slot); must exceed the multipliers", 0.0
    )
    backend: str = param("fatrop", "-", "NLP solver (fatrop: fastest, as robust as IPOPT)", choices=backend_names)
    max_iter: int = param(100, "-", "iteration cap of the NLP solver", 1, 100_000)
    tol: float = param(1.0e-6, "-", "convergence tolerance of the NLP solver", 1e-12)
    jit: bool = param(
        True,
        "-",
        "run the solver compiled to C, built once per machine and cached (DARRMS_SOLVER_CACHE); the interpreter "
        "without a C compiler or with DARRMS_PLANNER_JIT=0; the same plans either way",
    )

    @property
    def horizon_s(self) -> float:
        """The planning horizon ``n_knots * knot_dt_s``, seconds."""
        return self.n_knots * self.knot_dt_s
