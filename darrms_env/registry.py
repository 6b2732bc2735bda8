"""A named registry, the one mechanism behind every extension point of the world.

Scenarios and non-cooperative behaviours each keep one :class:`Registry`; the
config's choice lists, the CLI and the error messages read its names, so a
registered addition is valid everywhere at once. Lookups happen when an env
is built or reset, never per step.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Generic, TypeVar

from darrms_env.checks import choice, fail, fail_type

T = TypeVar("T")


class Registry(Generic[T]):
    """Names to objects, in registration order (the order the docs and choice lists show)."""

    def __init__(self, field: str, kind: str, required: Iterable[str]) -> None:
        self.field = field  # the config field whose value names an entry, used in messages
        self.kind = kind  # what an entry is, for messages
        self.required = tuple(required)  # attributes every entry must have
        self._entries: dict[str, T] = {}

    def register(self, name: str, entry: T, *, replace: bool = False) -> T:
        """Add ``entry`` under ``name``; an existing name needs ``replace=True``."""
        if not isinstance(name, str) or not name.isidentifier():
            fail(f"{self.field} name", name, "a non-empty identifier such as 'my_layout'")
        if name in self._entries and not replace:
            fail(f"{self.field} name", name, f"a name not yet registered (or replace=True); taken: {self.names()}")
        missing = [a for a in self.required if not hasattr(entry, a)]
        if missing:
            fail_type(name, entry, f"a {self.kind} with {list(self.required)} (missing {missing})")
        self._entries[name] = entry
        return entry

    def unregister(self, name: str) -> T:
        """Remove and return the entry ``name``."""
        return self._entries.pop(choice(f"{self.field} name", name, self._entries))

    def get(self, name: str) -> T:
        """The entry ``name``; an unknown name fails listing every registered one."""
        entry = self._entries.get(name) if isinstance(name, str) else None
        if entry is None:
            choice(self.field, name, self._entries)
        return entry  # type: ignore[return-value]

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def items(self) -> tuple[tuple[str, T], ...]:
        return tuple(self._entries.items())
