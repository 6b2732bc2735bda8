"""What both training examples share: the fixed input scale, saving the actor, and the closing table.

The examples train on observations multiplied by a fixed per-feature scale (one
over the Box bound, the bound capped at twice R_max so the goal distance keeps
its resolution) and save it as the file's ``obs_scale``, so the weights run on
the raw observation. The table is :func:`benchmarks.evaluate.evaluate_learned`: the
paired benchmark, the same as ``darrms-bench run --policies fixed,darrms,learned:PATH``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import darrms_env
from benchmarks.evaluate import evaluate_learned  # the submodule: torchrl ships a stray top-level `benchmarks` folder
from benchmarks.tasks import make_tasks
from policies.learned import MLP, save_mlp

Layers = list[tuple[np.ndarray, np.ndarray]]

LEARNABLE_REWARD: dict[str, Any] = {
    "threat_penalty": 0.3,
    "threat_distance_m": 20.0,
    "threat_horizon_s": 5.0,
    "near_miss_penalty": 0.1,
    "collision_penalty": 30.0,
}
"""The reward options the examples train with: the README's experiment found that ``threat_penalty`` makes the
radius grow with risk, and this setting was the safest of those that did (``{}`` is the env's default reward)."""


def input_scale(overrides: dict[str, Any]) -> np.ndarray:
    """Per-feature factor on the observation: 1 / its Box bound, the bound capped at 2 * R_max and at least 1."""
    env = darrms_env.parallel_env(**overrides)
    space = env.observation_space(env.possible_agents[0])
    bound = np.maximum(np.abs(space.low), np.abs(space.high)).astype(np.float64)
    return 1.0 / np.clip(bound, 1.0, 2.0 * env.config.r_max)


def save_actor(
    path: str | Path, layers: Layers, activation: str, scale: np.ndarray, overrides: dict[str, Any], **notes: Any
) -> Path:
    """The actor as a weights-only ``.npz`` (:mod:`policies.learned`), checked by loading it back.

    Only the first ``ACTION_DIM`` outputs are kept: the Gaussian mean (the rest parametrise its scale).
    """
    w, b = layers[-1]
    layers = [*layers[:-1], (w[: darrms_env.ACTION_DIM], b[: darrms_env.ACTION_DIM])]
    meta = {"env": dict(overrides), **notes}
    return save_mlp(path, layers, activation=activation, meta=meta, obs_scale=scale)


def check_export(mlp: MLP, raw_obs: np.ndarray, want: np.ndarray) -> None:
    """The saved file must reproduce the trained actor's Gaussian mean: fail loudly if a stack's layout differs."""
    got = mlp(raw_obs)
    if not np.allclose(got, np.clip(want, -1.0, 1.0), atol=1e-4):
        raise RuntimeError(f"the exported actor differs from the trained one by {np.abs(got - want).max():.3g}")


def positive(kind: type) -> Callable[[str], Any]:
    """An argparse type: a finite number of ``kind`` above 0 (a budget or count of 0 trained one rollout and
    saved it)."""

    def above_zero(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not (value > 0 and (kind is int or math.isfinite(value))):
            raise argparse.ArgumentTypeError(f"{text!r} is not allowed; allowed: a finite {kind.__name__} > 0")
        return value

    return above_zero


def json_object(text: str) -> dict[str, Any]:
    """An argparse type: a JSON object (world overrides)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"{text!r} is not JSON ({e})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed; allowed: a JSON object of world overrides")
    return value


def parser(doc: str, out: str) -> argparse.ArgumentParser:
    """The flags every example takes: seed, threads, where to save, and the closing table's scenarios."""
    p = argparse.ArgumentParser(description=doc.split("\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=positive(int), default=1, help="torch threads")
    p.add_argument("--out", default=out, help="where the weights-only .npz goes")
    p.add_argument("--eval-scenarios", type=positive(int), default=20, help="paired scenarios of the closing table")
    p.add_argument("--eval-seed", type=int, default=1000, help="first scenario seed of the closing table")
    p.add_argument("--compare", default="fixed,darrms", help="scripted policies beside the learned one")
    return p


def parse(
    p: argparse.ArgumentParser, argv: list[str] | None, overrides: dict[str, Any] | None = None
) -> argparse.Namespace:
    """``p``'s arguments, with what would fail only after training checked now: the compared policies, the
    world ``overrides`` trained with (``None``: the ``--reward`` flag's), and where the weights go (a typo
    there used to cost the whole run)."""
    args = p.parse_args(argv)
    for flag, seed in (("--seed", args.seed), ("--eval-seed", args.eval_seed)):
        if seed < 0:
            p.error(f"{flag} {seed} is not allowed; allowed: an integer >= 0")
    try:
        # The closing table's own checks (world, policies, seed, count), with goal seeking standing in for the
        # policy not trained yet when nothing is compared.
        world = args.reward if overrides is None else overrides
        make_tasks(compared(args) or ["goal_seeking"], args.eval_scenarios, args.eval_seed, world)
    except (TypeError, ValueError) as e:
        p.error(str(e))
    out = Path(args.out)
    if out.is_dir() or any(parent.exists() and not parent.is_dir() for parent in out.parents):
        p.error(f"--out {args.out!r} is not allowed; allowed: a file path whose folders are folders")
    return args


def compared(args: argparse.Namespace) -> list[str]:
    """The scripted policies of ``--compare``, beside the learned one in the closing table."""
    return [name for name in args.compare.split(",") if name]


def budget_flags(p: argparse.ArgumentParser, unit: str) -> None:
    """The training budget both online examples take: wall time by default, or a count of ``unit``."""
    p.add_argument(
        "--minutes",
        type=positive(float),
        default=7.0,
        help="training wall-time budget (the closing table adds about a minute)",
    )
    p.add_argument(
        "--frames", type=positive(int), default=None, help=f"training budget in {unit} (overrides --minutes)"
    )


def report(path: Path, overrides: dict[str, Any], args: argparse.Namespace) -> None:
    """Print the paired benchmark of the saved policy beside ``args.compare`` on ``args.eval_scenarios`` scenarios."""
    start = time.perf_counter()
    table = evaluate_learned(
        path, scenarios=args.eval_scenarios, seed=args.eval_seed, overrides=overrides, policies=compared(args)
    )
    print(
        f"\npaired benchmark, {args.eval_scenarios} scenarios from seed {args.eval_seed} "
        f"({time.perf_counter() - start:.0f} s):"
    )
    print(table, flush=True)
