"""The shipped training examples run end to end on a tiny budget: they save weights that load and print the table."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _run(script: str, stacks: tuple[str, ...], tmp_path: Path, *flags: str) -> tuple[Path, str]:
    for name in stacks:
        pytest.importorskip(name)
    out = tmp_path / "policy.npz"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    argv = [sys.executable, "-W", "ignore", str(EXAMPLES / script), "--seed", "0", "--out", str(out), *flags]
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc.stdout


def _check_saved(path: Path, stdout: str, stack: str) -> None:
    with np.load(path, allow_pickle=False) as f:  # weights only: no pickle needed to read it
        meta = json.loads(str(f["meta"]))
        w0, w_last = f["W0"], f[f"W{sum(k.startswith('W') for k in f.files) - 1}"]
    assert meta["stack"] == stack and meta["seed"] == 0
    assert w0.shape[1] == 28 and w_last.shape[0] >= 3  # the default observation in, at least the action out
    assert "| return | reach_rate | collision_rate | radius_near_m | radius_alone_m |" in stdout
    row = stdout.split("|---|")[-1].splitlines()[1]
    assert len([c for c in row.split("|") if c.strip()]) == 7


def test_torchrl_mappo_tiny_budget(tmp_path):
    path, stdout = _run(
        "torchrl_mappo.py", ("torch", "torchrl"), tmp_path, "--frames", "800", "--worlds", "4", "--eval-episodes", "1"
    )
    _check_saved(path, stdout, "torchrl")


def test_rllib_ppo_tiny_budget(tmp_path):
    path, stdout = _run("rllib_ppo.py", ("torch", "ray.rllib"), tmp_path, "--frames", "500", "--eval-episodes", "1")
    _check_saved(path, stdout, "rllib")


def test_saved_policy_matches_the_trained_actor():
    """The exported MLP (input scale folded in) gives the TorchRL actor's Gaussian mean on raw observations."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("torchrl")
    sys.path.insert(0, str(EXAMPLES))
    try:
        import torchrl_mappo as ex
        from policy_io import act, input_scale
    finally:
        sys.path.remove(str(EXAMPLES))
    env = ex.DarrmsTorchEnv(num_envs=2, **ex.ENV)
    env.set_seed(3)
    scale = input_scale(ex.ENV)
    actor, _, mlp = ex.build(env, scale)
    td = env.reset()
    with torch.no_grad():
        loc = actor(td)["coop", "loc"].numpy().reshape(-1, 3)
    obs = td["coop", "observation"].numpy().reshape(loc.shape[0], -1)
    np.testing.assert_allclose(act(ex.exported_layers(mlp, scale), "tanh", obs), np.clip(loc, -1, 1), atol=1e-5)
