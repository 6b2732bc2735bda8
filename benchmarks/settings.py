"""``--set SECTION.KEY=VALUE``: any parameter of any parameter set, typed by its declaration.

Sections are ``world`` (:class:`darrms_env.DarrmsConfig`; also the default,
so ``--set dt=0.05`` is ``--set world.dt=0.05``) and the policies' sets of
:data:`policies.registry.PARAM_SETS` (``policy``, ``planner``, ``radius``).
A value is read as its field's declared kind (``metadata["kind"]``: real,
int, choice, flag; ``none``/``null`` for an optional one), or, for a field
declared without metadata, as the type of its default. Nothing is checked
here beyond the section: a value that does not read as its kind is passed on
as text, and :func:`benchmarks.tasks.make_tasks` refuses it, or an unknown
name, with the parameter set's own message.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable
from typing import Any

from darrms_env import DarrmsConfig
from darrms_env.checks import fail, known_names
from policies.registry import PARAM_SETS

WORLD = "world"
SECTIONS: dict[str, type] = {WORLD: DarrmsConfig, **PARAM_SETS}
Setting = tuple[str, str, Any]


def parse_setting(text: str) -> Setting:
    """``"planner.kappa=2"`` -> ``("planner", "kappa", 2.0)``; a bare name is a world parameter."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        fail("--set", text, "KEY=VALUE or SECTION.KEY=VALUE, e.g. max_steps=600 or planner.kappa=2")
    section, dot, name = key.rpartition(".")
    section = section if dot else WORLD
    known_names("parameter section(s)", [section], SECTIONS)
    return section, name, parse_value(SECTIONS[section], name, raw)


def parse_value(cls: type, name: str, raw: str) -> Any:
    """``raw`` read as field ``name`` of ``cls`` declares it; unknown names keep the text."""
    f = next((f for f in dataclasses.fields(cls) if f.name == name), None)
    if f is None:
        return raw
    kind, optional = _declared(f)
    if optional and raw.strip().lower() in ("none", "null"):
        return None
    if kind == "nested":
        fail(f"{name}", raw, f"a parameter of its own section, e.g. --set {name}.NAME=VALUE")
    reader = _READERS.get(kind)
    if reader is None:
        return raw
    try:
        return reader(raw.strip())
    except ValueError:
        return raw  # the parameter set refuses it with its own message


def _declared(f: dataclasses.Field) -> tuple[str, bool]:
    """A field's kind and optionality: declared (``param``), or guessed from its default."""
    if "kind" in f.metadata:
        return f.metadata["kind"], bool(f.metadata.get("optional"))
    default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
    if default is None:
        return "json", True
    if dataclasses.is_dataclass(default):
        return "nested", False
    kinds = {bool: "flag", int: "int", float: "real", str: "choice"}
    return kinds.get(type(default), "json"), False


def _flag(text: str) -> bool:
    words = {"true": True, "false": False}
    if text.lower() not in words:
        raise ValueError(text)
    return words[text.lower()]


_READERS: dict[str, Any] = {"real": float, "int": int, "choice": str, "flag": _flag, "json": json.loads}


def group(settings: Iterable[Setting]) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The world's overrides, and the policies' by section. A name set twice to two values is refused: the
    last one won, silently, though which would is nothing a user should have to know."""
    world: dict[str, Any] = {}
    policy: dict[str, dict[str, Any]] = {}
    for section, name, value in settings:
        into = world if section == WORLD else policy.setdefault(section, {})
        if name in into and into[name] != value:
            shown = name if section == WORLD else f"{section}.{name}"
            fail(f"--set {shown}", [into[name], value], "one value (it was set twice)")
        into[name] = value
    return world, policy


__all__ = ["SECTIONS", "WORLD", "group", "parse_setting", "parse_value"]
