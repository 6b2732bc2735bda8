"""numba, when it is there: the switch, the compiler of single-source functions, and their math namespace.

The dynamics are written once against a math namespace (numpy's for the
simulator, CasADi's for the planner: :mod:`~darrms_env.dynamics`).
:func:`jit` compiles those very functions with :class:`CompiledMath` as the
namespace, so a compiled kernel never restates them. The goal-seeking law
(:mod:`~darrms_env.control`) is not compiled: numpy's SIMD ``arctan2``
rounds unlike libm's, which would move every scripted trajectory's last
bits. ``DARRMS_ENV_NUMBA=0`` (exactly ``0``) turns numba off. This module
imports nothing of the package, so any module can use it.
"""

from __future__ import annotations

import hashlib
import os
import types
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

numba: Any = None
if os.environ.get("DARRMS_ENV_NUMBA", "1") != "0":  # off: numba is not even imported
    try:
        import numba
        from numba.experimental import jitclass
    except ImportError as exc:  # pragma: no cover - numba is a dependency; the numpy kernels are the fallback
        import warnings

        warnings.warn(f"darrms_env runs its numpy kernels: numba does not import ({exc})", stacklevel=2)
        numba = None

ENABLED = numba is not None
"""Whether the world steps with compiled kernels; ``DARRMS_ENV_NUMBA=0`` selects the numpy reference."""


def description() -> str:
    """Which kernels the world runs: ``numba X.Y`` (compiled) or ``numpy``."""
    return f"numba {numba.__version__}" if ENABLED else "numpy"


def jit(fn: Callable[..., Any], **globals_: Any) -> Any:
    """``fn`` compiled, with some of its globals replaced by compiled callees.

    Not cached on its own: it is compiled into the cached kernels that call it,
    whose signatures then never hold :class:`CompiledMath` (a cache index that
    pickles a jitclass breaks once the class moves). numba checks a cached
    kernel against its own file's text only, so that file must carry a digest
    of the sources it compiles in (:func:`sources_digest`, see
    :data:`darrms_env.kernels.SOURCES_DIGEST`).
    """
    source = types.FunctionType(fn.__code__, {**fn.__globals__, **globals_}, fn.__name__, fn.__defaults__)
    return numba.njit(source)


def kernel(fn: Callable[..., Any], cache: bool = True) -> Any:
    """``fn`` compiled, cached on disk if ``cache`` and numba finds a writable cache (beside the source or the user's).

    Without one (a read-only install and home) it compiles in each process instead of failing the import.
    """
    if cache:
        try:
            return numba.njit(cache=True)(fn)
        except RuntimeError:  # numba: "cannot cache function ...: no locator available"
            pass
    return numba.njit(fn)


def sources_digest(modules: Iterable[types.ModuleType]) -> str:
    """A digest of ``modules``' source text (line endings normalised): what a cached kernel compiled in."""
    text = b"".join(Path(m.__file__).read_bytes().replace(b"\r\n", b"\n") for m in modules)
    return hashlib.sha256(text).hexdigest()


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
