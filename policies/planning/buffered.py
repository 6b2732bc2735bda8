"""CasADi functions evaluated straight on numpy arrays (a ``FunctionBuffer``), with no DM in between.

CasADi's Python call converts every argument to a DM and every result back
element by element. For the planner's seed function (one 690-float parameter
vector in, 284 x 11 guesses out) that took 0.24 of its 0.40 ms; for a solve it
is the guess, the parameters, four bound vectors and the solution. A buffer
binds numpy arrays to the compiled function's inputs and outputs instead: the
same code runs on the same numbers, so the results are bit for bit those of
the ordinary call.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


class Buffered:
    """``fn`` called with numpy arrays by input name, returning copies of the named ``outputs``' nonzeros.

    Inputs left out take the function's defaults (an NLP solver's ``lbx`` is
    ``-inf``), as in an ordinary call. Not re-entrant: one evaluation at a time.
    A CasADi without buffers that report their stats gets the ordinary call.
    """

    def __init__(self, fn: Any, outputs: Sequence[str]) -> None:
        self.fn = fn
        self._buffer: Any = None
        if hasattr(fn, "buffer") and hasattr(getattr(_casadi(), "FunctionBuffer", None), "stats"):
            self._buffer, self._evaluate = fn.buffer()
        self._inputs = [(name, fn.nnz_in(i)) for i, name in enumerate(fn.name_in())]
        self._defaults = {name: np.full(n, fn.default_in(i)) for i, (name, n) in enumerate(self._inputs)}
        self._outputs = {name: np.empty(fn.nnz_out(name)) for name in outputs}
        for name, out in self._outputs.items() if self._buffer is not None else ():
            self._buffer.set_res(fn.index_out(name), memoryview(out))

    def __call__(self, **args: np.ndarray) -> dict[str, np.ndarray]:
        if self._buffer is None:
            res = self.fn(**args)
            return {name: np.asarray(res[name], dtype=float).ravel(order="F") for name in self._outputs}
        held = []  # the bound arrays stay alive until the evaluation is done
        for i, (name, n) in enumerate(self._inputs):
            value = args.pop(name, None)
            arr = self._defaults[name] if value is None else np.ascontiguousarray(value, dtype=float).ravel(order="F")
            if arr.size != n:
                raise ValueError(f"{self.fn.name()} input {name!r} has {arr.size} values; it takes {n}")
            held.append(arr)
            self._buffer.set_arg(i, memoryview(arr))
        if args:
            raise TypeError(f"{self.fn.name()} has no inputs {sorted(args)}; it takes {[n for n, _ in self._inputs]}")
        self._evaluate()
        if self._buffer.ret() != 0:
            raise RuntimeError(f"{self.fn.name()} failed to evaluate (return code {self._buffer.ret()})")
        del held
        return {name: out.copy() for name, out in self._outputs.items()}

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickled (and deep-copied) as the function and output names; the buffer is made again on loading."""
        return (Buffered, (self.fn, tuple(self._outputs)))

    def stats(self) -> dict[str, Any]:
        """The statistics of the last evaluation (a solver's status and iterations)."""
        return self.fn.stats() if self._buffer is None else self._buffer.stats()


def _casadi() -> Any:
    """CasADi, imported on first use as everywhere in the planner."""
    import casadi

    return casadi
