"""The NLP solver backends: their options, which warm starts they take, and how they report status.

Backends (benchmarks/planner_latency.py): fatrop is the default, the fastest
(about 1-2 ms for a warm solve) and, with IPOPT, the most robust (no fallback
in 430 search-tree solves, where sqpmethod fell back 8 times). fatrop's
``structure_detection="auto"`` needs the decision vector in stage order, each
stage's gap row ``x_{k+1} - F(x_k, u_k)`` (that sign; the other one only
fails at solve time) before its path rows, and an ``equality`` flag per row;
slacks ride along as stage controls. It ignores dual warm starts.

Adding a backend is one entry in :data:`OPTIONS` (and in
:data:`DUAL_WARM_START` if it starts from given multipliers).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

COMMON = {"print_time": False, "calc_lam_p": False}  # lam_p costs an extra gradient per solve


def _ipopt(max_iter: int, tol: float) -> dict[str, Any]:
    """IPOPT in warm-start mode with a small initial barrier.

    The guess is always a good rollout or a shifted plan; this cuts warm
    solves from about 11 to 6 iterations.
    """
    return {
        **COMMON,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": max_iter,
        "ipopt.tol": tol,
        "ipopt.warm_start_init_point": "yes",
        "ipopt.mu_init": 1e-3,
        "ipopt.warm_start_bound_push": 1e-4,
        "ipopt.warm_start_mult_bound_push": 1e-4,
        "ipopt.warm_start_slack_bound_push": 1e-4,
    }


def _fatrop(max_iter: int, tol: float) -> dict[str, Any]:
    return {
        **COMMON,
        "structure_detection": "auto",
        "expand": True,
        "fatrop.print_level": 0,
        "fatrop.max_iter": max_iter,
        "fatrop.tol": tol,
    }


def _sqpmethod(max_iter: int, tol: float) -> dict[str, Any]:
    """sqpmethod with qrqp and a convexified Hessian.

    The safety rows make the Lagrangian indefinite; ``eigen-clip`` was robust
    where ``regularize`` stalled, and qrqp's active set is warm-started from
    the shifted multipliers.
    """
    return {
        **COMMON,
        "print_header": False,
        "print_iteration": False,
        "print_status": False,
        "qpsol": "qrqp",
        "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False},
        "convexify_strategy": "eigen-clip",
        "max_iter": max_iter,
        "tol_pr": tol,
        "tol_du": tol,
        "error_on_fail": False,
    }


OPTIONS: dict[str, Callable[[int, float], dict[str, Any]]] = {
    "ipopt": _ipopt,
    "fatrop": _fatrop,
    "sqpmethod": _sqpmethod,
}
"""Silent options per backend, tuned on random crossing cases (benchmarks/planner_latency.py)."""
BACKENDS = tuple(OPTIONS)
DUAL_WARM_START = frozenset({"ipopt", "sqpmethod"})
"""Backends that start from given multipliers; fatrop ignores them, so they are neither kept nor sent."""


def backend_names() -> tuple[str, ...]:
    return BACKENDS


def solver_options(backend: str, max_iter: int, tol: float, equality: list[bool]) -> dict[str, Any]:
    """The options of one solver; ``equality`` flags each constraint row (fatrop needs them). Compiling it
    to C adds :func:`~policies.planning.solver_cache.jit_options`."""
    opts = OPTIONS[backend](max_iter, tol)
    if backend == "fatrop":
        opts["equality"] = equality
    return opts


def kept_outputs(backend: str) -> tuple[str, ...]:
    """The solution vectors kept from a solve: the primal, and the multipliers if the backend reuses them."""
    return ("x", "lam_x", "lam_g") if backend in DUAL_WARM_START else ("x",)


def takes_duals(backend: str) -> bool:
    return backend in DUAL_WARM_START


def status(solver_stats: dict[str, Any]) -> tuple[bool, str, int]:
    """``(success, status text, iterations)`` from a solver's stats."""
    text = str(solver_stats.get("return_status", ""))
    unified = str(solver_stats.get("unified_return_status", ""))
    if unified and not text.isalpha():  # fatrop reports an integer flag
        text = f"{text} ({unified})"
    return bool(solver_stats.get("success", False)), text, int(solver_stats.get("iter_count", 0))
