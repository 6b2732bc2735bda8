"""What one benchmark episode is: its task, its seed, its policy and the identity of a run.

An :class:`EpisodeTask` names one episode: a scenario index, its seed, a policy,
the world's overrides and the policy's. :func:`make_tasks` builds and checks a
whole paired run before any episode starts.

Seeds. The episode seed of scenario ``i`` under base seed ``b`` is
``SeedSequence(b, spawn_key=(i,)).generate_state(1, uint64)[0] >> 11``, which
is the first word of ``SeedSequence(b).spawn(i + 1)[i]`` cut to 53 bits (exact
in any JSON reader). It depends on ``b`` and ``i`` only, never on the policy,
so every policy meets the same scenario: the benchmark is paired. The env is
reset with that seed and the policy gets the same seed.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import darrms_env
import policies
from benchmarks import records as rec_io
from benchmarks.layouts import check_layouts, layouts_sha256
from darrms_env import DarrmsConfig, compiled, make_config
from darrms_env.checks import fail, integer, short
from policies.base import ComputeAccounting, TeamPolicy
from policies.learned import learned_path, load_mlp
from policies.registry import POLICIES, check_in_world, make_policy, non_default

SCHEMA_VERSION = 3
"""2: ``noncoop_collisions`` and the team-decision CPU fields; ``collisions`` counts the team's only.
3: ``mean_return`` and the radius split by encounter (``radius_near_closing_m``, ``near_closing_steps``,
``radius_alone_m``, ``alone_steps``)."""
MAX_SCENARIOS = 100_000
"""More scenarios than a run can play in a day on one machine; the paper ran 500."""

PolicyOverrides = Mapping[str, Mapping[str, Any]]
"""Policy parameter overrides by section, e.g. ``{"planner": {"kappa": 2.0}}`` (see ``policies.registry``)."""


def planner_version() -> str:
    return str(getattr(policies, "__version__", "unknown"))


def env_version() -> str:
    """``darrms_env``'s release plus its source fingerprint: part of a run's identity, so ``--resume``
    refuses to add records from changed simulator code."""
    return darrms_env.__version__


def derive_seed(base_seed: int, scenario_index: int) -> int:
    """The episode seed of one scenario: a function of the base seed and index only (53 bits)."""
    integer("scenario_index", scenario_index, 0)
    ss = np.random.SeedSequence(int(base_seed), spawn_key=(int(scenario_index),))
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(11))


# --- policies by name ------------------------------------------------------------------------
def load_policy(name: str, sections: PolicyOverrides | None = None) -> TeamPolicy:
    """A fresh policy: a registry name, ``learned:PATH`` (a weights file), or ``"package.module:factory"``.

    ``sections`` reach registry policies; a ``module:factory`` is called without arguments.
    """
    if ":" in name and learned_path(name) is None:
        factory, problem = _user_factory(name)
        if problem:
            raise ValueError(problem)
        return factory()
    return make_policy(name, sections)


def _user_factory(name: str) -> tuple[Any, str | None]:
    """The callable a ``module:factory`` names, or why it cannot be had (the module's own error included)."""
    module, _, attr = name.partition(":")
    if not module.strip() or not attr.strip():
        return None, f"policy {name!r}: expected package.module:factory, both parts non-empty"
    try:
        mod = _import(module)
    except Exception as e:  # noqa: BLE001 - a user module may raise anything on import, a SyntaxError included
        return None, f"policy {name!r}: cannot import module {module!r} ({type(e).__name__}: {e})"
    factory = getattr(mod, attr, None)
    if not callable(factory):
        return None, f"policy {name!r}: module {module!r} has no callable {attr!r}"
    return factory, None


def _factory_problem(name: str, factory: Any) -> str | None:
    """Why what a user factory builds cannot drive the benchmark: asked before any episode runs, so a
    broken factory does not end a run after the baseline's episodes were spent."""
    try:
        policy = factory()
    except Exception as e:  # noqa: BLE001 - a user factory may raise anything
        return f"policy {name!r}: its factory raised {type(e).__name__}: {e}"
    if not isinstance(policy, TeamPolicy) or not isinstance(getattr(policy, "accounting", None), ComputeAccounting):
        return (
            f"policy {name!r}: its factory returned {short(policy)}; allowed: a TeamPolicy (policies.base): "
            "a `name`, an `accounting` ComputeAccounting, and reset(env_config, seed) and act(observations, infos)"
        )
    return None


_EARLY_IMPORT_ERRORS: dict[str, Exception] = {}
"""What :func:`import_early` met, raised again by the same command's policy check."""


def import_early(names: Sequence[str]) -> None:
    """Import the modules of the ``module:factory`` names now (the CLI, before it builds its parser, so the
    scenarios and behaviours they register are choices). A failure is kept for the policy check to
    report: importing a half-run module twice (one that registered a scenario, then failed) would report
    the duplicate registration instead of the real error."""
    _EARLY_IMPORT_ERRORS.clear()
    for name in names:
        try:
            user_module(name)
        except Exception as e:  # noqa: BLE001 - a user module may raise anything on import
            _EARLY_IMPORT_ERRORS[name.partition(":")[0].strip()] = e


def _import(module: str) -> Any:
    if module in _EARLY_IMPORT_ERRORS:
        raise _EARLY_IMPORT_ERRORS[module]
    return importlib.import_module(module)


def user_module(name: str) -> Any | None:
    """The module a ``module:factory`` policy name names, imported (``None`` for other names)."""
    module = name.partition(":")[0].strip()
    if ":" not in name or learned_path(name) is not None or not module:
        return None
    return _import(module)


def user_code_sha256(name: str) -> str | None:
    """The sha256 of the source file of the module a ``module:factory`` policy names (that file only, not
    what it imports; ``None`` for other names, or a file that cannot be read), so ``--resume`` refuses to
    mix episodes of an edited policy with the old one's."""
    path = getattr(user_module(name), "__file__", None)
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None
    except OSError:  # a module from a zip archive, say
        return None


def policy_problem(name: str) -> str | None:
    """Why ``name`` cannot be used as a policy, or ``None`` if it can."""
    path = learned_path(name)
    if path is not None:
        try:
            load_mlp(path)
        except ValueError as e:
            return f"policy {name!r}: {e}"
        return None
    if ":" in name:
        factory, problem = _user_factory(name)
        return problem or _factory_problem(name, factory)
    if name not in POLICIES:
        return f"'policy' = {name!r} is not allowed; allowed: one of the known policies {sorted(POLICIES)}, learned:PATH or module:factory"
    return None


# --- tasks ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeTask:
    """One (scenario, policy) episode. ``env_overrides`` are DarrmsConfig fields,
    ``policy_overrides`` parameter sets by section (``{"planner": {"kappa": 2.0}}``)."""

    scenario_index: int
    seed: int
    policy: str
    env_overrides: dict[str, Any] = field(default_factory=dict, hash=False)
    policy_overrides: dict[str, dict[str, Any]] = field(default_factory=dict, hash=False)
    record_trace: bool = False
    layout: Mapping[str, np.ndarray] | None = field(default=None, hash=False, compare=False, repr=False)
    """A user layout (``--layouts``): the env is reset with ``options=layout`` instead of the scenario's."""
    layouts_sha256: str | None = None
    """The hash of the whole layouts file the layout came from: part of the run's identity."""
    weights_sha256: str | None = None
    """A ``learned:PATH`` policy's weights file hash: part of the run's identity, so a changed file is
    another run, and checked again when the episode loads the file."""
    user_modules: tuple[str, ...] = field(default=(), compare=False)
    """The modules the run's ``module:factory`` policies name, imported before every episode's env is
    built (by every policy's task), so a worker knows the scenarios and behaviours they register."""

    def import_user_modules(self) -> None:
        for module in self.user_modules:
            _import(module)

    @property
    def config(self) -> DarrmsConfig:
        self.import_user_modules()  # the world may name a scenario or behaviour they register
        return make_config(**self.env_overrides)

    @property
    def settings(self) -> dict[str, Any]:
        """Everything that shapes the episode besides seed and policy name: the world's parameters,
        and ``policy_overrides`` when there are any (so a default run keeps its config hash)."""
        settings = self.config.to_dict()
        if self.policy_overrides:
            settings["policy_overrides"] = self.policy_overrides
        if self.layouts_sha256 is not None:
            settings["layouts_sha256"] = self.layouts_sha256
        if self.weights_sha256 is not None:
            settings["weights_sha256"] = self.weights_sha256
        return settings

    @property
    def reset_options(self) -> dict[str, Any] | None:
        return dict(self.layout) if self.layout is not None else None

    @property
    def config_hash(self) -> str:
        return rec_io.config_hash(self.settings)

    @property
    def key(self) -> tuple[str, int, int, str]:
        return (self.policy, self.scenario_index, self.seed, self.config_hash)

    def describe(self) -> str:
        return f"policy={self.policy!r}, scenario_index={self.scenario_index}, seed={self.seed}"


def make_tasks(
    policy_names: Sequence[str],
    n_scenarios: int,
    base_seed: int = 0,
    env_overrides: Mapping[str, Any] | None = None,
    record_trace: bool = False,
    policy_overrides: PolicyOverrides | None = None,
    layouts: Sequence[Mapping[str, Any]] | None = None,
) -> list[EpisodeTask]:
    """Every policy on every scenario, interleaved by scenario so a partial run is already paired.

    ``layouts`` (see :mod:`benchmarks.layouts`) replace the scenario
    generator: scenario ``i`` plays entry ``i``, so ``n_scenarios`` must be
    their number. Everything is checked here (policies, world and policy
    parameters, layouts, and that the world can lay out scenario 0), so a
    bad option fails before any episode runs.
    """
    overrides = dict(env_overrides or {})
    sections = {s: dict(v) for s, v in (policy_overrides or {}).items() if v}
    if layouts is None:
        overrides = grown_horizon(overrides)
    cfg = make_config(**overrides)
    _check_run(cfg, policy_names, n_scenarios)
    sections = non_default(sections)  # unknown sections, names or values raise here; a default set by hand is dropped
    for name in policy_names:
        if name in POLICIES:
            check_in_world(name, sections, cfg)  # and values this world refuses (a radius beyond r_max)
    entries: list[Any] = [None] * n_scenarios
    digest = None
    if layouts is not None:
        entries = check_layouts(layouts, cfg)
        if len(entries) != n_scenarios:
            fail("n_scenarios", n_scenarios, f"the number of layouts given ({len(entries)}), one scenario per entry")
        digest = layouts_sha256(entries)
    else:
        _check_layout(overrides, derive_seed(base_seed, 0))
    mods = tuple(m.__name__ for m in map(user_module, policy_names) if m is not None)
    weights = _weights_hashes(policy_names, cfg)
    return [
        EpisodeTask(
            i, derive_seed(base_seed, i), p, overrides, sections, record_trace, entries[i], digest, weights.get(p), mods
        )
        for i in range(n_scenarios)
        for p in policy_names
    ]


def grown_horizon(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The world's overrides with ``max_steps`` grown as the layout grows (``layout_scale``), unless it is given.

    A team above ``density_reference_agents`` gets a layout ``layout_scale``
    times wider, so the paper's density of starts holds; its distances grow
    by that factor too, and so must the time to cover them. With the paper's
    1200 steps, a 32+4 ``symmetric`` crossing's corner agents had 1273 m to
    fly at 12 m/s (106 s of the 120), and neither policy brought the team
    home. The env itself keeps ``max_steps`` as given (PettingZoo's
    ``max_cycles``); only the benchmark's default grows.
    """
    out = dict(overrides)
    if "max_steps" in out or "max_cycles" in out:
        return out
    cfg = make_config(**out)
    if cfg.layout_scale > 1.0:
        out["max_steps"] = math.ceil(cfg.max_steps * cfg.layout_scale)
    return out


def _weights_hashes(policy_names: Sequence[str], cfg: DarrmsConfig) -> dict[str, str]:
    """Each ``learned:PATH`` policy's file hash, once its network is checked to fit this world."""
    hashes = {}
    for name in policy_names:
        path = learned_path(name)
        if path is not None:
            mlp = load_mlp(path)
            mlp.check_fits(cfg, f"policy {name!r}: ")
            hashes[name] = mlp.sha256
    return hashes


def check_weights(task: EpisodeTask, policy: TeamPolicy) -> None:
    """Refuse to play a ``learned:PATH`` task whose weights file changed since the run was planned."""
    found = getattr(getattr(policy, "mlp", None), "sha256", None)
    if task.weights_sha256 is not None and found != task.weights_sha256:
        fail(
            f"{task.policy}: weights_sha256",
            found,
            f"{task.weights_sha256}, the file's hash when the run started (the file changed; start a new run)",
        )


def _check_run(cfg: DarrmsConfig, policy_names: Sequence[str], n_scenarios: int) -> None:
    scripted = darrms_env.noncoop_behavior_names(scripted_only=True)
    if cfg.noncoop_behavior not in scripted:
        fail(
            "noncoop_behavior",
            cfg.noncoop_behavior,
            f"one of {list(scripted)} (team policies drive only the cooperative agents; the others need a script)",
        )
    integer("n_coop", cfg.n_coop, 1)
    integer("n_scenarios", n_scenarios, 1, MAX_SCENARIOS)
    if not policy_names or len(set(policy_names)) != len(policy_names):
        fail("policies", list(policy_names), "at least one policy, none named twice")
    for name in policy_names:
        problem = policy_problem(name)
        if problem:
            raise ValueError(problem)


def _check_layout(overrides: Mapping[str, Any], seed: int) -> None:
    """Lay out scenario 0, so an infeasible world (``scenario_radius=1``) fails here with the layout's message."""
    env = darrms_env.parallel_env(**overrides)
    try:
        env.reset(seed=seed)
    finally:
        env.close()


def run_identity(tasks: Sequence[EpisodeTask]) -> dict[str, Any]:
    """What must match for ``--resume`` to add to a run: versions, the task set, the configs."""
    keys = sorted(t.key for t in tasks)
    configs = {t.config_hash: t.settings for t in tasks}
    names = list(dict.fromkeys(t.policy for t in tasks))
    user_code = {n: h for n, h in ((n, user_code_sha256(n)) for n in names) if h is not None}
    return {
        **({"user_code_sha256": user_code} if user_code else {}),
        "schema_version": SCHEMA_VERSION,
        "planner_version": planner_version(),
        "env_version": env_version(),
        "kernels": compiled.description(),  # numba's or numpy's: the same numbers here, not necessarily elsewhere
        "n_tasks": len(tasks),
        "policies": names,
        "tasks_sha256": hashlib.sha256(json.dumps(keys).encode()).hexdigest(),
        "configs": configs,
    }


__all__ = [
    "MAX_SCENARIOS",
    "SCHEMA_VERSION",
    "EpisodeTask",
    "PolicyOverrides",
    "derive_seed",
    "env_version",
    "check_weights",
    "load_policy",
    "grown_horizon",
    "make_tasks",
    "planner_version",
    "policy_problem",
    "run_identity",
]
