"""The unicycle: invariants under any input, accuracy, and numpy == CasADi."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from darrms_env import THETA, ControlBounds, DarrmsConfig, V, casadi_step_function, step, wrap_angle

CFG = DarrmsConfig()
BOUNDS = ControlBounds.from_config(CFG)
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


def _states(n: int) -> st.SearchStrategy:
    return st.tuples(
        arrays(np.float64, (n, 2), elements=finite),
        arrays(np.float64, (n,), elements=st.floats(0, CFG.v_max)),
        arrays(np.float64, (n,), elements=st.floats(-np.pi, np.pi)),
    ).map(lambda t: np.column_stack([t[0], t[1], t[2]]))


@settings(max_examples=200, deadline=None)
@given(
    n=st.integers(1, 8).flatmap(lambda n: st.tuples(_states(n), arrays(np.float64, (n, 2), elements=finite))),
    dt=st.floats(1e-3, 1.0),
)
def test_invariants_hold_for_any_control(n, dt):
    states, controls = n
    out = step(states, controls, BOUNDS, dt)
    assert out.shape == states.shape
    assert np.isfinite(out).all()
    assert (out[:, V] >= 0).all() and (out[:, V] <= CFG.v_max).all()
    assert (out[:, THETA] > -np.pi).all() and (out[:, THETA] <= np.pi).all()
    # Controls are clipped: speed and heading change no faster than the bounds allow.
    dv = out[:, V] - states[:, V]
    assert (dv <= CFG.a_max * dt + 1e-9).all() and (dv >= CFG.a_min * dt - 1e-9).all()
    dth = wrap_angle(out[:, THETA] - states[:, THETA])
    assert (np.abs(dth) <= CFG.omega_max * dt + 1e-9).all()
    # Moved no farther than the fastest speed over the step.
    assert (np.linalg.norm(out[:, :2] - states[:, :2], axis=1) <= CFG.v_max * dt + 1e-9).all()


@settings(max_examples=200, deadline=None)
@given(theta=st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_range_and_equivalence(theta):
    w = float(wrap_angle(np.array(theta)))
    assert -np.pi < w <= np.pi
    assert np.isclose(np.cos(w), np.cos(theta), atol=1e-6) and np.isclose(np.sin(w), np.sin(theta), atol=1e-6)


def test_pi_maps_to_pi_not_minus_pi():
    assert wrap_angle(np.array([np.pi, -np.pi])).tolist() == [np.pi, np.pi]


def test_rk4_matches_the_exact_arc():
    """Constant speed and turn rate trace a circle of radius v / omega; RK4 stays on it."""
    v, w, dt = 10.0, 0.5, 0.1
    s = np.array([[0.0, 0.0, v, 0.0]])
    for _ in range(100):
        s = step(s, np.array([[0.0, w]]), BOUNDS, dt)
    t = 100 * dt
    exact = np.array([v / w * np.sin(w * t), v / w * (1 - np.cos(w * t))])
    assert np.linalg.norm(s[0, :2] - exact) < 1e-5


def test_speed_saturates_exactly_at_bounds():
    s = np.array([[0.0, 0.0, 11.9, 0.0], [0.0, 0.0, 0.2, 0.0]])
    out = step(s, np.array([[3.0, 0.0], [-5.0, 0.0]]), BOUNDS, 0.1)
    assert out[0, V] == pytest.approx(CFG.v_max)
    assert out[1, V] == pytest.approx(0.0)
    # Braking to rest covers v^2 / (2 a) only for the part of the step it moves.
    assert 0 < out[1, 0] < 0.2 * 0.1


def test_casadi_model_equals_numpy_model():
    """The planner's CasADi model and the simulator's numpy model are one model."""
    rng = np.random.default_rng(0)
    f = casadi_step_function(BOUNDS, CFG.dt, saturated=True)
    states = np.column_stack(
        [
            rng.uniform(-200, 200, (500, 2)),
            rng.uniform(0, CFG.v_max, 500),
            rng.uniform(-np.pi, np.pi, 500),
        ]
    )
    controls = rng.uniform(-8, 8, (500, 2))  # inside and outside the bounds
    ours = step(states, controls, BOUNDS, CFG.dt)
    theirs = np.asarray(f.map(500)(states.T, controls.T)).T
    theirs[:, THETA] = wrap_angle(theirs[:, THETA])
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9)


def test_unsaturated_casadi_step_matches_inside_bounds():
    rng = np.random.default_rng(1)
    f = casadi_step_function(BOUNDS, 0.25, saturated=False)
    for _ in range(50):
        x = np.array([*rng.uniform(-50, 50, 2), rng.uniform(3, 9), rng.uniform(-3, 3)])
        u = np.array([rng.uniform(-2, 2), rng.uniform(-1, 1)])
        ours = step(x[None], u[None], BOUNDS, 0.25)[0]
        theirs = np.asarray(f(x, u)).ravel()
        theirs[THETA] = wrap_angle(theirs[THETA])
        np.testing.assert_allclose(ours, theirs, atol=1e-9)
