"""The shipped training examples run end to end on a tiny budget: they save weights that load and print the table."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import darrms_env

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
TABLE_HEAD = "| Policy | Return | Reach rate | Collided agents (pairs) |"


def _run(script: str, stacks: tuple[str, ...], tmp_path: Path, *flags: str) -> tuple[Path, str]:
    for name in stacks:
        pytest.importorskip(name)
    out = tmp_path / "policy.npz"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    argv = [sys.executable, "-W", "ignore", str(EXAMPLES / script), "--seed", "0", "--out", str(out)]
    argv += [*flags, "--eval-scenarios", "1", "--compare", ""]
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc.stdout


def _check(path: Path, stdout: str, trained_by: str) -> None:
    from policies.learned import load_mlp

    mlp = load_mlp(path)  # weights only, checked: shapes chained, finite, 3 actions
    overrides = mlp.meta["env"]
    obs, _ = darrms_env.parallel_env(**overrides).reset(seed=0)
    actions = mlp(np.stack(list(obs.values())))
    assert actions.shape == (len(obs), darrms_env.ACTION_DIM) and np.all(np.abs(actions) <= 1.0)
    assert trained_by in mlp.meta["trained_by"] and mlp.meta["seed"] == 0
    assert mlp.obs_scale is not None and np.all(mlp.obs_scale > 0)
    head, row = stdout[stdout.index(TABLE_HEAD) :].splitlines()[::2][:2]
    assert row.startswith(f"| `learned:{path}` |") and len(row.split("|")) == len(head.split("|"))


def test_torchrl_mappo_tiny_budget(tmp_path):
    flags = ("--frames", "800", "--worlds", "4")
    path, stdout = _run("torchrl_mappo.py", ("torch", "torchrl"), tmp_path, *flags)
    _check(path, stdout, "TorchRL MAPPO")


def test_rllib_ppo_tiny_budget(tmp_path):
    path, stdout = _run("rllib_ppo.py", ("torch", "ray.rllib"), tmp_path, "--frames", "500")
    _check(path, stdout, "RLlib")
    assert "iter   0" in stdout  # RLlib trained at least one iteration


def test_sb3_ppo_tiny_budget(tmp_path):
    flags = ("--timesteps", "2000", "--worlds", "2")
    path, stdout = _run("sb3_ppo.py", ("torch", "stable_baselines3"), tmp_path, *flags)
    _check(path, stdout, "SB3 PPO")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--threads", "0"], "argument --threads: '0' is not allowed; allowed: a finite int > 0"),
        (["--eval-scenarios", "-2"], "argument --eval-scenarios: '-2' is not allowed"),
        (["--minutes", "nan"], "argument --minutes: 'nan' is not allowed; allowed: a finite float > 0"),
        (["--reward", "[]"], "allowed: a JSON object of world overrides"),
        (["--reward", '{"dt": -1}'], "'dt' = -1 is not allowed"),
        (["--compare", "fixed,nosuch"], "'policy' = 'nosuch' is not allowed"),
        (["--out", str(ROOT / "README.md" / "x.npz")], "allowed: a file path whose folders are folders"),
        (["--seed", "-1"], "--seed -1 is not allowed"),
        (["--eval-seed", "-1"], "--eval-seed -1 is not allowed"),
        (["--compare", "fixed,fixed"], "none named twice"),
        (["--eval-scenarios", "100000000"], "'n_scenarios' = 100000000 is not allowed"),
    ],
)
def test_the_examples_refuse_a_bad_flag_before_training(argv, message, capsys, monkeypatch):
    """A typo in what is used only after training (the compared policies, the output path) used to surface
    after the whole run; a budget of 0 trained one rollout and saved it."""
    monkeypatch.syspath_prepend(str(EXAMPLES))
    import training

    p = training.parser("An example.", "policy.npz")
    training.budget_flags(p, "steps")
    p.add_argument("--reward", type=training.json_object, default={})
    with pytest.raises(SystemExit) as exit_:
        training.parse(p, argv)
    assert exit_.value.code == 2 and message in capsys.readouterr().err
    assert training.parse(p, []).compare == "fixed,darrms"  # the defaults pass
