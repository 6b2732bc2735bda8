"""Predictors of non-cooperative agents: accuracy, covariance shape, invariances and validation.

Ground truth is exact constant-turn-rate kinematics; every random draw comes
from ``np.random.default_rng(seed)``. Error bounds were set from measured
seed-averaged errors with roughly 1.5x headroom.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from policies.prediction import (
    PREDICTOR_KINDS,
    ConstantVelocityPredictor,
    IMMPredictor,
    Prediction,
    Predictor,
    UnicyclePredictor,
    make_predictor,
)

DT_S = 0.1
SPEED_M_S = 10.0
SEEDS = range(8)


def arc_velocity(theta0: float, omega: float, t_s: np.ndarray) -> np.ndarray:
    """Exact ``(n, 2)`` world velocities along :func:`arc`."""
    th = theta0 + omega * t_s
    return SPEED_M_S * np.stack([np.cos(th), np.sin(th)], axis=1)


def arc(p0: np.ndarray, theta0: float, omega: float, t_s: np.ndarray) -> np.ndarray:
    """Exact ``(n, 2)`` positions of a unicycle at constant speed and turn rate."""
    if omega == 0.0:
        return p0 + SPEED_M_S * t_s[:, None] * np.array([math.cos(theta0), math.sin(theta0)])
    th = theta0 + omega * t_s
    r = SPEED_M_S / omega
    return p0 + r * np.stack([np.sin(th) - math.sin(theta0), math.cos(theta0) - np.cos(th)], axis=1)


def prediction_error(
    kind: str,
    n_meas: int,
    ahead_steps: int,
    omega: float,
    meas_std_m: float = 0.5,
    every: int = 1,
    with_velocity: bool = True,
) -> tuple[float, float]:
    """Seed-averaged error (m) of the ``ahead_steps``-ahead prediction, and the mean sigma.

    Measurements arrive every ``every`` sim steps (``every > 1`` models an
    agent that is only attended now and then); they are positions and, like the
    env's sensor, velocities, both with std ``meas_std_m``.
    """
    errors, sigmas = [], []
    for seed in SEEDS:
        rng = np.random.default_rng(seed)
        n_steps = (n_meas - 1) * every + 1
        theta0, t_s = rng.uniform(-np.pi, np.pi), np.arange(n_steps + ahead_steps) * DT_S
        truth = arc(rng.uniform(-50, 50, 2), theta0, omega, t_s)
        vel = arc_velocity(theta0, omega, t_s)
        p = make_predictor(kind, meas_std_m, meas_std_m)
        for i in range(0, n_steps, every):
            v = vel[i] + rng.normal(0.0, meas_std_m, 2)
            p.update(truth[i] + rng.normal(0.0, meas_std_m, 2), every * DT_S, v if with_velocity else None)
        pred = p.predict(ahead_steps, DT_S)
        errors.append(np.linalg.norm(pred.mean[-1] - truth[n_steps - 1 + ahead_steps]))
        sigmas.append(pred.sigma)
    return float(np.mean(errors)), float(np.mean(sigmas))


def fed(kind: str, n_meas: int, omega: float = 0.3, seed: int = 0, meas_std_m: float = 0.5) -> Predictor:
    return feed(make_predictor(kind, meas_std_m, meas_std_m), n_meas, omega, seed, meas_std_m)


def feed(p: Predictor, n_meas: int, omega: float = 0.3, seed: int = 0, meas_std_m: float = 0.5) -> Predictor:
    """Fuse ``n_meas`` noisy position and velocity readings of an arc into ``p``."""
    rng = np.random.default_rng(seed)
    t_s = np.arange(n_meas) * DT_S
    truth, vel = arc(np.zeros(2), 0.4, omega, t_s), arc_velocity(0.4, omega, t_s)
    z, v = truth + rng.normal(0.0, meas_std_m, truth.shape), vel + rng.normal(0.0, meas_std_m, vel.shape)
    for zi, vi in zip(z, v, strict=True):
        p.update(zi, DT_S, vi)
    return p


# --- accuracy --------------------------------------------------------------------


# Measured (8 seeds, 0.5 m and 0.5 m/s noise), 1 s-ahead error after 5 readings:
# with velocity readings cv 0.64, ukf 0.81, imm 0.69 m; positions only 2.0-2.2 m.
@pytest.mark.parametrize("kind", PREDICTOR_KINDS)
def test_velocity_readings_make_a_young_track_predict_well(kind: str) -> None:
    with_vel, _ = prediction_error(kind, n_meas=5, ahead_steps=10, omega=0.0)
    positions_only, _ = prediction_error(kind, n_meas=5, ahead_steps=10, omega=0.0, with_velocity=False)
    assert with_vel < 1.2, with_vel
    assert positions_only > 2.0 * with_vel, (positions_only, with_vel)


def test_ukf_and_imm_beat_cv_on_a_turning_agent() -> None:
    cv, _ = prediction_error("cv", n_meas=50, ahead_steps=20, omega=0.3)
    ukf, _ = prediction_error("ukf", n_meas=50, ahead_steps=20, omega=0.3)
    imm, _ = prediction_error("imm", n_meas=50, ahead_steps=20, omega=0.3)
    # Measured: cv 6.0 m (it cannot bend), ukf 1.7 m, imm 2.3 m.
    assert ukf < 0.5 * cv, (ukf, cv)
    assert imm < 0.5 * cv, (imm, cv)
    assert ukf < 3.0 and imm < 4.0, (ukf, imm)


# Measured: cv 0.56, ukf 0.53, imm 0.35 m.
@pytest.mark.parametrize(("kind", "bound_m"), [("cv", 1.3), ("ukf", 2.5), ("imm", 1.3)])
def test_sparse_measurements_still_track(kind: str, bound_m: float) -> None:
    # One measurement every 0.5 s exercises elapsed_s != dt and the IMM's rate-based switching.
    err, _ = prediction_error(kind, n_meas=20, ahead_steps=10, omega=0.0, every=5)
    assert err < bound_m, err


@pytest.mark.parametrize("kind", ["ukf", "imm"])
def test_heading_wrap_is_handled(kind: str) -> None:
    """Rotating the whole scene by pi rotates the prediction exactly.

    The original heading crosses +-pi during the run, the rotated one crosses
    0, so a wrap bug in the filter's angle handling would break the symmetry.
    """
    rng = np.random.default_rng(3)
    truth = arc(np.zeros(2), math.pi - 0.5, 0.3, np.arange(60) * DT_S)
    zs = truth + rng.normal(0.0, 0.5, truth.shape)
    a, b = make_predictor(kind), make_predictor(kind)
    for z in zs:
        a.update(z, DT_S)
        b.update(-z, DT_S)
    pa, pb = a.predict(20, DT_S), b.predict(20, DT_S)
    np.testing.assert_allclose(-pa.mean, pb.mean, atol=1e-6)
    np.testing.assert_allclose(pa.cov, pb.cov, atol=1e-5)
    np.testing.assert_allclose(-pa.velocity, pb.velocity, atol=1e-6)
    future = arc(np.zeros(2), math.pi - 0.5, 0.3, np.array([7.9]))[0]
    assert np.linalg.norm(pa.mean[-1] - future) < 8.0


# --- covariance and sigma ----------------------------------------------------------


@pytest.mark.parametrize("kind", PREDICTOR_KINDS)
@pytest.mark.parametrize("n_meas", [1, 3, 5, 40])
def test_covariance_grows_with_horizon(kind: str, n_meas: int) -> None:
    pred = fed(kind, n_meas).predict(30, DT_S)
    assert pred.mean.shape == (30, 2) and pred.cov.shape == (30, 2, 2) and pred.velocity.shape == (2,)
    trace = np.trace(pred.cov, axis1=1, axis2=2)
    assert np.all(np.diff(trace) > 0), trace
    assert np.all(np.linalg.eigvalsh(pred.cov) > 0)


@pytest.mark.parametrize("kind", PREDICTOR_KINDS)
def test_sigma_grows_with_measurement_noise(kind: str) -> None:
    quiet = fed(kind, 40, meas_std_m=0.5).predict(10, DT_S)
    noisy = fed(kind, 40, meas_std_m=2.0).predict(10, DT_S)
    assert noisy.sigma > quiet.sigma
    assert np.all(noisy.sigma_per_step > quiet.sigma_per_step)


def test_sigma_is_the_worst_knot_and_nbytes_counts_the_arrays() -> None:
    pred = fed("imm", 30).predict(15, DT_S)
    assert pred.sigma == pytest.approx(float(np.max(np.sqrt(np.trace(pred.cov, axis1=1, axis2=2)))))
    assert pred.sigma == pytest.approx(pred.sigma_per_step[-1])
    assert pred.nbytes == (15 * 2 + 15 * 4 + 2 + 2 + 4 + 4) * 8


def test_velocity_estimate_is_close_after_settling() -> None:
    for kind in PREDICTOR_KINDS:
        p = fed(kind, 50, omega=0.0)
        np.testing.assert_allclose(
            p.predict(1, DT_S).velocity, SPEED_M_S * np.array([math.cos(0.4), math.sin(0.4)]), atol=1.0
        )


@pytest.mark.parametrize("kind", PREDICTOR_KINDS)
def test_predict_does_not_mutate_the_filter(kind: str) -> None:
    rng = np.random.default_rng(7)
    zs = arc(np.zeros(2), 1.0, 0.2, np.arange(30) * DT_S) + rng.normal(0.0, 0.5, (30, 2))
    plain, probed = make_predictor(kind), make_predictor(kind)
    for z in zs:
        plain.update(z, DT_S)
        probed.update(z, DT_S)
        first, second = probed.predict(12, DT_S), probed.predict(12, DT_S)
        np.testing.assert_array_equal(first.mean, second.mean)
        np.testing.assert_array_equal(first.cov, second.cov)
    np.testing.assert_array_equal(plain.predict(12, DT_S).mean, probed.predict(12, DT_S).mean)
    np.testing.assert_array_equal(plain.predict(12, DT_S).cov, probed.predict(12, DT_S).cov)


@pytest.mark.parametrize("kind", PREDICTOR_KINDS)
def test_reset_forgets_everything(kind: str) -> None:
    p = fed(kind, 20)
    before = p.predict(5, DT_S)
    p.reset()
    assert not p.initialized and p.state_nbytes == 0
    with pytest.raises(RuntimeError, match="update"):
        p.predict(5, DT_S)
    feed(p, 20)
    np.testing.assert_array_equal(p.predict(5, DT_S).mean, before.mean)


def test_factory_types_protocol_and_state_sizes() -> None:
    classes = {"cv": ConstantVelocityPredictor, "ukf": UnicyclePredictor, "imm": IMMPredictor}
    for kind, cls in classes.items():
        p = make_predictor(kind, meas_std_m=0.3)
        assert isinstance(p, cls) and isinstance(p, Predictor)
        assert not p.initialized
        p.update(np.array([1.0, 2.0]), DT_S)
        assert p.initialized and p.state_nbytes == (4 + 16) * 8  # CV filter while warming up
    # After warm-up: one 5-state UKF, or two plus the mode probabilities.
    assert fed("ukf", 10).state_nbytes == (5 + 25) * 8
    assert fed("imm", 10).state_nbytes == 2 * (5 + 25) * 8 + 2 * 8


def test_prediction_arrays_are_read_only_copies_of_checked_shape() -> None:
    pred = fed("cv", 5).predict(3, DT_S)
    with pytest.raises(ValueError):
        pred.mean[0, 0] = 1.0
    mean, cov, vel = np.zeros((4, 2)), np.tile(np.eye(2), (4, 1, 1)), np.ones(2)
    own = Prediction(mean, cov, vel, np.zeros(2), np.eye(2), np.eye(2))
    mean[0, 0] = 5.0  # the caller's arrays stay theirs and writeable
    assert own.mean[0, 0] == 0.0 and own.sigma == pytest.approx(math.sqrt(2.0))
    with pytest.raises(ValueError, match="cov"):
        Prediction(mean, cov[:3], vel, np.zeros(2), np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="velocity"):
        Prediction(mean, cov, np.ones(3), np.zeros(2), np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="position_cov"):
        Prediction(mean, cov, vel, np.zeros(2), np.eye(3), np.eye(2))


# --- validation ------------------------------------------------------------------------


@pytest.mark.parametrize("kind", PREDICTOR_KINDS)
@pytest.mark.parametrize(
    ("position", "elapsed", "name"),
    [
        (np.array([np.nan, 0.0]), 0.1, "position_xy"),
        (np.array([1.0, np.inf]), 0.1, "position_xy"),
        (np.zeros(3), 0.1, "position_xy"),
        (np.zeros((1, 2)), 0.1, "position_xy"),
        (np.zeros(2), 0.0, "elapsed_s"),
        (np.zeros(2), -0.1, "elapsed_s"),
        (np.zeros(2), float("nan"), "elapsed_s"),
    ],
)
def test_bad_update_raises(kind: str, position: np.ndarray, elapsed: float, name: str) -> None:
    p = fed(kind, 10)
    before = p.predict(3, DT_S)
    with pytest.raises(ValueError, match=name):
        p.update(position, elapsed)
    np.testing.assert_array_equal(p.predict(3, DT_S).mean, before.mean)


@pytest.mark.parametrize("kind", PREDICTOR_KINDS)
@pytest.mark.parametrize(
    ("horizon", "step", "name"),
    [(0, 0.1, "horizon_steps"), (2.5, 0.1, "horizon_steps"), (5, 0.0, "step_s"), (5, -1.0, "step_s")],
)
def test_bad_predict_raises(kind: str, horizon: int, step: float, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        fed(kind, 3).predict(horizon, step)


@pytest.mark.parametrize("kind", PREDICTOR_KINDS)
def test_long_gaps_and_a_stopped_agent_keep_covariances_valid(kind: str) -> None:
    """Regression: multi-second gaps once drove the UKF's P indefinite (wrapped heading sigma points)."""
    rng = np.random.default_rng(5)
    truth = arc(np.zeros(2), 0.0, 0.5, np.arange(400) * DT_S)
    truth[200:] = truth[200]  # the agent stops, so its heading becomes unobservable
    p, i, gap = make_predictor(kind), 0, 1
    while i < len(truth):
        p.update(truth[i] + rng.normal(0.0, 0.5, 2), gap * DT_S)
        pred = p.predict(30, DT_S)
        assert np.all(np.isfinite(pred.mean)) and np.all(np.linalg.eigvalsh(pred.cov) > 0), i
        gap = int(rng.choice([1, 1, 5, 30]))
        i += gap


@pytest.mark.parametrize("kind", ["cv", "ukf", "imm"])
def test_seeded_velocity_predicts_motion_from_one_observation(kind):
    """The sensor's velocity reading at first sight makes the very first prediction move."""
    p = make_predictor(kind)
    p.update(np.array([0.0, 0.0]), 0.1, velocity_xy=np.array([10.0, 0.0]))
    pred = p.predict(10, 0.1)
    assert pred.mean[-1, 0] == pytest.approx(10.0, abs=1e-6)
    unseeded = make_predictor(kind)
    unseeded.update(np.array([0.0, 0.0]), 0.1)
    assert unseeded.predict(10, 0.1).sigma > 3 * pred.sigma
    with pytest.raises(ValueError, match="velocity_xy"):
        make_predictor(kind).update(np.zeros(2), 0.1, velocity_xy=np.array([np.nan, 0.0]))


def test_unknown_predictor_parameters_are_named():
    with pytest.raises(ValueError, match=r"parameter\(s\) \['foo'\]; allowed"):
        make_predictor("cv", foo=1.0)


@pytest.mark.parametrize("kind", PREDICTOR_KINDS)
@pytest.mark.parametrize(("pos_std", "vel_std"), [(0.5, 0.5), (2.0, 3.0), (5.0, 5.0)])
def test_a_new_track_starts_from_the_sensors_stated_noise(kind: str, pos_std: float, vel_std: float) -> None:
    p = make_predictor(kind, meas_std_m=pos_std, vel_std_m_s=vel_std)
    p.update(np.array([3.0, 4.0]), DT_S, velocity_xy=np.array([10.0, 0.0]))
    pred = p.predict(3, DT_S)
    np.testing.assert_allclose(pred.position_cov, pos_std**2 * np.eye(2))
    np.testing.assert_allclose(pred.velocity_cov, vel_std**2 * np.eye(2))
    np.testing.assert_allclose(
        pred.estimation_sigma(np.array([0.0, 2.0])), np.sqrt(2 * pos_std**2 + np.array([0.0, 8 * vel_std**2]))
    )
    # The band never tightens below what the reading carries forward.
    assert np.all(pred.sigma_per_step >= pred.estimation_sigma(np.arange(1, 4) * DT_S) - 1e-9)


def test_path_starts_at_the_filtered_position_and_follows_the_knots() -> None:
    pred = fed("cv", 20, omega=0.0).predict(5, 0.2)
    t = np.array([0.0, 0.2, 0.3, 1.0, 1.5])
    path = pred.path(t, 0.2)
    np.testing.assert_allclose(path[0], pred.position)
    np.testing.assert_allclose(path[1], pred.mean[0])
    np.testing.assert_allclose(path[2], 0.5 * (pred.mean[0] + pred.mean[1]))
    np.testing.assert_allclose(path[4], pred.mean[-1] + 0.5 * pred.velocity)


@pytest.mark.parametrize("kind", PREDICTOR_KINDS)
def test_filtered_state_matches_the_prediction_and_leaves_the_filter_alone(kind: str) -> None:
    p = fed(kind, 30, omega=0.0)
    pos, vel = p.filtered()
    pred = p.predict(4, DT_S)
    np.testing.assert_allclose(pos, pred.position)
    np.testing.assert_allclose(vel, pred.velocity, atol=1e-9 if kind != "imm" else 0.5)
    pos[0] += 100.0  # a copy
    np.testing.assert_allclose(p.filtered()[0], pred.position)
    with pytest.raises(RuntimeError, match="update"):
        make_predictor(kind).filtered()


@pytest.mark.parametrize(("noise", "turn", "expect_turning"), [(0.5, 1.0, True), (0.5, 0.0, False), (5.0, 0.0, False)])
def test_a_track_measures_its_targets_turn_rate_above_its_noise(noise, turn, expect_turning) -> None:
    """The safety check extrapolates a turning driver along its arc; noise alone must not bend the line."""
    from policies.base import ComputeAccounting
    from policies.darrms.perception import Neighbour
    from policies.darrms.tracks import Tracks

    rng = np.random.default_rng(1)
    tracks = Tracks("cv", noise, 0.1, (20, 0.2), ComputeAccounting(), vel_std_m_s=noise)
    pos, heading, speed = np.zeros(2), 0.0, 10.0
    for step in range(40):
        vel = speed * np.array([np.cos(heading), np.sin(heading)])
        seen = Neighbour(7, pos + rng.normal(0, noise, 2), vel + rng.normal(0, noise, 2), True)
        tracks.update(step, ["a"], {"a": [seen]})
        pos, heading = pos + 0.1 * vel, heading + 0.1 * turn
    _, _, omega = tracks.motion("a", 7)
    if expect_turning:
        assert 0.3 < omega <= 1.2
    else:
        assert abs(omega) < 0.3


def test_cv_horizon_sigma_is_the_full_predictions_sigma() -> None:
    """The radius reads the closed form instead of a prediction: it must be the same figure, for less work."""
    rng = np.random.default_rng(11)
    for _ in range(50):
        p = make_predictor("cv", meas_std_m=rng.uniform(0.1, 5.0), vel_std_m_s=rng.uniform(0.1, 5.0))
        feed(p, int(rng.integers(1, 40)), omega=float(rng.uniform(-1, 1)), seed=int(rng.integers(1000)))
        h, step_s = int(rng.integers(1, 30)), float(rng.uniform(0.05, 0.5))
        pred = p.predict(h, step_s)
        sigma, nbytes = p.horizon_sigma(h, step_s)
        assert sigma == pytest.approx(pred.sigma, rel=1e-12)
        assert 0 < nbytes < pred.nbytes or h < 4  # two covariances against h means and covariances


@pytest.mark.parametrize("kind", ["cv", "imm"])
def test_a_tracks_sigma_matches_its_prediction_and_costs_no_more(kind: str) -> None:
    """``Tracks.sigma`` (the radius's read) is the prediction's sigma; a CV track gets it without predicting."""
    from policies.base import ComputeAccounting
    from policies.darrms.perception import Neighbour
    from policies.darrms.tracks import Tracks

    def tracked() -> Tracks:
        tracks = Tracks(kind, 2.0, 0.1, (20, 0.2), ComputeAccounting(), vel_std_m_s=2.0)
        rng = np.random.default_rng(3)
        for step in range(15):
            reading = Neighbour(7, np.array([step * 1.0, 0.0]) + rng.normal(0, 2, 2), np.array([10.0, 0.0]), True)
            tracks.update(step, ["a"], {"a": [reading]})
        return tracks

    by_sigma, by_prediction = tracked(), tracked()
    before = by_sigma.accounting.prediction_bytes
    sigma = by_sigma.sigma("a", 7)
    pred = by_prediction.prediction("a", 7)
    assert sigma == pytest.approx(pred.sigma, rel=1e-12)
    spent = by_sigma.accounting.prediction_bytes - before
    assert spent < pred.nbytes if kind == "cv" else spent == pred.nbytes
    assert by_sigma.sigma("a", 8) is None  # not tracked


def test_values_that_overflowed_inside_the_filters_are_refused():
    """1e200 m of sensor noise or a 1e200 s update overflowed inside filterpy; a billion steps asked for 30 GiB."""
    with pytest.raises(ValueError, match=r"'meas_std_m' = 1e\+200 .*\[0.0, 1e\+06\]"):
        make_predictor("cv", meas_std_m=1e200)
    p = make_predictor("cv")
    p.update(np.zeros(2), 0.1)
    with pytest.raises(ValueError, match="'elapsed_s' = 1e"):
        p.update(np.zeros(2), 1e200)
    with pytest.raises(ValueError, match=r"'horizon_steps' = 1000000000 .*\[1, 10000\]"):
        p.predict(10**9, 0.1)
