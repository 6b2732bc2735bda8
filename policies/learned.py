"""A learned team policy: an MLP's weights saved as plain arrays, run in numpy.

A trained policy is shipped as an ``.npz`` of arrays only, never a pickle, so
loading one cannot run code (``np.load(path, allow_pickle=False)``):

- ``W0, b0, W1, b1, ...``: the layers, ``W`` of shape ``(out, in)`` as in
  ``torch.nn.Linear``; the activation follows every layer but the last;
- ``meta``: a JSON string with ``activation`` (``"tanh"`` or ``"relu"``),
  ``obs_dim``, ``act_dim`` (3), ``env`` (the world overrides it was trained
  with), ``trained_by``, ``env_version`` and any free notes;
- optionally ``obs_offset`` and ``obs_scale`` ``(obs_dim,)``: the input is
  ``(obs - obs_offset) * obs_scale``, for a policy trained behind a
  normalising wrapper.

The action is the network's output (a Gaussian policy's mean: deterministic)
clipped to ``[-1, 1]``, one batched matmul per layer over the living agents,
so a benchmark needs no torch. :func:`layers_from_torch` and
:func:`export_sb3_ppo` turn trained torch modules into such a file.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import darrms_env
from darrms_env import ACTION_DIM, ControlBounds, DarrmsConfig, checks, from_physical
from policies.base import Actions, ComputeAccounting, Infos, Observations, brake, checked_reset, coop_agents

PREFIX = "learned:"
"""A policy name ``learned:PATH`` loads the weights file at ``PATH``."""
ACTIVATIONS = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}
Layers = list[tuple[np.ndarray, np.ndarray]]
_FORMAT = "an .npz of arrays W0, b0, W1, b1, ... and a JSON string 'meta', as written by policies.learned.save_mlp"


def learned_path(name: str) -> str | None:
    """The weights path a ``learned:PATH`` policy name holds, or ``None`` for any other name."""
    return name[len(PREFIX) :] if name.startswith(PREFIX) else None


@dataclass(frozen=True)
class MLP:
    """A loaded policy network: checked layers, its metadata, and the file's content hash."""

    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    activation: str
    meta: Mapping[str, Any]
    sha256: str = ""
    obs_offset: np.ndarray | None = field(default=None, repr=False)
    obs_scale: np.ndarray | None = field(default=None, repr=False)

    @property
    def obs_dim(self) -> int:
        return int(self.layers[0][0].shape[1])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """``(m, obs_dim)`` observations -> ``(m, 3)`` actions in [-1, 1]."""
        return np.clip(self.forward(obs)[-1], -1.0, 1.0)

    def forward(self, obs: np.ndarray) -> list[np.ndarray]:
        """Every layer's output for a batch, the last one the unclipped action mean."""
        x = np.asarray(obs, dtype=np.float64)
        if self.obs_offset is not None:
            x = x - self.obs_offset
        if self.obs_scale is not None:
            x = x * self.obs_scale
        act = ACTIVATIONS[self.activation]
        outputs = []
        for i, (w, b) in enumerate(self.layers):
            x = x @ w.T + b
            if i < len(self.layers) - 1:
                x = act(x)
            outputs.append(x)
        return outputs

    def check_fits(self, cfg: DarrmsConfig, where: str = "") -> None:
        """Refuse a world whose observation length differs from the one the network was trained on."""
        expected = darrms_env.obs_dim(cfg)
        if self.obs_dim != expected:
            checks.fail(
                f"{where}obs_dim",
                self.obs_dim,
                f"{expected}, this world's observation length (n_agents={cfg.n_agents}, k_slots={cfg.k_slots}); "
                f"the policy was trained with env overrides {dict(self.meta.get('env', {}))}",
            )


# --- the file -------------------------------------------------------------------------------------
def save_mlp(
    path: str | Path,
    layers: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    activation: str,
    meta: Mapping[str, Any],
    obs_offset: np.ndarray | None = None,
    obs_scale: np.ndarray | None = None,
) -> Path:
    """Write ``layers`` (``(W (out, in), b (out,))`` each) and ``meta`` as a weights-only ``.npz``.

    ``meta`` is completed with ``activation``, ``obs_dim`` and ``act_dim``
    from the layers; it must be JSON (``env``: the world overrides trained with).
    The file is checked by loading it back, so a bad one is refused when made.
    """
    checks.choice("activation", activation, ACTIVATIONS)
    arrays: dict[str, np.ndarray] = {}
    for i, (w, b) in enumerate(layers):
        arrays[f"W{i}"] = np.asarray(w, dtype=np.float32)
        arrays[f"b{i}"] = np.asarray(b, dtype=np.float32)
    if not layers:
        checks.fail("layers", list(layers), "at least one (W, b) pair")
    full = {"env": {}, "trained_by": "", "env_version": darrms_env.__version__, **dict(meta)}
    full.update(activation=activation, obs_dim=int(np.shape(layers[0][0])[1]), act_dim=int(np.shape(layers[-1][0])[0]))
    try:
        arrays["meta"] = np.array(json.dumps(full, sort_keys=True, allow_nan=False))
    except (TypeError, ValueError) as e:
        checks.fail("meta", dict(meta), f"a JSON-serialisable dict without NaN ({e})")
    for key, value in (("obs_offset", obs_offset), ("obs_scale", obs_scale)):
        if value is not None:
            arrays[key] = np.asarray(value, dtype=np.float32)
    path = Path(path)
    if path.suffix != ".npz":
        checks.fail("path", str(path), "a file name ending in .npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)
    load_mlp(path)
    return path


def load_mlp(path: str | Path) -> MLP:
    """Load and check a weights file: arrays only, layer shapes chained, finite, 3 actions."""
    path = Path(path)
    if not path.is_file():
        checks.fail("path", str(path), f"an existing file: {_FORMAT}")
    data = path.read_bytes()
    arrays = _read_arrays(path)
    meta = _read_meta(arrays.pop("meta", None), path)
    layers = _read_layers(arrays, path)
    extra = {k: arrays.pop(k) for k in ("obs_offset", "obs_scale") if k in arrays}
    if arrays:
        checks.known_names(f"array(s) in {path}", arrays, [])
    activation = checks.choice(f"{path}: meta['activation']", meta.get("activation"), ACTIVATIONS)
    obs_dim = int(layers[0][0].shape[1])
    if meta.get("obs_dim") != obs_dim:
        checks.fail(f"{path}: meta['obs_dim']", meta.get("obs_dim"), f"{obs_dim}, the input size of W0")
    if meta.get("act_dim") != ACTION_DIM or layers[-1][0].shape[0] != ACTION_DIM:
        checks.fail(
            f"{path}: act_dim", (meta.get("act_dim"), layers[-1][0].shape[0]), f"{ACTION_DIM} in meta and the last W"
        )
    if not isinstance(meta.get("env", {}), dict):
        checks.fail(f"{path}: meta['env']", meta.get("env"), "a dict of the world overrides trained with")
    for key, value in extra.items():
        extra[key] = checks.finite_array(f"{path}: {key}", value, (obs_dim,))
    return MLP(
        tuple(layers),
        activation,
        meta,
        hashlib.sha256(data).hexdigest(),
        extra.get("obs_offset"),
        extra.get("obs_scale"),
    )


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    try:
        loaded = np.load(path, allow_pickle=False)
        if isinstance(loaded, np.lib.npyio.NpzFile):
            with loaded as npz:
                return {k: npz[k] for k in npz.files}
    except ValueError as e:  # numpy's refusal of pickled data or object arrays, or an unreadable format
        checks.fail("path", str(path), f"{_FORMAT}; pickles and Python objects are never loaded ({e})")
    except (OSError, zipfile.BadZipFile, EOFError) as e:
        checks.fail("path", str(path), f"{_FORMAT} ({type(e).__name__}: {e})")
    checks.fail("path", str(path), f"{_FORMAT} (found a single .npy array)")  # no context manager: it raised bare


def _read_meta(raw: np.ndarray | None, path: Path) -> dict[str, Any]:
    if raw is None or raw.shape != () or raw.dtype.kind != "U":
        checks.fail(f"{path}: meta", None if raw is None else raw.dtype, "a JSON string array named 'meta'")
    try:
        meta = json.loads(str(raw))
    except json.JSONDecodeError as e:
        checks.fail(f"{path}: meta", str(raw), f"JSON ({e})")
    if not isinstance(meta, dict):
        checks.fail(f"{path}: meta", meta, "a JSON object")
    return meta


def _read_layers(arrays: dict[str, np.ndarray], path: Path) -> Layers:
    n = 0
    while f"W{n}" in arrays or f"b{n}" in arrays:
        n += 1
    if n == 0:
        checks.fail(f"{path}: layers", sorted(arrays), "at least W0 and b0")
    layers: Layers = []
    for i in range(n):
        if f"W{i}" not in arrays or f"b{i}" not in arrays:
            checks.fail(f"{path}: layer {i}", sorted(arrays), f"both W{i} and b{i}")
        fan_in = layers[-1][0].shape[0] if layers else None
        w = checks.finite_array(f"{path}: W{i}", arrays.pop(f"W{i}"), (None, fan_in))
        b = checks.finite_array(f"{path}: b{i}", arrays.pop(f"b{i}"), (w.shape[0],))
        if 0 in w.shape:
            checks.fail(f"{path}: W{i} shape", w.shape, "(out, in), both at least 1")
        layers.append((w, b))
    return layers


# --- from torch and SB3 ---------------------------------------------------------------------------
def layers_from_torch(module: Any, *, hidden: bool = False) -> tuple[Layers, str | None]:
    """``(layers, activation)`` of a torch ``Sequential`` (or module) of ``Linear`` and ``Tanh``/``ReLU``.

    Layers and activations alternate, one kind of activation throughout, in
    the order the submodules were registered (a ``Sequential``'s forward
    order). A whole network ends with a ``Linear``; with ``hidden=True`` the
    module is the hidden part of an actor (SB3's ``policy_net``) and ends with
    its activation instead. ``Identity``/``Flatten`` are skipped; an empty
    module gives ``([], None)``.
    """
    import torch.nn as nn

    kinds = {nn.Tanh: "tanh", nn.ReLU: "relu"}
    containers = (nn.Sequential, nn.ModuleList, nn.ModuleDict)
    leaves = [m for m in module.modules() if not list(m.children()) and not isinstance(m, containers)]
    layers: Layers = []
    activation: str | None = None
    pending = False  # a Linear waiting for its activation
    for m in leaves:
        if isinstance(m, (nn.Identity, nn.Flatten)):
            continue
        if isinstance(m, nn.Linear):
            if pending:
                checks.fail("module", type(m).__name__, "Linear layers separated by one Tanh or ReLU each")
            w = m.weight.detach().cpu().double().numpy()
            b = m.bias.detach().cpu().double().numpy() if m.bias is not None else np.zeros(w.shape[0])
            layers.append((w, b))
            pending = True
        elif type(m) in kinds:
            name = kinds[type(m)]
            if not pending or (activation is not None and name != activation):
                checks.fail("module", type(m).__name__, "one kind of activation (Tanh or ReLU), each after a Linear")
            activation, pending = name, False
        else:
            checks.fail("module", type(m).__name__, "only Linear, Tanh, ReLU, Identity and Flatten layers")
    if layers and pending == hidden:
        end = "its activation (hidden=True)" if hidden else "a Linear layer (the output)"
        checks.fail("module", type(module).__name__, f"a module that ends with {end}")
    return layers, activation


def export_sb3_ppo(
    model: Any,
    path: str | Path,
    env_overrides: Mapping[str, Any] | None = None,
    *,
    obs_offset: np.ndarray | None = None,
    obs_scale: np.ndarray | None = None,
    **notes: Any,
) -> Path:
    """Save an SB3 PPO model's deterministic actor (``mlp_extractor.policy_net``, then ``action_net``).

    The features extractor must be a plain flatten (the default for a flat
    ``Box`` observation); ``env_overrides`` are recorded as ``meta['env']``.
    A model trained behind a fixed observation scaling passes it as
    ``obs_offset``/``obs_scale`` (input ``(obs - offset) * scale``).
    """
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor

    policy = getattr(model, "policy", model)
    if not isinstance(policy, ActorCriticPolicy):
        checks.fail_type("model", type(policy).__name__, "an SB3 PPO model (an ActorCriticPolicy)")
    if not isinstance(policy.pi_features_extractor, FlattenExtractor) or policy.squash_output:
        checks.fail("model", type(policy.pi_features_extractor).__name__, "a FlattenExtractor and no squashed output")
    hidden, activation = layers_from_torch(policy.mlp_extractor.policy_net, hidden=True)
    head, head_act = layers_from_torch(policy.action_net)
    if len(head) != 1 or head_act is not None:
        checks.fail("model.policy.action_net", policy.action_net, "one Linear layer")
    import stable_baselines3

    meta = {
        "env": dict(env_overrides or {}),
        "trained_by": f"stable-baselines3 {stable_baselines3.__version__} {type(model).__name__}",
        **notes,
    }
    return save_mlp(
        path, hidden + head, activation=activation or "tanh", meta=meta, obs_offset=obs_offset, obs_scale=obs_scale
    )


# --- the team policy ----------------------------------------------------------------------------
class LearnedPolicy:
    """Every cooperative agent acts by one shared network, from its own observation only.

    Bytes counted: the attended observation entries (``perception_bytes``, as
    every policy) and the network's layer outputs (``planner_bytes``). An
    agent whose observation is not finite brakes with its widest radius.
    """

    def __init__(self, mlp: MLP, name: str = "learned") -> None:
        self.mlp, self.name = mlp, name
        self.accounting = ComputeAccounting()
        self._cfg: DarrmsConfig | None = None

    @classmethod
    def from_file(cls, path: str | Path, name: str | None = None) -> LearnedPolicy:
        return cls(load_mlp(path), name or f"{PREFIX}{path}")

    def reset(self, env_config: DarrmsConfig, seed: int | None = None) -> None:
        env_config = checked_reset(env_config, seed)  # deterministic
        self.mlp.check_fits(env_config, f"{self.name}: ")
        self._cfg = env_config
        self._bounds = ControlBounds.from_config(env_config)
        self.accounting = ComputeAccounting()

    def act(self, observations: Observations, infos: Infos) -> Actions:
        if self._cfg is None:
            raise RuntimeError(f"{type(self).__name__}.act() called before reset(env_config)")
        agents = coop_agents(observations, infos, self._cfg)
        if not agents:
            return {}
        obs = np.stack([np.asarray(observations[a], dtype=np.float64).reshape(-1) for a in agents])
        if obs.shape[1] != self.mlp.obs_dim:
            checks.fail(f"{self.name}: observation length", obs.shape[1], f"{self.mlp.obs_dim}, the network's input")
        sound = np.isfinite(obs).all(axis=1)
        outputs = self.mlp.forward(np.where(sound[:, None], obs, 0.0))
        actions = np.clip(outputs[-1], -1.0, 1.0).astype(np.float32)
        if not sound.all():
            cfg = self._cfg
            actions[~sound] = from_physical(*brake(self._bounds), cfg.r_max, cfg)
            self.accounting.input_faults += int((~sound).sum())
        self.accounting.agent_steps += len(agents)
        self.accounting.perception_bytes += sum(infos[a]["perception_bytes"] for a in agents)
        self.accounting.planner_bytes += sum(o.nbytes for o in outputs)
        return dict(zip(agents, actions, strict=True))


__all__ = [
    "MLP",
    "PREFIX",
    "LearnedPolicy",
    "export_sb3_ppo",
    "layers_from_torch",
    "learned_path",
    "load_mlp",
    "save_mlp",
]
