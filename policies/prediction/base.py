"""What a predictor of one non-cooperative agent is, and what it predicts (DESIGN §4, steps 2-3).

A predictor fuses an agent's noisy positions and predicts its positions with
their covariance over the horizon. The filters live one per file
(:mod:`~policies.prediction.cv`, :mod:`~policies.prediction.ukf`,
:mod:`~policies.prediction.imm`) and are looked up by name in
:mod:`~policies.prediction.registry`. :func:`policies.radius.sigma_unseen`
gives the risk to use when nothing is attended.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from darrms_env.checks import fail, finite_array, integer, real

MIN_MEAS_STD_M = 1e-3
"""A noiseless sensor (pos_noise_std = 0) would make the innovation covariance
singular once P has converged; this floor keeps it invertible."""


@dataclass(frozen=True, eq=False)
class Prediction:
    """Predicted positions of one agent at ``t + k*step_s``, ``k = 1..H`` (``t``: last update).

    The arrays are copied and made read-only, so a prediction can be shared
    between the players of the game without anyone changing it.
    """

    mean: np.ndarray  # (H, 2) m
    cov: np.ndarray  # (H, 2, 2) m^2
    velocity: np.ndarray  # (2,) m/s, world frame, filtered at the last update
    position: np.ndarray  # (2,) m, world frame, filtered at the last update
    position_cov: np.ndarray  # (2, 2) m^2, its covariance
    velocity_cov: np.ndarray  # (2, 2) m^2/s^2, the filtered velocity's covariance

    def __post_init__(self) -> None:
        h = np.shape(self.mean)[0] if np.ndim(self.mean) == 2 else -1
        shapes = (
            ("mean", (h, 2)),
            ("cov", (h, 2, 2)),
            ("velocity", (2,)),
            ("position", (2,)),
            ("position_cov", (2, 2)),
            ("velocity_cov", (2, 2)),
        )
        for name, shape in shapes:
            a = np.array(getattr(self, name), dtype=float)
            if a.shape != shape or h < 1:
                fail(
                    f"Prediction.{name} shape",
                    a.shape,
                    "mean (H, 2), cov (H, 2, 2), velocity (2,), position (2,), position_cov and velocity_cov (2, 2) with H >= 1",
                )
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    @property
    def sigma_per_step(self) -> np.ndarray:
        """``sqrt(trace(cov_k))`` per knot, metres: the per-knot safety-distance inflation."""
        return np.sqrt(np.trace(self.cov, axis1=1, axis2=2))

    @property
    def sigma_now(self) -> float:
        """``sqrt(trace)`` of the filtered position's covariance at the last update, metres."""
        return float(np.sqrt(np.trace(self.position_cov)))

    def path(self, t_s: np.ndarray, knot_dt_s: float) -> np.ndarray:
        """Mean positions ``(n, 2)`` at times ``t_s`` after the last update.

        Linear between the filtered position (t = 0) and the knots ``k * knot_dt_s``;
        beyond the last knot by constant velocity.
        """
        t_s = np.asarray(t_s, dtype=float)
        knots = np.arange(len(self.mean) + 1) * knot_dt_s
        pos = np.vstack([self.position, self.mean])
        tc = np.minimum(t_s, knots[-1])
        xy = np.stack([np.interp(tc, knots, pos[:, i]) for i in range(2)], axis=-1)
        return xy + (t_s - tc)[:, None] * self.velocity

    def estimation_sigma(self, t_s: np.ndarray) -> np.ndarray:
        """``sqrt(tr P_pos + t^2 tr P_vel)`` at ``t_s``: how far off the *estimate* may put the agent, metres.

        The state's own uncertainty carried forward, without the process noise
        (future manoeuvres) that :attr:`sigma_per_step` adds; the cross term is
        left out, so this is exact for the sensor's first reading and close after.
        """
        t_s = np.asarray(t_s, dtype=float)
        return np.sqrt(np.trace(self.position_cov) + t_s**2 * np.trace(self.velocity_cov))

    @property
    def sigma(self) -> float:
        """The horizon's worst knot, ``max_k sqrt(trace(cov_k))``, metres.

        The maximum (not the mean) so that a radius or margin sized with it
        covers every knot; covariance grows with k, so it is the last knot's.
        """
        return float(self.sigma_per_step.max())

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays held, for the compute accounting of DESIGN §5."""
        return int(
            self.mean.nbytes
            + self.cov.nbytes
            + self.velocity.nbytes
            + self.position.nbytes
            + self.position_cov.nbytes
            + self.velocity_cov.nbytes
        )


@runtime_checkable
class Predictor(Protocol):
    """What the policy needs from a predictor of one non-cooperative agent."""

    def reset(self) -> None: ...

    def update(self, position_xy: np.ndarray, elapsed_s: float, velocity_xy: np.ndarray | None = None) -> None:
        """Predict ``elapsed_s`` (> 0, time since the last update) forward, then fuse a reading.

        The first call initialises; its ``elapsed_s`` is validated but unused.
        The reading is the position and, when given, the sensor's velocity
        ``velocity_xy``; both are fused with the sensor's stated noise
        (``meas_std_m``, ``vel_std_m_s``), and the first call starts the track
        from them with exactly that uncertainty, so a new track is as
        uncertain as its one reading and no more confident.
        """
        ...

    def predict(self, horizon_steps: int, step_s: float) -> Prediction:
        """Positions at ``k * step_s`` after the last update, ``k = 1..horizon_steps``; no mutation."""
        ...

    @property
    def initialized(self) -> bool: ...

    def filtered(self) -> tuple[np.ndarray, np.ndarray]:
        """The filtered world position (m) and velocity (m/s) at the last update, without predicting."""
        ...

    @property
    def state_nbytes(self) -> int: ...


# --- validation, shared by the filters ---------------------------------------------


def check_position(position_xy: np.ndarray, name: str = "position_xy") -> np.ndarray:
    return finite_array(name, position_xy, (2,)).copy()


MAX_SCALAR = 1e6
"""The largest std, rate or time span (s) a filter takes: its squares and the CV model's ``dt**4`` stay finite
(1e200 m of sensor noise overflowed inside filterpy)."""
MAX_HORIZON_STEPS = 10_000
"""The longest prediction: a billion steps asked for 30 GiB."""


def check_positive(name: str, value: float) -> float:
    return real(name, value, 0.0, MAX_SCALAR, open_low=True)


def check_nonnegative(name: str, value: float) -> float:
    return real(name, value, 0.0, MAX_SCALAR)


def check_horizon(horizon_steps: int, step_s: float) -> tuple[int, float]:
    return integer("horizon_steps", horizon_steps, 1, MAX_HORIZON_STEPS), check_positive("step_s", step_s)


def meas_var(meas_std_m: float, name: str = "meas_std_m") -> float:
    """The variance of a sensor channel of stated std (0 allowed, floored at ``MIN_MEAS_STD_M``)."""
    return max(check_nonnegative(name, meas_std_m), MIN_MEAS_STD_M) ** 2


def reading(position_xy: np.ndarray, velocity_xy: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """The checked position and (optional) velocity of one sensor reading."""
    return check_position(position_xy), None if velocity_xy is None else check_position(velocity_xy, "velocity_xy")


def require_initialized(p: Predictor) -> None:
    if not p.initialized:
        raise RuntimeError("predict() called before any update(); feed at least one measurement first")
