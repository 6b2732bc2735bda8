"""Steps 2-3 of Algorithm 1: each agent's tracks of the non-cooperative agents it perceives, and their predictions."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from policies.base import ComputeAccounting
from policies.darrms.perception import Neighbour
from policies.planning import Trajectory
from policies.prediction import Prediction, Predictor, make_predictor

TURN_BASELINE_STEPS = 5
"""Steps between the two filtered headings a track's turn rate is measured from (0.5 s at dt = 0.1 s)."""
HEADING_NBYTES = 3 * 8
"""Bytes a track keeps per update for its turn rate: step, heading and speed."""


@dataclass
class _Track:
    predictor: Predictor
    last_step: int
    headings: deque[tuple[int, float, float]] = field(default_factory=lambda: deque(maxlen=TURN_BASELINE_STEPS + 1))
    """``(step, heading, speed)`` of the filtered velocity at the last updates."""


class Tracks:
    """Every ``(agent, target)`` predictor, and this step's predictions (made once, counted once).

    ``meas_std_m`` and ``vel_std_m_s`` are the sensor's stated noise (the env
    config's ``pos_noise_std`` and ``vel_noise_std``): a track starts from one
    reading with exactly that uncertainty and fuses position and velocity
    readings at every step.
    """

    def __init__(
        self,
        predictor: str,
        meas_std_m: float,
        dt_s: float,
        horizon: tuple[int, float],
        accounting: ComputeAccounting,
        *,
        vel_std_m_s: float,
    ) -> None:
        self.predictor, self.meas_std_m, self.vel_std_m_s, self.dt_s = predictor, meas_std_m, vel_std_m_s, dt_s
        self.n_knots, self.knot_dt_s = horizon  # the planner's knots: predictions land on them
        self.accounting = accounting
        self.step = 0
        self._tracks: dict[tuple[str, int], _Track] = {}
        self._predictions: dict[tuple[str, int], Prediction] = {}

    def update(self, step: int, agents: list[str], seen: dict[str, list[Neighbour]]) -> None:
        """Fuse this step's readings of every perceived non-cooperative agent."""
        self.step = step
        self._predictions = {}
        for a in agents:
            for n in seen[a]:
                if n.noncoop:
                    self._fuse(a, n)

    def _fuse(self, agent: str, n: Neighbour) -> None:
        key = (agent, n.id)
        track = self._tracks.get(key)
        if track is None:
            predictor = make_predictor(self.predictor, meas_std_m=self.meas_std_m, vel_std_m_s=self.vel_std_m_s)
            track = _Track(predictor, self.step - 1)
            self._tracks[key] = track
        try:
            track.predictor.update(n.pos, (self.step - track.last_step) * self.dt_s, velocity_xy=n.vel)
            _, vel = track.predictor.filtered()
        except Exception:  # noqa: BLE001 - a failing filter (e.g. LinAlgError) must not end the episode
            self._drop(key)
            return
        track.last_step = self.step
        track.headings.append((self.step, math.atan2(vel[1], vel[0]), math.hypot(vel[0], vel[1])))
        self.accounting.prediction_bytes += track.predictor.state_nbytes + n.pos.nbytes + n.vel.nbytes + HEADING_NBYTES

    def prediction(self, agent: str, target: int) -> Prediction | None:
        """``agent``'s prediction of ``target`` this step, if it tracks it now."""
        key = (agent, target)
        track = self._live(key)
        if track is None:
            return None
        if key not in self._predictions:
            try:
                pred = track.predictor.predict(self.n_knots, self.knot_dt_s)
            except Exception:  # noqa: BLE001 - see _fuse
                pred = None
            if pred is None or not _finite(pred.mean, pred.cov, pred.position, pred.velocity):
                self._drop(key)
                return None
            self.accounting.prediction_bytes += pred.nbytes
            self._predictions[key] = pred
        return self._predictions[key]

    def sigma(self, agent: str, target: int) -> float | None:
        """``agent``'s horizon sigma of ``target`` this step (:attr:`Prediction.sigma`), if it tracks it now.

        From this step's prediction when one was made; else from the
        predictor's ``horizon_sigma`` when it has one (the CV filter's closed
        form, counted by what it processes), rather than a full prediction.
        """
        key = (agent, target)
        track = self._live(key)
        closed_form = getattr(track.predictor, "horizon_sigma", None) if track is not None else None
        if key in self._predictions or closed_form is None:
            pred = self.prediction(agent, target)
            return None if pred is None else pred.sigma
        try:
            sigma, nbytes = closed_form(self.n_knots, self.knot_dt_s)
        except Exception:  # noqa: BLE001 - see _fuse
            sigma, nbytes = math.nan, 0
        if not math.isfinite(sigma):
            self._drop(key)
            return None
        self.accounting.prediction_bytes += nbytes
        return sigma

    def filtered(self, agent: str, target: int) -> tuple[np.ndarray, np.ndarray] | None:
        """``agent``'s filtered position and velocity of ``target`` this step (no prediction made), if it tracks it now."""
        track = self._live((agent, target))
        if track is None:
            return None
        try:
            est = track.predictor.filtered()
        except Exception:  # noqa: BLE001 - see _fuse
            est = None
        if est is None or not _finite(*est):
            self._drop((agent, target))
            return None
        return est

    def motion(self, agent: str, target: int) -> tuple[np.ndarray, np.ndarray, float] | None:
        """``agent``'s filtered position, velocity and turn rate (rad/s) of ``target`` this step, if tracked now.

        The turn rate is the filtered heading's change over the last
        ``TURN_BASELINE_STEPS``, shrunk toward 0 by twice the spread the
        sensor's velocity noise gives it: at 5 m/s of noise it is 0 (a straight
        line), at 0.5 m/s an erratic driver's 1 rad/s turn shows.
        """
        est = self.filtered(agent, target)
        if est is None:
            return None
        headings = self._tracks[(agent, target)].headings
        (s0, th0, v0), (s1, th1, v1) = headings[0], headings[-1]
        span_s, speed = (s1 - s0) * self.dt_s, min(v0, v1)
        if span_s <= 0.0 or speed < 1.0:
            return (*est, 0.0)
        omega = math.remainder(th1 - th0, math.tau) / span_s
        noise = 2.0 * math.sqrt(2.0) * self.vel_std_m_s / speed / span_s
        return (*est, math.copysign(max(abs(omega) - noise, 0.0), omega))

    def _live(self, key: tuple[str, int]) -> _Track | None:
        """The track of ``key`` if it was updated this step (a reading now), else ``None``."""
        track = self._tracks.get(key)
        return track if track is not None and track.last_step == self.step else None

    def _drop(self, key: tuple[str, int]) -> None:
        """Forget a track whose predictor failed (counted): the next reading starts a fresh one."""
        self._tracks.pop(key, None)
        self._predictions.pop(key, None)
        self.accounting.prediction_failures += 1

    def leader(self, members: list[str], leader_id: int) -> Trajectory | None:
        """The leader's trajectory as the first member attending it predicts it.

        Members are cooperatively connected, so the prediction reaches the rest
        of the component as a message.
        """
        for a in members:
            pred = self.prediction(a, leader_id)
            if pred is not None:
                return leader_trajectory(pred)
        return None


def _finite(*arrays: np.ndarray) -> bool:
    return all(bool(np.isfinite(a).all()) for a in arrays)


def leader_trajectory(pred: Prediction) -> Trajectory:
    """A prediction of knots 1..N as the planner's trajectory of knots 0..N; knot 0 is the filtered position now."""
    positions = np.vstack([pred.position, pred.mean])
    sigma = np.concatenate([[pred.sigma_now], pred.sigma_per_step])
    return Trajectory(positions, sigma)
