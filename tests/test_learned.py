"""The learned team policy: a weights-only file run in numpy, beside the scripted ones, and bad files refused."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

import darrms_env
from benchmarks import cli
from benchmarks.tasks import make_tasks
from darrms_env import make_config, obs_dim
from policies.learned import LearnedPolicy, layers_from_torch, load_mlp, save_mlp
from policies.registry import make_policy

D = obs_dim(make_config())


def _layers(seed=0, obs_dim=D, hidden=8):
    rng = np.random.default_rng(seed)
    return [
        (rng.normal(0, 0.2, (hidden, obs_dim)), rng.normal(0, 0.1, hidden)),
        (rng.normal(0, 0.2, (3, hidden)), np.array([0.6, 0.0, 2.0])),  # radius column saturates: clipped
    ]


@pytest.fixture
def tiny(tmp_path):
    return save_mlp(tmp_path / "tiny.npz", _layers(), activation="tanh", meta={"trained_by": "test", "note": "x"})


def test_saved_mlp_round_trips_and_acts_as_a_clipped_tanh_network(tiny):
    mlp = load_mlp(tiny)
    assert mlp.activation == "tanh" and mlp.obs_dim == D and mlp.meta["act_dim"] == 3
    assert mlp.meta["note"] == "x" and mlp.meta["env"] == {} and len(mlp.sha256) == 64
    (w0, b0), (w1, b1) = _layers()
    obs = np.random.default_rng(1).normal(size=(5, D))
    expected = np.clip(np.tanh(obs @ w0.T + b0) @ w1.T + b1, -1, 1)
    np.testing.assert_allclose(mlp(obs), expected, atol=1e-5)  # float32 storage
    assert np.all(mlp(obs)[:, 2] == 1.0)


def test_learned_policy_drives_the_living_cooperative_agents_in_one_batch(tiny):
    policy = make_policy(f"learned:{tiny}")
    assert isinstance(policy, LearnedPolicy) and policy.name == f"learned:{tiny}"
    env = darrms_env.parallel_env()
    policy.reset(env.config, 0)
    obs, infos = env.reset(seed=3)
    actions = policy.act(obs, infos)
    assert sorted(actions) == ["coop_0", "coop_1", "coop_2"]
    batch = load_mlp(tiny)(np.stack([obs[a] for a in sorted(actions)]))
    for i, a in enumerate(sorted(actions)):
        np.testing.assert_allclose(actions[a], batch[i], atol=1e-6)
        assert actions[a].dtype == np.float32
    obs2, *_, infos2 = env.step(actions)
    assert policy.accounting.agent_steps == 3 and policy.accounting.planner_bytes > 0
    bad = {a: np.full_like(o, np.nan) for a, o in obs2.items()}
    acts = policy.act(bad, infos2)
    assert policy.accounting.input_faults == 3 and all(v[2] == 1.0 for v in acts.values())  # brake, widest radius


@pytest.mark.slow
def test_run_with_a_learned_policy_beside_fixed(tiny, tmp_path, capsys):
    out = tmp_path / "run"
    name = f"learned:{tiny}"
    argv = ["run", "--scenarios", "2", "--policies", f"fixed,{name}", "--out", str(out), "--no-plots"]
    argv += ["--no-progress", "--workers", "2", "--set", "max_steps=150"]
    assert cli.main(argv) == 0
    final = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(final["ratios"]) == {name}
    records = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    assert sorted({r["policy"] for r in records}) == sorted({"fixed", name})
    learned = [r for r in records if r["policy"] == name]
    assert all(r["solves"] == 0 and r["mean_return"] is not None for r in learned)
    configs = json.loads((out / "run.json").read_text())["identity"]["configs"]
    assert {c.get("weights_sha256") for c in configs.values()} == {None, load_mlp(tiny).sha256}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["paired"][name]["baseline"] == "fixed"
    assert summary["policies"][name]["episodes"] == 2

    # A changed weights file is another run: --resume refuses it.
    save_mlp(tiny, _layers(seed=1), activation="relu", meta={})
    assert cli.main([*argv, "--resume"]) == 2
    assert "config weights_sha256: stored" in capsys.readouterr().err


def test_identity_follows_the_file_content_not_its_name(tiny, tmp_path):
    twin = tmp_path / "twin.npz"
    twin.write_bytes(tiny.read_bytes())
    a = make_tasks([f"learned:{tiny}"], 1)[0]
    b = make_tasks([f"learned:{twin}"], 1)[0]
    assert a.weights_sha256 == b.weights_sha256 and a.config_hash == b.config_hash
    save_mlp(twin, _layers(seed=2), activation="tanh", meta={})
    assert make_tasks([f"learned:{twin}"], 1)[0].config_hash != a.config_hash
    assert make_tasks(["fixed"], 1)[0].weights_sha256 is None


def test_a_file_changed_after_planning_is_refused_by_the_episode(tiny):
    from benchmarks.episode import run_episode

    task = make_tasks([f"learned:{tiny}"], 1, env_overrides={"max_steps": 5})[0]
    save_mlp(tiny, _layers(seed=4), activation="tanh", meta={})
    with pytest.raises(ValueError, match="weights_sha256.*changed"):
        run_episode(task)


# --- bad files ------------------------------------------------------------------------------------
def _npz(path, **arrays):
    np.savez(path, **arrays)
    return path


def _meta(**kw):
    return np.array(json.dumps({"activation": "tanh", "obs_dim": D, "act_dim": 3, "env": {}, **kw}))


def _bad_files(tmp_path):
    (w0, b0), (w1, b1) = _layers()
    good = {"W0": w0, "b0": b0, "W1": w1, "b1": b1}
    pickled = tmp_path / "pickled.npz"
    pickled.write_bytes(pickle.dumps({"W0": w0}))
    nan_w = w1.copy()
    nan_w[0, 0] = np.nan
    return {
        "missing": (tmp_path / "nope.npz", "an existing file"),
        "pickle": (pickled, "pickles and Python objects are never loaded"),
        "object array": (
            _npz(tmp_path / "obj.npz", **good, meta=_meta(), extra=np.array([{"a": 1}], dtype=object)),
            "never loaded",
        ),
        "not a zip": (_text(tmp_path / "text.npz"), "never loaded"),
        "no meta": (_npz(tmp_path / "nometa.npz", **good), "'meta'"),
        "meta not json": (_npz(tmp_path / "badjson.npz", **good, meta=np.array("{nope")), "JSON"),
        "non-finite": (_npz(tmp_path / "nan.npz", **{**good, "W1": nan_w}, meta=_meta()), "finite numbers"),
        "chain broken": (
            _npz(tmp_path / "chain.npz", **{**good, "W1": np.zeros((3, 5))}, meta=_meta()),
            "W1 shape",
        ),
        "bias shape": (_npz(tmp_path / "bias.npz", **{**good, "b0": np.zeros(3)}, meta=_meta()), "b0 shape"),
        "missing b1": (_npz(tmp_path / "nob.npz", W0=w0, b0=b0, W1=w1, meta=_meta()), "both W1 and b1"),
        "two actions": (
            _npz(tmp_path / "act2.npz", W0=w0, b0=b0, W1=w1[:2], b1=b1[:2], meta=_meta(act_dim=2)),
            "act_dim",
        ),
        "activation": (_npz(tmp_path / "act.npz", **good, meta=_meta(activation="gelu")), "activation"),
        "meta obs_dim": (_npz(tmp_path / "od.npz", **good, meta=_meta(obs_dim=D + 1)), "input size of W0"),
        "unknown array": (_npz(tmp_path / "unk.npz", **good, meta=_meta(), W3=w0), "unknown array"),
    }


def _text(path):
    path.write_text("not weights\n")
    return path


def test_bad_weights_files_are_refused_with_a_clear_message(tmp_path):
    for case, (path, needle) in _bad_files(tmp_path).items():
        with pytest.raises(ValueError) as e:
            load_mlp(path)
        assert needle in str(e.value), (case, str(e.value))
        assert str(path) in str(e.value), case


def test_bad_file_or_wrong_world_exits_2_before_any_episode(tiny, tmp_path, capsys):
    out = tmp_path / "never"
    for policies, needle in [
        (f"fixed,learned:{tmp_path / 'nope.npz'}", "an existing file"),
        (f"fixed,learned:{_text(tmp_path / 'text.npz')}", "never loaded"),
    ]:
        assert cli.main(["run", "--scenarios", "1", "--policies", policies, "--out", str(out)]) == 2
        assert needle in capsys.readouterr().err
    # The file was trained with 3 + 1 agents: 5 + 1 have more neighbour slots.
    argv = ["run", "--scenarios", "1", "--policies", f"fixed,learned:{tiny}", "--n-coop", "5", "--out", str(out)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "obs_dim" in err and f"{obs_dim(make_config(n_coop=5))}" in err
    assert not (out / "records.jsonl").exists()


def test_save_refuses_what_it_could_not_load(tmp_path):
    with pytest.raises(ValueError, match="activation"):
        save_mlp(tmp_path / "a.npz", _layers(), activation="gelu", meta={})
    with pytest.raises(ValueError, match="ending in .npz"):
        save_mlp(tmp_path / "a.pt", _layers(), activation="tanh", meta={})
    with pytest.raises(ValueError, match="JSON"):
        save_mlp(tmp_path / "a.npz", _layers(), activation="tanh", meta={"x": object()})
    with pytest.raises(ValueError, match="W1 shape"):
        save_mlp(tmp_path / "a.npz", [_layers()[0], (np.zeros((3, 4)), np.zeros(3))], activation="tanh", meta={})


# --- from torch and SB3 ---------------------------------------------------------------------------
def test_layers_from_torch_walks_linear_and_one_activation():
    torch = pytest.importorskip("torch")
    nn = torch.nn
    net = nn.Sequential(nn.Linear(4, 6), nn.ReLU(), nn.Sequential(nn.Linear(6, 5), nn.ReLU()), nn.Linear(5, 3))
    layers, act = layers_from_torch(net)
    assert act == "relu" and [w.shape for w, _ in layers] == [(6, 4), (5, 6), (3, 5)]
    x = np.random.default_rng(0).normal(size=(7, 4))
    h = x
    for i, (w, b) in enumerate(layers):
        h = h @ w.T + b
        h = np.maximum(h, 0) if i < 2 else h
    with torch.no_grad():
        np.testing.assert_allclose(net(torch.as_tensor(x, dtype=torch.float32)).numpy(), h, atol=1e-5)
    assert layers_from_torch(nn.Sequential()) == ([], None)
    hidden, act = layers_from_torch(nn.Sequential(nn.Linear(4, 6), nn.Tanh()), hidden=True)
    assert act == "tanh" and len(hidden) == 1
    with pytest.raises(ValueError, match="ends with its activation"):
        layers_from_torch(nn.Linear(4, 3), hidden=True)
    for bad in (
        nn.Sequential(nn.Linear(4, 4), nn.Tanh(), nn.Linear(4, 4), nn.ReLU(), nn.Linear(4, 3)),
        nn.Sequential(nn.Linear(4, 4), nn.Linear(4, 3)),
        nn.Sequential(nn.Linear(4, 4), nn.GELU(), nn.Linear(4, 3)),
        nn.Sequential(nn.Linear(4, 3), nn.Tanh()),  # an output activation the saved MLP would not apply
    ):
        with pytest.raises(ValueError, match="'module'"):
            layers_from_torch(bad)


def test_sb3_ppo_export_matches_torch_deterministic_actions(tmp_path):
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO

    from policies.learned import export_sb3_ppo

    torch.set_num_threads(1)
    env = darrms_env.parallel_env()

    class OneAgent(gym.Env):
        observation_space = env.observation_space("coop_0")
        action_space = env.action_space("coop_0")

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, False, False, {}

    model = PPO("MlpPolicy", OneAgent(), n_steps=64, batch_size=32, seed=0, policy_kwargs={"net_arch": [16, 16]})
    with torch.no_grad():  # move the action head off its near-zero init, so clipping is exercised
        model.policy.action_net.bias.copy_(torch.tensor([0.3, -2.0, 2.0]))
    path = export_sb3_ppo(model, tmp_path / "ppo.npz", {"n_coop": 3}, note="test")
    mlp = load_mlp(path)
    assert mlp.meta["env"] == {"n_coop": 3} and "stable-baselines3" in mlp.meta["trained_by"]
    obs, infos = env.reset(seed=0)
    batch = np.stack([obs[a] for a in env.agents])
    for _ in range(20):
        batch = np.concatenate([batch, OneAgent.observation_space.sample()[None]])
    expected, _ = model.predict(batch, deterministic=True)  # the Gaussian mean, clipped to the box
    np.testing.assert_allclose(mlp(batch), expected, atol=1e-5)
    assert np.any(np.abs(expected) == 1.0)
    policy = LearnedPolicy(mlp)
    policy.reset(env.config)
    actions = policy.act(obs, infos)
    for a, act in actions.items():
        np.testing.assert_allclose(act, model.predict(obs[a], deterministic=True)[0], atol=1e-5)
    with pytest.raises(TypeError, match="ActorCriticPolicy"):
        export_sb3_ppo(object(), tmp_path / "x.npz")


def test_evaluate_learned_prints_the_learners_table(tiny, tmp_path):
    import benchmarks

    table = benchmarks.evaluate_learned(tiny, scenarios=1, policies=("goal_seeking",), overrides={"max_steps": 60})
    lines = table.strip().splitlines()
    assert len(lines) == 4 and "Reach rate" in lines[0] and "closing within 50 m" in lines[0]
    assert lines[2].startswith("| `goal_seeking` |") and lines[3].startswith(f"| `learned:{tiny}` |")
    kept = tmp_path / "kept"
    benchmarks.evaluate_learned(tiny, scenarios=1, policies=("goal_seeking",), overrides={"max_steps": 60}, out=kept)
    assert (kept / "records.jsonl").exists()


def test_a_single_npy_array_is_named_not_a_bare_traceback(tmp_path):
    """``np.load`` of a .npy gives an array, no context manager: the format message was never reached."""
    path = tmp_path / "w.npy"
    np.save(path, np.zeros(3))
    with pytest.raises(ValueError, match=r"found a single \.npy array"):
        load_mlp(path)
