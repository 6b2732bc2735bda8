"""numba, when it is there: the switch, the compiler of single-source functions, and their math namespace.

The world's rules are written once against a math namespace (numpy's, or
CasADi's for the planner: :mod:`~darrms_env.dynamics`,
:mod:`~darrms_env.control`). :func:`jit` compiles those very functions with
:class:`CompiledMath` as the namespace, so a compiled kernel never restates
a rule. This module imports nothing of the package, so any module can use it.
"""

from __future__ import annotations

import os
import types
from collections.abc import Callable
from typing import Any

import numpy as np

numba: Any = None
if os.environ.get("DARRMS_ENV_NUMBA", "1") != "0":  # off: numba is not even imported
    try:
        import numba
        from numba.experimental import jitclass
    except ImportError:  # pragma: no cover - numba is a dependency; the numpy kernels are the fallback
        numba = None

ENABLED = numba is not None
"""Whether the world steps with compiled kernels; ``DARRMS_ENV_NUMBA=0`` selects the numpy reference."""


def jit(fn: Callable[..., Any], **globals_: Any) -> Any:
    """``fn`` compiled, with some of its globals replaced by compiled callees.

    Not cached on its own: it is compiled into the cached kernels that call it,
    whose signatures then never hold :class:`CompiledMath` (a cache index that
    pickles a jitclass breaks once the class moves).
    """
    source = types.FunctionType(fn.__code__, {**fn.__globals__, **globals_}, fn.__name__, fn.__defaults__)
    return numba.njit(source)


def kernel(fn: Callable[..., Any]) -> Any:
    """``fn`` compiled, cached on disk when numba finds a writable cache (beside the source or the user's).

    Without one (a read-only install and home) it compiles in each process instead of failing the import.
    """
    try:
        return numba.njit(cache=True)(fn)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return numba.njit(fn)


if ENABLED:

    @jitclass([])
    class CompiledMath:
        """numpy's math, compiled: the namespace :func:`jit` gives the dynamics (:data:`~darrms_env.dynamics.NUMPY_MATH`)."""

        def __init__(self) -> None:
            pass

        def cos(self, x):
            return np.cos(x)

        def sin(self, x):
            return np.sin(x)

        def fmin(self, a, b):
            return np.minimum(a, b)

        def fmax(self, a, b):
            return np.maximum(a, b)

        def vstack(self, xs):
            return np.vstack(xs)
