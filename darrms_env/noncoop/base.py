"""The protocol of a non-cooperative behaviour.

Non-cooperative agents are part of the world, not of any team policy. A
behaviour is a class: the env builds one per episode, at reset, from the
config and the non-cooperative agents' own seeded stream, then asks it for
controls each step. ``scripted = False`` marks a behaviour whose agents take
actions instead (from a learner), so the env gives them action spaces and
never builds the class.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np

if TYPE_CHECKING:
    from darrms_env.config import DarrmsConfig


class NoncoopBehavior(Protocol):
    """One episode of a behaviour; constructed as ``Behavior(cfg, rng)``."""

    scripted: ClassVar[bool]

    def __init__(self, cfg: DarrmsConfig, rng: np.random.Generator) -> None: ...

    def controls(
        self, which: np.ndarray, states: np.ndarray, goals: np.ndarray, step: int, coop_states: np.ndarray
    ) -> np.ndarray:
        """Controls ``(len(which), 2)`` ``(a, omega)`` for the living agents ``which`` (0-based among
        the non-cooperative ones), whose states ``(m, 4)`` and goals ``(m, 2)`` are given; ``step``
        counts steps since reset. ``coop_states`` ``(k, 4)`` are the living cooperative agents' states,
        for behaviours that react to the team (a pursuer); the world is theirs to see."""
        ...
