"""Calibration of the predicted uncertainty: does the kappa-sigma band cover the true future position?

The band (DESIGN §4b). At knot ``k`` of the horizon the predictor gives the mean
``m_k`` and the position covariance ``P_k``; ``sigma_k = sqrt(trace P_k)``. The
band holds when the true position ``x_k`` satisfies ``|x_k - m_k| <= kappa * sigma_k``.
If the error were Gaussian with covariance ``P_k``, the probability of that is
``P(l1 z1^2 + l2 z2^2 <= kappa^2 (l1 + l2))`` (``l``: eigenvalues of ``P_k``), which
depends on the shape only between two extremes (:func:`band_rate_bounds`):

- ``kappa = 2`` (the radius's and the safety check's band): 95.4 % (all variance
  along one axis, ``P(|z| <= 2)``) to 98.2 % (isotropic, ``1 - exp(-4)``). The
  stated rate is the lower end, **95.4 %**: the band covers at least that.
- ``kappa = 1`` (the planner's band): 63.2 % (isotropic, ``1 - exp(-1)``) to 68.3 %.

The test drives the env's own dynamics (:func:`darrms_env.step`) with its own
non-cooperative behaviours (``straight`` and ``erratic``, at the config's erratic
parameters) and with a constant-turn-rate driver, adds the env's sensor noise
(i.i.d. Gaussian, ``pos_noise_std`` on positions and ``vel_noise_std`` on
velocities, as :mod:`darrms_env.observation` does), runs the default predictor,
and compares every knot of the 4 s horizon (the policy's 20 knots of 0.2 s) with
the true future, for tracks 1, 5 and 20 readings old (a new track is where the
band used to be overconfident).

Tolerance. Each cell (driver, noise, age, knot) holds ``N_TRIALS`` independent
trials, so its coverage is binomial: with ``p = 0.954`` and ``N = 150`` its
standard error is 1.7 %. A cell fails when it lies more than ``Z = 3.5`` standard
errors below the stated rate (at most 6 % below it). With 540 cells per kappa a
calibrated band would still trip a 3.5-sigma cell with probability about
540 * 2.3e-4 = 0.13 for an unlucky seed set; the seeds are fixed, so the test is
deterministic, and the pooled check over all knots of a cell is far tighter.

``python -m tests.test_calibration`` prints the coverage table of every predictor.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from scipy.stats import chi2, norm

from darrms_env import ControlBounds, DarrmsConfig, get_noncoop_behavior, step
from policies.darrms.params import DarrmsParams
from policies.prediction import make_predictor

N_TRIALS = 150
Z = 3.5
NOISES = (0.5, 2.0, 5.0)  # pos_noise_std (m) = vel_noise_std (m/s)
DRIVERS = ("straight", "turning", "erratic")
AGES = (1, 5, 20)  # readings fused when the prediction is made
N_KNOTS, KNOT_DT_S = 20, 0.2  # the policy's horizon: 4 s
BURN_IN = 20  # steps driven before the first reading (the agent is already under way)
TURN_RATES = (0.15, 0.5)  # rad/s, magnitude range of the constant-turn driver


def band_rate_bounds(kappa: float) -> tuple[float, float]:
    """Gaussian probability of ``|e| <= kappa sqrt(trace P)``: (min, max) over the shapes of ``P``."""
    isotropic = float(chi2.cdf(2 * kappa**2, 2))
    one_axis = float(2 * norm.cdf(kappa) - 1)
    return min(isotropic, one_axis), max(isotropic, one_axis)


def drive(driver: str, cfg: DarrmsConfig, n_steps: int, rng: np.random.Generator) -> np.ndarray:
    """True positions ``(n_steps + 1, N_TRIALS, 2)`` and velocities of ``N_TRIALS`` agents under the env's dynamics."""
    n = N_TRIALS
    bounds = ControlBounds.from_config(cfg)
    heading = rng.uniform(-math.pi, math.pi, n)
    states = np.column_stack([rng.uniform(-100, 100, (n, 2)), np.full(n, cfg.noncoop_speed), heading])
    goals = states[:, :2] + 1000.0 * np.column_stack([np.cos(heading), np.sin(heading)])
    goals += rng.normal(0.0, 100.0, (n, 2))  # not dead ahead: the goal seeker turns a little first
    omega = rng.uniform(*TURN_RATES, n) * rng.choice([-1.0, 1.0], n)
    behaviour = None if driver == "turning" else get_noncoop_behavior(driver)(cfg, rng)
    which = np.arange(n)
    out = np.empty((n_steps + 1, n, 4))
    for t in range(n_steps + 1):
        out[t] = states
        if behaviour is None:
            u = np.column_stack([np.zeros(n), omega])
        else:
            u = behaviour.controls(which, states, goals, t, np.empty((0, 4)))
        states = step(states, u, bounds, cfg.dt)
    v = out[..., 2:3] * np.stack([np.cos(out[..., 3]), np.sin(out[..., 3])], axis=-1)
    return np.concatenate([out[..., :2], v], axis=-1)


def coverage(predictor: str, driver: str, noise: float, kappas=(1.0, 2.0), seed: int = 0) -> dict:
    """Per age and kappa, ``(N_KNOTS,)`` covered fractions over ``N_TRIALS`` trials."""
    cfg = DarrmsConfig(n_coop=0, n_noncoop=N_TRIALS, pos_noise_std=noise, vel_noise_std=noise)
    rng = np.random.default_rng([seed, DRIVERS.index(driver), int(noise * 10)])
    stride = round(KNOT_DT_S / cfg.dt)
    n_steps = BURN_IN + max(AGES) + N_KNOTS * stride
    truth = drive(driver, cfg, n_steps, rng)
    readings = truth + rng.normal(size=truth.shape) * np.array([noise, noise, noise, noise])
    hits = {(a, k): np.zeros(N_KNOTS) for a in AGES for k in kappas}
    for i in range(N_TRIALS):
        p = make_predictor(predictor, meas_std_m=noise, vel_std_m_s=noise)
        for age in range(1, max(AGES) + 1):
            t = BURN_IN + age - 1
            p.update(readings[t, i, :2], cfg.dt, velocity_xy=readings[t, i, 2:])
            if age in AGES:
                pred = p.predict(N_KNOTS, KNOT_DT_S)
                future = truth[t + stride : t + stride * N_KNOTS + 1 : stride, i, :2]
                err = np.linalg.norm(future - pred.mean, axis=1)
                for k in kappas:
                    hits[age, k] += err <= k * pred.sigma_per_step
    return {key: h / N_TRIALS for key, h in hits.items()}


def floor(rate: float) -> float:
    return rate - Z * math.sqrt(rate * (1 - rate) / N_TRIALS)


PREDICTOR = DarrmsParams().predictor


@pytest.mark.parametrize("noise", NOISES)
@pytest.mark.parametrize("driver", DRIVERS)
def test_two_sigma_band_covers_the_true_future_at_its_stated_rate(driver: str, noise: float) -> None:
    rate, _ = band_rate_bounds(2.0)
    cov = coverage(PREDICTOR, driver, noise, kappas=(2.0,))
    for age in AGES:
        c = cov[age, 2.0]
        assert c.min() >= floor(rate), (age, np.round(c, 3))
        # Pooled over the knots the band is at its rate or above.
        assert c.mean() >= rate - 0.02, (age, c.mean())


def test_band_rate_bounds_match_the_gaussian_extremes() -> None:
    lo, hi = band_rate_bounds(2.0)
    assert lo == pytest.approx(0.9545, abs=1e-4) and hi == pytest.approx(1 - math.exp(-4), abs=1e-6)
    lo, hi = band_rate_bounds(1.0)
    assert lo == pytest.approx(1 - math.exp(-1), abs=1e-6) and hi == pytest.approx(0.6827, abs=1e-4)
    # Monte Carlo over a skewed shape lands between the extremes.
    rng = np.random.default_rng(0)
    e = rng.normal(size=(200_000, 2)) * np.sqrt([3.0, 1.0])
    c = np.mean(np.linalg.norm(e, axis=1) <= 2.0 * 2.0)
    assert band_rate_bounds(2.0)[0] < c < band_rate_bounds(2.0)[1]


def table(predictors=("cv", "ukf", "imm"), knots_s=(1.0, 2.0, 4.0)) -> str:
    """Markdown table: predictor x driver x noise x age x knot -> coverage at kappa 1 and 2."""
    lo1, lo2 = band_rate_bounds(1.0)[0], band_rate_bounds(2.0)[0]
    rows = [
        f"| predictor | driver | noise | age | knot | cov k=1 (target >= {lo1:.3f}) | cov k=2 (target >= {lo2:.3f}) |",
        "|---|---|---|---|---|---|---|",
    ]
    for pr in predictors:
        for d in DRIVERS:
            for noise in NOISES:
                cov = coverage(pr, d, noise)
                for age in AGES:
                    for ks in knots_s:
                        j = round(ks / KNOT_DT_S) - 1
                        c1, c2 = cov[age, 1.0][j], cov[age, 2.0][j]
                        rows.append(f"| {pr} | {d} | {noise:g} | {age} | {ks:g} s | {c1:.3f} | {c2:.3f} |")
    return "\n".join(rows)


if __name__ == "__main__":
    print(table(tuple(sys.argv[1:]) or ("cv", "ukf", "imm")))
