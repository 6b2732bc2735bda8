"""The compiled kernels (numba) against their numpy references, and the env with the kernels off.

Where libm's sin and cos (numba's) agree with numpy's on this machine, as on
the project's, the twins must agree bit for bit, signed zeros included
(:func:`test_the_fused_step_is_bit_identical_to_the_numpy_kernels`). Elsewhere the
tests allow rounding, 1e-12 relative, except where the answer is discrete
(slots, ids, pairs, flags).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import darrms_env
from darrms_env import actions, compiled, dynamics, kernels, observation, proximity, rewards
from darrms_env.core import BatchedCore

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="numba is off (DARRMS_ENV_NUMBA=0) or not installed")

RTOL = 1e-12


def _world(rng: np.random.Generator, g: int, m: int, spread: float = 60.0) -> tuple[np.ndarray, ...]:
    xy = rng.uniform(-spread, spread, (g, m, 2))
    states = np.concatenate([xy, rng.uniform(0, 15, (g, m, 1)), rng.uniform(-np.pi, np.pi, (g, m, 1))], axis=2)
    goals = rng.uniform(-300, 300, (g, m, 2))
    goals[0, 0] = states[0, 0, :2]  # one agent exactly at its goal: the bearing reads straight ahead
    radii = rng.uniform(10, 100, (g, m))
    ids = np.broadcast_to(np.arange(m), (g, m))
    return states, goals, radii, ids


def _close(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype
    np.testing.assert_allclose(a.astype(float), b.astype(float), rtol=RTOL, atol=1e-9)


@pytest.mark.parametrize(
    ("m", "k_neighbors", "noise"),
    [(1, None, 0.5), (2, None, 0.5), (9, None, 0.5), (9, 3, 2.0), (9, 0, 0.5), (12, None, 0.0), (40, 5, 5.0)],
)
def test_compiled_perception_equals_numpy(m, k_neighbors, noise):
    n_coop = max(m - 2, 1)
    cfg = darrms_env.make_config(
        n_coop=n_coop, n_noncoop=m - n_coop, k_neighbors=k_neighbors, pos_noise_std=noise, vel_noise_std=noise
    )
    rng = np.random.default_rng(m)
    states, goals, radii, ids = _world(rng, 3, m)
    noncoop = ids >= m - 2
    got = kernels.compiled_perceive(
        cfg, states, goals, radii, noncoop, ids, [np.random.default_rng(s) for s in range(3)]
    )
    ref = observation.perceive(cfg, states, goals, radii, noncoop, ids, [np.random.default_rng(s) for s in range(3)])
    for field, a, b in zip(ref._fields, got, ref, strict=True):
        if field in ("neighbor_ids", "num_attended"):
            assert np.array_equal(a, b), field
        else:
            _close(a, b)


def test_compiled_perception_keeps_a_neighbour_exactly_at_the_radius():
    cfg = darrms_env.make_config(n_coop=2, n_noncoop=1)
    states = np.zeros((1, 3, 4))
    states[0, 1, 0], states[0, 2, 0] = 30.0, 30.5  # agent 0's radius is exactly 30 m
    goals, radii, ids = np.ones((1, 3, 2)), np.array([[30.0, 100.0, 100.0]]), np.arange(3)[None]
    got = kernels.compiled_perceive(cfg, states, goals, radii, ids >= 2, ids, [np.random.default_rng(0)])
    ref = observation.perceive(cfg, states, goals, radii, ids >= 2, ids, [np.random.default_rng(0)])
    assert got.neighbor_ids[0, 0].tolist() == ref.neighbor_ids[0, 0].tolist() == [1, -1]


def test_compiled_perception_breaks_distance_ties_by_index_as_the_stable_sort():
    cfg = darrms_env.make_config(n_coop=5, n_noncoop=1, k_neighbors=2)
    states = np.zeros((1, 6, 4))
    states[0, 1:, 0] = [10.0, -10.0, 10.0, 0.0, 20.0]  # three neighbours at exactly 10 m of agent 0
    states[0, 4, 1] = 10.0
    goals, radii, ids = np.ones((1, 6, 2)), np.full((1, 6), 50.0), np.arange(6)[None]
    rng = [np.random.default_rng(0)]
    got = kernels.compiled_perceive(cfg, states, goals, radii, ids >= 5, ids, rng)
    ref = observation.perceive(cfg, states, goals, radii, ids >= 5, ids, [np.random.default_rng(0)])
    assert got.neighbor_ids[0, 0].tolist() == ref.neighbor_ids[0, 0].tolist() == [1, 2]


def test_compiled_proximity_equals_numpy_including_the_pair_list():
    rng = np.random.default_rng(3)
    old = rng.uniform(-20, 20, (4, 10, 2))
    new = old + rng.uniform(-3, 3, old.shape)
    new[1, 2] = old[1, 2]  # an agent that does not move (the zero-length sweep)
    got = kernels.compiled_check(old, new, 6.0, 1.5)
    ref = proximity.check(old, new, 6.0, 1.5)
    _close(got.min_separation, ref.min_separation)
    assert np.array_equal(got.collided, ref.collided) and got.pairs.tolist() == ref.pairs.tolist()
    assert len(ref.pairs) > 3  # the case checks real contacts


def test_compiled_dynamics_compile_the_single_source_and_equal_numpy():
    cfg = darrms_env.make_config()
    bounds = dynamics.ControlBounds.from_config(cfg)
    rng = np.random.default_rng(4)
    states = np.column_stack([rng.uniform(-50, 50, (200, 2)), rng.uniform(0, cfg.v_max, 200), rng.uniform(-4, 4, 200)])
    controls = rng.uniform(-8, 8, (200, 2))  # beyond every bound: saturation, the speed clamp, heading wraps
    got = kernels.compiled_step(states, controls, bounds, cfg.dt)
    _close(got, dynamics.step(states, controls, bounds, cfg.dt))
    assert ((got[:, 3] > -np.pi) & (got[:, 3] <= np.pi)).all() and (got[:, 2] >= 0).all()


def test_held_controls_roll_out_as_repeated_numpy_steps(monkeypatch):
    """The safety check's candidate paths: one compiled call, the same states as stepping numpy, and the fallback."""
    cfg = darrms_env.make_config()
    bounds = dynamics.ControlBounds.from_config(cfg)
    rng = np.random.default_rng(6)
    states = np.column_stack([rng.uniform(-50, 50, (9, 2)), rng.uniform(0, cfg.v_max, 9), rng.uniform(-3, 3, 9)])
    controls = rng.uniform(-8, 8, (9, 2))
    ref = [states]
    for _ in range(20):
        ref.append(dynamics.step(ref[-1], controls, bounds, cfg.dt))
    _close(darrms_env.hold_controls(states, controls, 20, bounds, cfg.dt), np.array(ref))
    monkeypatch.setattr(kernels, "ENABLED", False)
    _close(darrms_env.hold_controls(states, controls, 20, bounds, cfg.dt), np.array(ref))


def test_compiled_actuation_and_clip_equal_numpy():
    cfg = darrms_env.make_config(n_coop=4, n_noncoop=1)
    rng = np.random.default_rng(5)
    raw = rng.uniform(-1.5, 1.5, (4, 3)).astype(np.float32)
    raw[0] = [-0.0, 0.0, 1.0]
    u, clipped, finite = kernels.clip_actions(raw)
    ref_u, ref_clipped = actions.clip_actions(raw)
    assert finite and np.array_equal(u, ref_u) and np.array_equal(clipped, ref_clipped)
    assert not kernels.clip_actions(np.array([[0.0, np.nan, 0.0]]))[2]
    radii, controls = np.zeros((1, 5)), np.zeros((1, 5, 2))
    kernels.actuate(u[None], cfg, radii, controls)
    phys = actions.to_physical(u, cfg)
    _close(controls[0, :4], phys[:, :2])
    _close(radii[0, :4], phys[:, 2])


def _numpy_world_step(cfg, before, controls, goals, radii, prev, noncoop, ids, rngs):
    """The fused step's reference: the numpy kernels one by one."""
    after = dynamics.step(before, controls, dynamics.ControlBounds.from_config(cfg), cfg.dt)
    prox = proximity.check(before[..., :2], after[..., :2], cfg.collision_distance, cfg.v_max * cfg.dt)
    dist = np.hypot(goals[..., 0] - after[..., 0], goals[..., 1] - after[..., 1])
    reached = dist <= cfg.goal_tolerance
    base = rewards.base_reward(prev - dist, reached, prox.collided, radii, rewards.BaseWeights.from_config(cfg))
    p = observation.perceive(cfg, after, goals, radii, noncoop, ids, rngs)
    return kernels.Moved(after, prox, dist, reached, base, p)


def _fused_case(seed):
    cfg = darrms_env.make_config(n_coop=6, n_noncoop=2, body_radius=4.0, pos_noise_std=2.0, vel_noise_std=2.0)
    rng = np.random.default_rng(seed)
    before, goals, radii, ids = _world(rng, 3, 8, spread=25.0)
    goals[1, 3] = before[1, 3, :2] + 0.5  # one agent arrives this step
    args = (before, rng.uniform(-3, 3, (3, 8, 2)), goals, radii, rng.uniform(0, 300, (3, 8)), ids >= 6, ids)
    got = kernels.world_step(cfg, *args, [np.random.default_rng(s) for s in range(3)])
    ref = _numpy_world_step(cfg, *args, [np.random.default_rng(s) for s in range(3)])
    return got, ref


def _leaves(moved):
    return {
        "after": moved.after, "goal_dist": moved.goal_dist, "reached": moved.reached, "base": moved.base_reward,
        **{f"proximity.{k}": v for k, v in moved.proximity._asdict().items()},
        **{f"perception.{k}": v for k, v in moved.perception._asdict().items()},
    }  # fmt: skip


def test_compiled_world_step_equals_the_numpy_kernels_one_by_one():
    got, ref = _fused_case(6)
    assert len(ref.proximity.pairs) and ref.reached.any()  # real contacts and an arrival
    for name, a in _leaves(got).items():
        b = _leaves(ref)[name]
        if a.dtype.kind in "biu":
            assert np.array_equal(a, b), name
        else:
            _close(a, b)


def _trig_agrees() -> bool:
    """Whether numba's (libm's) sin and cos give numpy's bits here: then every twin must too."""
    x = np.random.default_rng(0).uniform(-np.pi, np.pi, (1, 257, 4))
    c = np.zeros((1, 257, 2))
    s = kernels.compiled_step(x, c, dynamics.ControlBounds.from_config(darrms_env.make_config()), 0.1)
    return (
        s.tobytes() == dynamics.step(x, c, dynamics.ControlBounds.from_config(darrms_env.make_config()), 0.1).tobytes()
    )


@pytest.mark.skipif(not _trig_agrees(), reason="libm and numpy round sin/cos differently on this machine")
@pytest.mark.parametrize("seed", range(4))
def test_the_fused_step_is_bit_identical_to_the_numpy_kernels(seed):
    got, ref = _fused_case(seed)
    for name, a in _leaves(got).items():
        assert a.tobytes() == _leaves(ref)[name].tobytes(), name  # bytes: -0.0 and 0.0 differ too


def test_the_kernels_cache_key_covers_every_source_compiled_in():
    digest = compiled.sources_digest(kernels._SOURCES)
    assert digest == kernels.SOURCES_DIGEST, f"set darrms_env.kernels.SOURCES_DIGEST = {digest!r}"


@pytest.mark.parametrize("dtype", [np.bool_, np.int8, np.float16, np.float32, np.float64, np.longdouble])
def test_every_real_action_dtype_steps_the_env(dtype):
    env = darrms_env.parallel_env(n_coop=2, n_noncoop=1)
    env.reset(seed=0)
    _, rewards_, *_ = env.step({a: np.ones(3, dtype=dtype) for a in env.agents})
    assert all(np.isfinite(r) for r in rewards_.values())


@pytest.mark.parametrize("shape", [(1, 3, 3), (1, 1, 3), (2, 2, 3), (1, 2, 4), (1, 2)])
def test_the_core_refuses_actions_of_the_wrong_shape(shape):
    core = BatchedCore(darrms_env.make_config(n_coop=2, n_noncoop=1), 1)
    core.reset([0], [0])
    radii = core.radii.copy()
    with pytest.raises(ValueError, match="actions shape"):
        core.step(np.zeros(shape))
    assert np.array_equal(core.radii, radii)  # nothing written


def test_an_episode_without_numba_matches_the_compiled_one():
    """The whole env with DARRMS_ENV_NUMBA=0 (a fresh interpreter): the same episode, to rounding."""
    code = (
        "import json, numpy as np, darrms_env;"
        "env = darrms_env.parallel_env(n_coop=3, n_noncoop=2, noncoop_behavior='erratic', max_steps=80);"
        "obs, _ = env.reset(seed=5); rng = np.random.default_rng(0); out = [];"
        "exec('while env.agents:\\n"
        " obs, rew, term, trunc, info = env.step({a: rng.uniform(-1, 1, 3) for a in env.agents})\\n"
        ' out.append([[float(x) for x in obs[a]] + [rew[a], info[a]["min_separation"]] for a in sorted(obs)])\');'
        "print(json.dumps({'enabled': darrms_env.kernels.ENABLED, 'steps': out}))"
    )
    runs = {}
    for flag in ("1", "0"):
        env = {**os.environ, "DARRMS_ENV_NUMBA": flag}
        res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        runs[flag] = json.loads(res.stdout.strip().splitlines()[-1])
    assert runs["1"]["enabled"] and not runs["0"]["enabled"]
    fast, slow = runs["1"]["steps"], runs["0"]["steps"]
    assert len(fast) == len(slow) > 10
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_allclose(np.array(a, dtype=float), np.array(b, dtype=float), rtol=1e-9, atol=1e-6)
