"""The buffered CasADi call gives the ordinary call's results, bit for bit, and names its bad input."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from policies.planning.buffered import Buffered


def _fn() -> ca.Function:
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y", 2, 2)
    return ca.Function("f", [x, y], [ca.sin(x) * ca.sum1(ca.vec(y)), y @ y], ["x", "y"], ["a", "b"])


def test_buffered_results_are_the_ordinary_calls_bit_for_bit():
    f, rng = _fn(), np.random.default_rng(0)
    call = Buffered(f, ("a", "b"))
    for _ in range(5):
        x, y = rng.normal(size=3), rng.normal(size=(2, 2))
        ref = f(x, y)
        out = call(x=x, y=y)
        assert np.array_equal(out["a"], np.asarray(ref[0]).ravel())
        assert np.array_equal(out["b"].reshape(2, 2, order="F"), np.asarray(ref[1]))


def test_results_are_copies_and_left_out_inputs_take_the_defaults():
    f = _fn()
    call = Buffered(f, ("a",))
    first = call(x=np.ones(3), y=np.ones((2, 2)))
    call(x=np.zeros(3), y=np.ones((2, 2)))
    assert np.all(first["a"] != 0)  # not overwritten by the second evaluation
    assert np.array_equal(call(x=np.ones(3))["a"], np.zeros(3))  # y defaults to 0, as in f(x)


def test_a_solver_through_a_buffer_reports_its_stats():
    x = ca.SX.sym("x", 2)
    solver = ca.nlpsol("s", "ipopt", {"x": x, "f": ca.sumsqr(x - 1)}, {"ipopt.print_level": 0, "print_time": False})
    call = Buffered(solver, ("x", "f"))
    out = call(x0=np.zeros(2), lbx=np.full(2, -5.0), ubx=np.full(2, 0.5))
    assert np.allclose(out["x"], 0.5, atol=1e-6) and call.stats()["success"]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"x": np.ones(4)}, r"input 'x' has 4 values; it takes 3"), ({"z": np.ones(3)}, r"no inputs \['z'\]")],
)
def test_bad_inputs_name_the_input(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        Buffered(_fn(), ("a",))(**kwargs)


def test_without_buffers_the_ordinary_call_gives_the_same_results(monkeypatch):
    from policies.planning import buffered

    f, x, y = _fn(), np.arange(3.0), np.arange(4.0).reshape(2, 2)
    fast = Buffered(f, ("a", "b"))(x=x, y=y)
    monkeypatch.setattr(buffered, "_casadi", lambda: None)  # as a CasADi whose buffers have no stats
    slow_call = Buffered(f, ("a", "b"))
    assert slow_call._buffer is None
    slow = slow_call(x=x, y=y)
    assert all(np.array_equal(fast[k], slow[k]) for k in fast)


def test_the_planner_latency_comparison_finds_the_buffered_calls_identical():
    from benchmarks.planner_latency import format_table, measure_buffered_calls

    row = measure_buffered_calls(2, repeats=2, seed=0)
    assert row["identical"] == row["n"] == 2 and row["cpu_ratio"] > 0
    result = {
        "repeats": 2,
        "seed": 0,
        "jit": False,
        "planner": {"default_backend": "fatrop"},
        "single_solve": [],
        "decision": [],
        "buffered_vs_ordinary": [row],
        "bars_ms": {},
        "bars_met": {},
    }
    assert "| 2 |" in format_table(result).split("ordinary call, side by side")[1]


def test_a_buffered_call_pickles_and_deep_copies_as_a_new_buffer():
    import copy
    import pickle

    call = Buffered(_fn(), ("a",))
    x, y = np.arange(3.0), np.ones((2, 2))
    for clone in (pickle.loads(pickle.dumps(call)), copy.deepcopy(call)):
        assert np.array_equal(clone(x=x, y=y)["a"], call(x=x, y=y)["a"])
