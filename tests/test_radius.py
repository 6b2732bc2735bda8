"""The attention-radius problem: convexity, the paper's convergence bound, monotonicity, constraints, validation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq, minimize_scalar

from policies.darrms import DarrmsParams
from policies.planning import PlannerConfig
from policies.radius import (
    CALM_NBYTES,
    RadiusCost,
    RadiusResult,
    RadiusWeights,
    calm_radius,
    choose_calm_radius,
    choose_radius,
    optimise_radius,
    radius_cost,
    radius_lower_bound,
    required_distance,
    sigma_unseen,
)

R_MIN, R_MAX, V_MAX = 10.0, 150.0, 12.0  # the env defaults (DarrmsConfig)


def random_cost(rng: np.random.Generator, max_condition: float = 1e4) -> RadiusCost:
    """A random cost whose condition number L/mu lies in [1.01, 1 + max_condition]."""
    alpha = 10 ** rng.uniform(-5, -2)
    n = int(rng.integers(0, 6))
    softness = rng.uniform(0.5, 20.0)
    excess = 10 ** rng.uniform(-2, math.log10(max_condition))  # L/mu - 1 = w / (8 alpha n_eff s)
    return RadiusCost(
        alpha=alpha,
        n=n,
        w_risk=excess * 8 * alpha * max(1, n) * softness,
        softness_m=softness,
        v_close=rng.uniform(0, 30),
        horizon_s=rng.uniform(0, 8),
        sigma=rng.uniform(0, 10),
        d_safe_m=rng.uniform(0, 20),
        kappa=rng.uniform(0, 3),
    )


def exact_minimiser(cost: RadiusCost, lo: float, hi: float) -> float:
    """The constrained minimiser from the sign of J' (J' is strictly increasing), to ~1e-13 m."""
    if cost.grad(lo) >= 0:
        return lo
    if cost.grad(hi) <= 0:
        return hi
    return brentq(cost.grad, lo, hi, xtol=1e-13, rtol=4 * np.finfo(float).eps)


def solve(cost: RadiusCost, lo: float = R_MIN, hi: float = R_MAX, **kw) -> RadiusResult:
    kw.setdefault("max_iter", 50_000)
    kw.setdefault("tol", 1e-10)
    res = optimise_radius(cost, lo, hi, kw.pop("r0", 0.5 * (lo + hi)), **kw)
    assert res.converged
    return res


# --- convexity, smoothness, derivatives ------------------------------------------------------


def test_second_differences_exceed_mu_h2_and_hess_within_mu_L_on_grid():
    rng = np.random.default_rng(0)
    h = 0.25
    r = np.arange(R_MIN, R_MAX + h / 2, h)
    for _ in range(300):
        cost = random_cost(rng)
        j = cost.value(r)
        second = j[2:] - 2 * j[1:-1] + j[:-2]
        slack = 64 * np.finfo(float).eps * np.max(np.abs(j))
        # Exactly h^2 times an average of J'' >= mu; the softplus part only adds.
        assert np.all(second >= cost.mu * h * h - slack), cost
        assert np.all(second > 0), cost
        hess = cost.hess(r)
        assert np.all(hess >= cost.mu * (1 - 1e-12)), cost
        assert np.all(hess <= cost.L * (1 + 1e-12)), cost


def test_L_is_attained_where_r_equals_d_req():
    rng = np.random.default_rng(1)
    for _ in range(50):
        cost = random_cost(rng)
        assert cost.hess(cost.d_req_m) == pytest.approx(cost.L, rel=1e-12)
        assert cost.mu == pytest.approx(2 * cost.alpha * max(1, cost.n))


def test_grad_and_hess_match_finite_differences():
    rng = np.random.default_rng(2)
    r = np.linspace(0.0, 200.0, 401)
    h = 1e-4
    for _ in range(200):
        cost = random_cost(rng)
        fd_grad = (cost.value(r + h) - cost.value(r - h)) / (2 * h)
        scale_j = np.max(np.abs(cost.value(r))) + 1.0
        atol_g = 1e-8 * cost.L * 200 + 1e-12 * scale_j / h
        np.testing.assert_allclose(cost.grad(r), fd_grad, rtol=1e-6, atol=atol_g)
        fd_hess = (cost.grad(r + h) - cost.grad(r - h)) / (2 * h)
        np.testing.assert_allclose(cost.hess(r), fd_hess, rtol=1e-5, atol=1e-6 * cost.L)


def test_scalar_and_vector_paths_agree_and_are_stable_far_out():
    rng = np.random.default_rng(3)
    for _ in range(50):
        cost = random_cost(rng)
        r = np.concatenate([rng.uniform(-50, 300, 20), [cost.d_req_m - 1e5, cost.d_req_m + 1e5]])
        g = cost.grad(r)
        assert np.all(np.isfinite(cost.value(r))) and np.all(np.isfinite(g))
        assert np.all(np.isfinite(cost.hess(r)))
        for ri, gi in zip(r, g, strict=True):
            assert cost.grad_scalar(float(ri)) == pytest.approx(gi, rel=1e-12, abs=1e-15)
            assert isinstance(cost.value(float(ri)), float)


# --- convergence: the paper's Theorem 1 and the linear rate ---------------------------------


def theorem_bound(cost: RadiusCost, f0_gap: float, t: np.ndarray) -> np.ndarray:
    """Theorem 1: ||x_t - x*||^2 <= (8 eta L^2 / mu^2) (1 - mu/L)^(t-1) (f(x0) - f*), eta = 1/L."""
    eta, L, mu = 1 / cost.L, cost.L, cost.mu
    return 8 * eta * L**2 / mu**2 * (1 - mu / L) ** (t - 1.0) * f0_gap


def check_iterates(cost: RadiusCost, res: RadiusResult, x_star: float) -> None:
    x = res.iterates
    t = np.arange(len(x))
    f_star = cost.value(x_star)
    f0_gap = max(0.0, cost.value(x[0]) - f_star)
    err2 = (x - x_star) ** 2
    assert np.all(err2 <= theorem_bound(cost, f0_gap, t) + 1e-18), cost
    # The sharper statements behind it: the error contracts by (1 - mu/L) every step and the
    # function gap does too (PL); iterates approach x* from one side, never overshooting.
    q = 1 - cost.mu / cost.L
    err = np.abs(x - x_star)
    assert np.all(err[1:] <= q * err[:-1] + 1e-11), cost
    gap = cost.value(x) - f_star
    assert np.all(gap[1:] <= q * gap[:-1] + 1e-12 * (1 + abs(f_star))), cost
    side = np.sign(x - x_star)[err > 1e-11]
    assert side.size == 0 or np.all(side == side[0]), cost


def test_interior_minimiser_meets_theorem_1_bound():
    """Unconstrained case: the interval is wide enough that no iterate is ever clipped,
    so the projected iterates are plain gradient descent and Theorem 1 applies as stated."""
    rng = np.random.default_rng(4)
    checked = 0
    while checked < 200:
        cost = random_cost(rng, max_condition=200)
        x_free = exact_minimiser(cost, 0.0, 1e6)  # J'(0) < 0 when w_risk > 0, J' > 0 beyond w/mu
        lo, hi = 0.0, max(2 * x_free, 400.0)
        r0 = rng.uniform(lo, hi)
        res = optimise_radius(cost, lo, hi, r0, max_iter=400, tol=1e-300)
        assert np.all((res.iterates > lo) & (res.iterates < hi)), "a clip happened; not the unconstrained case"
        check_iterates(cost, res, x_free)
        checked += 1


def test_projected_case_meets_linear_rate_and_theorem_1_bound():
    """Constrained case: a bound cuts off the free minimiser, so x* is that bound.

    Theorem 1 is stated for unconstrained GD; for projected GD the same PL argument holds
    (projection onto an interval is non-expansive, and mu-strong convexity on the interval
    gives ||x - x*||^2 <= (2/mu)(f(x) - f*)), so we check both the per-step contraction by
    (1 - mu/L) and the theorem's bound with f* the constrained minimum.
    """
    rng = np.random.default_rng(5)
    for k in range(200):
        cost = random_cost(rng, max_condition=200)
        x_free = exact_minimiser(cost, 0.0, 1e6)
        if k % 2:  # the unseen-risk bound is active
            r_sigma = x_free + rng.uniform(1.0, 50.0)
            lo, hi = 0.0, r_sigma + rng.uniform(1.0, 100.0)
            x_star = r_sigma
        else:  # R_max is active
            hi = x_free * rng.uniform(0.1, 0.95)
            lo, r_sigma = 0.0, -math.inf
            x_star = hi
        assert exact_minimiser(cost, max(lo, r_sigma), hi) == x_star
        r0 = rng.uniform(lo, hi)
        res = optimise_radius(cost, lo, hi, r0, r_sigma=r_sigma, max_iter=5000, tol=1e-12)
        assert res.converged and res.feasible
        assert res.radius_m == x_star  # a projection lands exactly on the bound
        check_iterates(cost, res, x_star)


def test_converged_certifies_the_error_within_tol():
    rng = np.random.default_rng(6)
    for _ in range(300):
        cost = random_cost(rng, max_condition=1000)
        tol = 10 ** rng.uniform(-9, -2)
        res = optimise_radius(cost, R_MIN, R_MAX, rng.uniform(0, 200), max_iter=100_000, tol=tol)
        assert res.converged
        assert abs(res.radius_m - exact_minimiser(cost, R_MIN, R_MAX)) <= tol * (1 + 1e-9) + 1e-12
        assert res.iterations == len(res.iterates) - 1


def test_exact_minimiser_agrees_with_scipy_bounded():
    rng = np.random.default_rng(7)
    for _ in range(50):
        cost = random_cost(rng, max_condition=100)
        ref = minimize_scalar(cost.value, bounds=(R_MIN, R_MAX), method="bounded", options={"xatol": 1e-9})
        assert solve(cost).radius_m == pytest.approx(ref.x, abs=1e-5)


def test_without_risk_one_step_is_exact():
    cost = dataclasses.replace(random_cost(np.random.default_rng(8)), w_risk=0.0)
    res = optimise_radius(cost, R_MIN, R_MAX, 120.0)
    assert cost.mu == cost.L
    assert res.converged and res.iterations == 1 and res.radius_m == R_MIN


def test_warm_start_does_not_change_the_answer():
    rng = np.random.default_rng(9)
    for _ in range(50):
        cost = random_cost(rng, max_condition=100)
        radii = [solve(cost, r0=r0).radius_m for r0 in (-5.0, R_MIN, 60.0, R_MAX, 1e4)]
        assert max(radii) - min(radii) <= 2e-10


def test_zero_iterations_returns_the_clipped_start():
    cost = radius_cost(RadiusWeights(), v_close=0.0, sigma=0.0, n=1, interacting=False)
    res = optimise_radius(cost, R_MIN, R_MAX, 500.0, max_iter=0)
    assert res.radius_m == R_MAX and res.iterations == 0 and not res.converged
    assert not res.iterates.flags.writeable


# --- monotonicity ----------------------------------------------------------------------------

positive = {"allow_nan": False, "allow_infinity": False}
cost_params = st.fixed_dictionaries(
    {
        "alpha": st.floats(1e-5, 1e-2, **positive),
        "n": st.integers(0, 6),
        "ratio": st.floats(0.05, 50.0, **positive),  # w_risk / (8 alpha n_eff s) = L/mu - 1
        "softness_m": st.floats(0.5, 20.0, **positive),
        "v_close": st.floats(0.0, 30.0, **positive),
        "horizon_s": st.floats(0.0, 8.0, **positive),
        "sigma": st.floats(0.0, 10.0, **positive),
        "d_safe_m": st.floats(0.0, 20.0, **positive),
        "kappa": st.floats(0.0, 3.0, **positive),
    }
)


def build(p: dict, **changes) -> RadiusCost:
    p = {**p, **changes}
    ratio = p.pop("ratio")
    p["w_risk"] = ratio * 8 * p["alpha"] * max(1, p["n"]) * p["softness_m"]
    return RadiusCost(**p)


@settings(max_examples=150, deadline=None)
@given(cost_params, st.floats(0.0, 30.0, **positive), st.floats(0.0, 10.0, **positive))
def test_radius_grows_with_closing_speed_and_with_sigma(p, dv, ds):
    base = solve(build(p)).radius_m
    assert solve(build(p, v_close=p["v_close"] + dv)).radius_m >= base - 2e-10
    assert solve(build(p, sigma=p["sigma"] + ds)).radius_m >= base - 2e-10


@settings(max_examples=150, deadline=None)
@given(cost_params, st.floats(1.0, 10.0, **positive), st.integers(1, 5))
def test_radius_shrinks_with_alpha_and_with_n(p, factor, dn):
    base = solve(build(p)).radius_m
    # Hold w_risk fixed while alpha or n grow: only the resource term changes.
    w = build(p).w_risk
    heavier = dataclasses.replace(build(p), alpha=p["alpha"] * factor, w_risk=w)
    crowded = dataclasses.replace(build(p), n=max(1, p["n"]) + dn, w_risk=w)
    assert solve(heavier).radius_m <= base + 2e-10
    assert solve(crowded).radius_m <= base + 2e-10


def test_strictly_monotone_while_interior():
    w = RadiusWeights()
    speeds = np.linspace(2.0, 24.0, 12)
    radii = [solve(radius_cost(w, v_close=v, sigma=2.0, n=2, interacting=True)).radius_m for v in speeds]
    assert all(R_MIN < r < R_MAX for r in radii)
    assert np.all(np.diff(radii) > 0.5)
    sigmas = np.linspace(0.0, 10.0, 6)
    radii = [solve(radius_cost(w, v_close=15.0, sigma=s, n=2, interacting=True)).radius_m for s in sigmas]
    assert np.all(np.diff(radii) > 0.5)
    alphas = [5e-5, 1e-4, 2e-4, 4e-4]
    radii = [
        solve(radius_cost(dataclasses.replace(w, alpha=a), v_close=15.0, sigma=2.0, n=2, interacting=True)).radius_m
        for a in alphas
    ]
    assert np.all(np.diff(radii) < -0.5)


# --- the unseen-risk constraint --------------------------------------------------------------


def test_lower_bound_inverts_sigma_unseen():
    rng = np.random.default_rng(10)
    for _ in range(200):
        v_self, v_max = rng.uniform(0, 12), rng.uniform(0, 30)
        horizon, d_safe, sigma_max = rng.uniform(0, 8), rng.uniform(0, 20), rng.uniform(0, 50)
        r_sigma = radius_lower_bound(sigma_max, v_self, v_max, horizon, d_safe)
        r = np.linspace(r_sigma - 30, r_sigma + 30, 601)
        ok = sigma_unseen(r, v_self, v_max, horizon, d_safe) <= sigma_max + 1e-9
        assert np.array_equal(ok, r >= r_sigma - 1e-9)
        assert np.all(np.diff(sigma_unseen(r, v_self, v_max, horizon, d_safe)) <= 0)


def test_result_respects_r_sigma_when_feasible_and_flags_infeasible():
    rng = np.random.default_rng(11)
    for _ in range(300):
        cost = random_cost(rng, max_condition=200)
        v_self, horizon, d_safe = rng.uniform(0, V_MAX), rng.uniform(0, 8), rng.uniform(0, 20)
        sigma_max = rng.uniform(0, 50)
        r_sigma = radius_lower_bound(sigma_max, v_self, V_MAX, horizon, d_safe)
        res = optimise_radius(cost, R_MIN, R_MAX, rng.uniform(0, 200), r_sigma=r_sigma, max_iter=20_000, tol=1e-9)
        assert res.lower_bound_m == max(R_MIN, r_sigma)
        if r_sigma <= R_MAX:
            assert res.feasible and res.converged
            assert max(R_MIN, r_sigma) <= res.radius_m <= R_MAX
            assert np.all(res.iterates >= max(R_MIN, r_sigma))
            assert sigma_unseen(res.radius_m, v_self, V_MAX, horizon, d_safe) <= sigma_max + 1e-9
        else:
            assert not res.feasible and not res.converged
            assert res.radius_m == R_MAX and res.iterations == 0


def test_infeasible_includes_infinite_bound():
    cost = radius_cost(RadiusWeights(), v_close=5.0, sigma=1.0, n=2, interacting=False)
    res = optimise_radius(cost, R_MIN, R_MAX, 50.0, r_sigma=math.inf)
    assert res.radius_m == R_MAX and not res.feasible


# --- the defaults against the env defaults ---------------------------------------------------


def pick(v_close: float, sigma: float, n: int, interacting: bool, v_self: float = 0.0) -> float:
    res = choose_radius(
        RadiusWeights(),
        v_close=v_close,
        sigma=sigma,
        n=n,
        interacting=interacting,
        v_self=v_self,
        v_max=V_MAX,
        r_min=R_MIN,
        r_max=R_MAX,
        r_prev=100.0,
    )
    assert res.converged and res.feasible
    return res.radius_m


def test_default_weights_small_when_calm_large_for_fast_head_on():
    for v_self in (0.0, 6.0, V_MAX):
        for n in (1, 2, 3):
            assert 20.0 <= pick(v_close=1.0, sigma=0.5, n=n, interacting=False, v_self=v_self) <= 40.0
    for v_close in (20.0, 22.0, 24.0):
        for sigma in (2.0, 3.0, 5.0):
            assert 100.0 <= pick(v_close, sigma, n=2, interacting=True, v_self=V_MAX) <= 150.0
    # The longer Stackelberg horizon widens the radius for the same situation.
    assert pick(10.0, 2.0, 2, interacting=True) > pick(10.0, 2.0, 2, interacting=False) + 10.0


def test_builder_maps_strategy_to_horizon_and_clamps_opening_speed():
    w = RadiusWeights()
    assert radius_cost(w, v_close=3.0, sigma=1.0, n=2, interacting=True).horizon_s == PlannerConfig().horizon_s
    assert radius_cost(w, v_close=3.0, sigma=1.0, n=2, interacting=False).horizon_s == w.horizon_opt_s
    assert radius_cost(w, v_close=-4.0, sigma=1.0, n=2, interacting=True).v_close == 0.0
    cost = radius_cost(w, v_close=3.0, sigma=1.5, n=2, interacting=True)
    assert cost.d_req_m == required_distance(3.0, 5.0, 1.5, 8.0, 2.0)


def test_radius_derives_its_safety_terms_from_the_planner():
    """One home per number: the planner's d_safe, kappa and horizon; the radius adds a buffer and a gain."""
    w, planner = RadiusWeights(), PlannerConfig(knot_dt_s=0.2, d_safe_m=5.0, kappa=1.5)
    cost = radius_cost(w, planner, v_close=3.0, sigma=1.5, n=2, interacting=True)
    assert cost.horizon_s == planner.horizon_s == 4.0
    assert cost.d_safe_m == planner.d_safe_m + w.d_buffer_m == 7.0
    assert cost.kappa == w.kappa_gain * planner.kappa == 3.0
    # The policy's defaults keep the historical values: 8 m, 2 sigma, the 4 s planning horizon.
    policy = DarrmsParams()
    assert policy.radius.d_safe_m(policy.planner) == 8.0
    assert policy.radius.kappa(policy.planner) == 2.0
    assert policy.radius.horizon_s(policy.planner, True) == 4.0


# --- validation ------------------------------------------------------------------------------

GOOD_COST = {
    "alpha": 1e-4,
    "n": 2,
    "w_risk": 0.1,
    "softness_m": 5.0,
    "v_close": 10.0,
    "horizon_s": 3.0,
    "sigma": 1.0,
    "d_safe_m": 8.0,
    "kappa": 2.0,
}
BAD_COST = [
    ("alpha", 0.0),
    ("alpha", -1e-4),
    ("alpha", math.nan),
    ("alpha", math.inf),
    ("alpha", "1e-4"),
    ("n", -1),
    ("n", 1.5),
    ("n", True),
    ("w_risk", -0.1),
    ("softness_m", 0.0),
    ("softness_m", -2.0),
    ("v_close", -1.0),
    ("horizon_s", -0.5),
    ("sigma", math.nan),
    ("d_safe_m", -1.0),
    ("kappa", -0.1),
]


@pytest.mark.parametrize(("name", "value"), BAD_COST)
def test_bad_cost_parameter_raises_naming_it(name, value):
    with pytest.raises(ValueError, match=rf"'{name}' = .*allowed"):
        RadiusCost(**{**GOOD_COST, name: value})


@pytest.mark.parametrize(
    ("name", "value"),
    [("alpha", 0.0), ("w_risk", -1.0), ("softness_m", 0.0), ("kappa_gain", math.nan), ("horizon_opt_s", -1.0)]
    + [("horizon_opt_s", math.inf), ("d_buffer_m", -0.1), ("sigma_max_m", -1.0)],
)
def test_bad_weight_raises_naming_it(name, value):
    with pytest.raises(ValueError, match=rf"'{name}' = "):
        RadiusWeights(**{name: value})


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"r_min": 150.0, "r_max": 10.0}, "r_min"),
        ({"r_min": 10.0, "r_max": 10.0}, "r_min"),
        ({"r_min": -1.0}, "r_min"),
        ({"r_min": math.nan}, "r_min"),
        ({"r_max": math.inf}, "r_max"),
        ({"r0": math.nan}, "r0"),
        ({"r_sigma": math.nan}, "r_sigma"),
        ({"max_iter": -1}, "max_iter"),
        ({"max_iter": 2.5}, "max_iter"),
        ({"tol": 0.0}, "tol"),
        ({"tol": -1e-6}, "tol"),
    ],
)
def test_bad_solver_argument_raises_naming_it(kwargs, name):
    cost = RadiusCost(**GOOD_COST)
    args = {"r_min": 10.0, "r_max": 150.0, "r0": 50.0, **kwargs}
    with pytest.raises(ValueError, match=rf"'{name}' = "):
        optimise_radius(cost, **args)


def test_bad_helper_arguments_raise_naming_them():
    with pytest.raises(ValueError, match="'sigma_max' = -1.0"):
        radius_lower_bound(-1.0, 5.0, 12.0, 1.5, 8.0)
    with pytest.raises(ValueError, match="'horizon_s' = -1.0"):
        radius_lower_bound(10.0, 5.0, 12.0, -1.0, 8.0)
    with pytest.raises(ValueError, match="'v_self' = nan"):
        sigma_unseen(50.0, math.nan, 12.0, 1.5, 8.0)
    with pytest.raises(ValueError, match="'v_close' = -2.0"):
        required_distance(-2.0, 1.0, 1.0, 8.0, 2.0)
    with pytest.raises(ValueError, match="'interacting' = 'yes'"):
        radius_cost(RadiusWeights(), v_close=1.0, sigma=0.0, n=1, interacting="yes")
    with pytest.raises(ValueError, match="'v_close' = nan"):
        radius_cost(RadiusWeights(), v_close=math.nan, sigma=0.0, n=1, interacting=False)
    with pytest.raises(TypeError, match="RadiusCost"):
        optimise_radius(GOOD_COST, 10.0, 150.0, 50.0)


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(["alpha", "softness_m"]), st.floats(max_value=0.0, allow_nan=False))
def test_non_positive_alpha_or_softness_always_raises(name, value):
    with pytest.raises(ValueError, match=name):
        RadiusCost(**{**GOOD_COST, name: value})


def test_convergence_time_grows_with_sensor_noise_and_lifts_the_lower_bound() -> None:
    from policies.darrms.params import DarrmsParams

    p = DarrmsParams()
    w, planner = p.radius, p.planner
    times = [w.convergence_s("cv", n, n, 0.1) for n in (0.0, 0.5, 2.0, 5.0, 10.0, 20.0)]
    assert times[0] == 0.0 and times == sorted(times) and times[-1] > 1.0, times
    for c in times:
        lifted = w.lower_bound(planner, 10.0, 12.0, c) - w.lower_bound(planner, 10.0, 12.0)
        assert lifted == pytest.approx(22.0 * c)
    # The derivation is the filter's own: after the convergence time its estimate is good to Sigma_max.
    from policies.prediction import make_predictor

    pr = make_predictor("cv", meas_std_m=10.0, vel_std_m_s=10.0)
    for k in range(int(round(times[4] / 0.1)) + 1):
        pr.update(np.array([k * 1.0, 0.0]), 0.1, velocity_xy=np.array([10.0, 0.0]))
    assert pr.predict(1, 0.1).estimation_sigma(w.horizon_opt_s) <= w.sigma_max_m
    with pytest.raises(ValueError, match="convergence_s"):
        w.lower_bound(planner, 10.0, 12.0, -1.0)


def test_a_radius_update_counts_its_problem_and_a_constant_radius_none():
    """The radius optimisation is counted as a solve is (DESIGN §5): its parameters, interval and warm
    start in, the radius out. Only the adaptive radius solves one; the fixed radius reads nothing.
    With nothing closing and no one tracked there is no problem to solve: the update reads the speed, n and
    the calm radius."""
    import darrms_env
    from policies.darrms.perception import Neighbour
    from policies.darrms.radius_strategy import RADIUS_STRATEGIES

    cfg = darrms_env.DarrmsConfig()
    pose = np.array([0.0, 0.0, 10.0, 0.0])
    driver = Neighbour(7, np.array([40.0, 0.0]), np.array([-10.0, 0.0]), True)
    adaptive, fixed = (RADIUS_STRATEGIES[m](cfg, DarrmsParams()) for m in ("adaptive", "fixed"))
    for strategy in (adaptive, fixed):
        strategy.radius("a")
    n_cost = len(dataclasses.fields(RadiusCost))
    assert adaptive.update("a", pose, [driver], [2.0], False) == 8 * (n_cost + 4)
    assert adaptive.update("a", pose, [], [], False) == CALM_NBYTES == 24
    behind = Neighbour(8, np.array([-40.0, 0.0]), np.array([5.0, 0.0]), False)  # a teammate falling behind
    assert adaptive.update("a", pose, [behind], [], False) == CALM_NBYTES + 8  # n read too
    assert fixed.update("a", pose, [driver], [2.0], False) == 0


@pytest.mark.parametrize("convergence_s", [0.0, 0.7, 3.0])
def test_the_calm_radius_is_the_solvers_answer_with_nothing_closing(convergence_s):
    """With nothing closing and no sigma, the update gets, without a solve, the radius the solver gives: the
    calm minimiser for n projected onto the interval its speed's lower bound (boxed in or not) leaves."""
    w = RadiusWeights()
    for n, boxed, interacting in [(1, False, False), (3, False, True), (2, True, False), (9, True, True)]:
        for v_self in np.linspace(0.0, V_MAX, 13):
            for r_prev in (R_MIN, 23.0, 80.0, R_MAX):
                common = dict(v_self=v_self, v_max=V_MAX, r_min=R_MIN, r_max=R_MAX, convergence_s=convergence_s)
                solved = choose_radius(
                    w, v_close=0.0, sigma=0.0, n=n, interacting=interacting, r_prev=r_prev, boxed_in=boxed, **common
                )
                calm = choose_calm_radius(w, n=n, boxed_in=boxed, **common)
                assert calm.radius_m == pytest.approx(solved.radius_m, abs=1e-6)
                assert calm.lower_bound_m == solved.lower_bound_m and calm.feasible == solved.feasible
    assert calm_radius(w, PlannerConfig(), R_MIN, R_MAX) == pytest.approx(23.13, abs=0.01)  # the docstring's "23 m"
    with pytest.raises(ValueError, match="r_min"):
        choose_calm_radius(w, v_self=1.0, v_max=V_MAX, r_min=R_MAX, r_max=R_MIN)
    with pytest.raises(ValueError, match="n"):
        choose_calm_radius(w, n=-1, v_self=1.0, v_max=V_MAX, r_min=R_MIN, r_max=R_MAX)


def test_a_teammate_that_boxes_the_agent_in_lifts_the_lower_bound_by_boxed_in_s():
    """Flying abreast of a teammate, an agent cannot sidestep a driver until the teammate has moved: the
    unseen-risk look-ahead grows by ``boxed_in_s``. A teammate crossing by, or as near only ahead in time,
    frees the room by itself and changes nothing."""
    import darrms_env
    from policies.darrms.perception import Neighbour
    from policies.darrms.radius_strategy import RADIUS_STRATEGIES, boxed_in

    cfg = darrms_env.DarrmsConfig()
    p = DarrmsParams()
    w, planner = p.radius, p.planner
    assert w.lower_bound(planner, 10.0, 12.0, 0.0, True) - w.lower_bound(planner, 10.0, 12.0) == pytest.approx(
        22.0 * w.boxed_in_s
    )
    pose = np.array([0.0, 0.0, 10.0, 0.0])
    reach, horizon = 2.0 * cfg.collision_distance, w.horizon_opt_s

    def mate(pos, vel, noncoop=False):
        return Neighbour(7, np.array(pos, float), np.array(vel, float), noncoop)

    abreast = mate([0.0, 6.0], [10.0, 0.0])
    crossing = mate([0.0, 6.0], [0.0, 10.0])  # 6 m away now, 21 m in 1.5 s
    closing = mate([20.0, 0.0], [0.0, 0.0])  # near only later: nothing to wait for yet
    assert boxed_in(pose, [abreast], reach, horizon)
    assert not boxed_in(pose, [crossing], reach, horizon)
    assert not boxed_in(pose, [closing], reach, horizon)
    assert not boxed_in(pose, [mate([0.0, 6.0], [10.0, 0.0], noncoop=True)], reach, horizon)
    assert not boxed_in(pose, [], reach, horizon)

    radii = {}
    for name, seen in (("free", [crossing]), ("boxed", [abreast, crossing])):
        strategy = RADIUS_STRATEGIES["adaptive"](cfg, p)
        strategy.radius("a")
        for _ in range(30):  # converge from r_max
            strategy.update("a", pose, seen, [], False)
        radii[name] = strategy.radius("a")
    assert radii["boxed"] == pytest.approx(radii["free"] + 22.0 * w.boxed_in_s, abs=0.05), radii
    off = RADIUS_STRATEGIES["adaptive"](cfg, p.replace(radius=w.replace(boxed_in_s=0.0)))
    off.radius("a")
    for _ in range(30):
        off.update("a", pose, [abreast, crossing], [], False)
    assert off.radius("a") == pytest.approx(radii["free"], abs=0.05)
