"""The planner's solver compiled to C (policies.planning.solver_cache): same plans, built once, safe fallbacks."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import warnings

import numpy as np
import pytest

from darrms_env import DarrmsConfig
from policies.planning import FollowerPlanner, PlannerConfig, Trajectory, nlp, solver_cache

SPEC = (4, 1, "fatrop", 100, 1e-6)  # a small shape: it compiles in a second or two

needs_compiler = pytest.mark.skipif(solver_cache._compiler_identity() is None, reason="no C compiler")


@pytest.fixture
def fresh_compiler():
    """The compiler is looked up again in the test, and again after it (the real one, for the other tests)."""
    solver_cache._compiler.cache_clear()
    yield
    solver_cache._compiler.cache_clear()


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache directory, compiled solvers on, and this process's cache of built shapes emptied."""
    monkeypatch.setenv("DARRMS_SOLVER_CACHE", str(tmp_path))
    monkeypatch.setenv("DARRMS_PLANNER_JIT", "1")
    monkeypatch.setattr(nlp, "_CACHE", {})
    monkeypatch.setattr(solver_cache, "_failed", set())
    return tmp_path


@needs_compiler
def test_the_compiled_solver_gives_the_interpreters_plans_bit_for_bit(cache):
    planners = {jit: FollowerPlanner(DarrmsConfig(), PlannerConfig(n_knots=SPEC[0], jit=jit)) for jit in (True, False)}
    rng = np.random.default_rng(3)
    for _ in range(5):
        x0 = np.array([0.0, 0.0, rng.uniform(2.0, 8.0), rng.uniform(-0.5, 0.5)])
        t = np.arange(SPEC[0] + 1)[:, None] * 0.25
        obstacle = np.array([rng.uniform(5.0, 15.0), rng.uniform(-3.0, 3.0)]) + t * rng.normal(0.0, 2.0, 2)
        a, b = (p.solve(x0, np.array([40.0, 0.0]), [Trajectory.certain(obstacle)]) for p in planners.values())
        assert np.array_equal(a.states, b.states) and np.array_equal(a.controls, b.controls)
        assert a.cost == b.cost and a.iterations == b.iterations
    assert planners[True].compiled and not planners[False].compiled


@needs_compiler
def test_a_solver_is_compiled_once_and_later_loaded_from_disk(cache):
    key = nlp.Definition.of(*SPEC).key
    assert nlp.Compiled(*SPEC, jit=True).jit
    stored = cache / f"{key}{solver_cache.SUFFIX}"
    stamp = stored.stat().st_mtime_ns
    nlp.prepare_compiled([SPEC])  # already there: nothing is built
    # beside the library, and in the cache's root where the libraries of earlier versions lie
    for home in (cache / key, cache):
        old, fresh = home / "darrms_jit_old123.c", home / "darrms_jit_new123.c"
        old.touch()
        fresh.touch()
        os.utime(old, (0, 0))  # a placeholder a killed process left long ago
        solver_cache._prune_placeholders.cache_clear()
        assert solver_cache.load(key) is not None and stored.stat().st_mtime_ns == stamp
        assert not old.exists() and fresh.exists()


@needs_compiler
def test_a_build_removes_only_its_own_object_files(cache, monkeypatch):
    """Another process's build of another shape, between its compile and its link, keeps its object file."""
    import casadi as ca

    d = nlp.Definition.of(*SPEC)
    theirs = cache / ("0" * 32) / "darrms_jit_theirs.o"
    real = ca.nlpsol

    def nlpsol_beside_another_build(*args):
        solver = real(*args)
        theirs.parent.mkdir()
        theirs.write_bytes(b"half-built")  # written while this build runs, after it started
        return solver

    monkeypatch.setattr(ca, "nlpsol", nlpsol_beside_another_build)
    work = cache / "work"  # the jit writes its C source into the working directory, as a build's child does
    work.mkdir()
    monkeypatch.chdir(work)
    solver_cache.compile_and_store(d.key, "follower", SPEC[2], d.nlp, d.opts)
    assert theirs.exists() and not list((cache / d.key).glob("*.o"))
    assert list((cache / d.key).glob("*.so")) and solver_cache.load(d.key) is not None


@needs_compiler
def test_a_corrupt_cached_solver_is_rebuilt(cache):
    key = nlp.Definition.of(*SPEC).key
    assert nlp.Compiled(*SPEC, jit=True).jit
    [first] = (cache / key).glob("*.so")
    (cache / f"{key}{solver_cache.SUFFIX}").write_bytes(b"not a casadi file")
    nlp._CACHE.clear()  # this process's solvers: the next one loads from the disk again
    assert nlp.Compiled(*SPEC, jit=True).jit
    assert solver_cache.load(key) is not None
    [library] = (cache / key).glob("*.so")  # the rebuild's, without the first build's beside it
    assert library != first


def test_a_build_child_runs_the_parents_copy_of_the_code(tmp_path, monkeypatch):
    """From its scratch directory a child imports the code its parent runs, not another installed copy."""
    import policies

    shadow = tmp_path / "site" / "policies"  # an older install, first on the path the child inherits
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("")
    monkeypatch.setenv("PYTHONPATH", str(shadow.parent))
    code = "import policies; print(policies.__file__)"
    run = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env=solver_cache.child_env(),
        capture_output=True,
        text=True,
        check=True,
    )
    assert run.stdout.strip() == policies.__file__


def test_a_build_child_whose_code_defines_another_problem_fails_loudly(cache):
    job_key, argv = nlp._build_job(nlp.Definition.of(*SPEC))
    error = solver_cache._run_child([*argv[:-1], "0" * 32])
    assert error is not None and f"digest {job_key} is not the {'0' * 32} asked for" in error
    assert not list(cache.glob(f"*{solver_cache.SUFFIX}"))


def test_turned_off_or_without_a_compiler_the_interpreter_runs(cache, monkeypatch, fresh_compiler):
    monkeypatch.setenv("DARRMS_PLANNER_JIT", "0")
    assert not solver_cache.enabled() and not nlp.Compiled(*SPEC, jit=True).jit
    monkeypatch.setenv("DARRMS_PLANNER_JIT", "1")
    with monkeypatch.context() as m:
        m.setattr(solver_cache, "COMPILERS", ("no-such-compiler-darrms",))
        m.delenv("CC", raising=False)
        assert not solver_cache.enabled() and not nlp.Compiled(*SPEC, jit=True).jit
    assert list(cache.iterdir()) == []


def test_cc_names_the_compiler_and_without_it_the_first_found_is_used(monkeypatch, tmp_path, fresh_compiler):
    fake = tmp_path / "fake-cc"
    fake.write_text("#!/bin/sh\necho fake-cc 1.0\n")
    fake.chmod(0o755)
    with monkeypatch.context() as m:
        m.setattr(solver_cache, "COMPILERS", ("no-such-compiler-darrms", sys.executable))
        m.delenv("CC", raising=False)
        assert solver_cache._compiler()[0] == sys.executable  # the first that answers --version
        assert solver_cache.jit_options(tmp_path)["jit_options"]["compiler"] == sys.executable
        m.setenv("CC", f"{fake} -O0")  # $CC before the list, arguments and all
        solver_cache._compiler.cache_clear()
        assert solver_cache._compiler() == (f"{fake} -O0", "fake-cc 1.0")
        m.setenv("CC", "no-such-cc-darrms")
        solver_cache._compiler.cache_clear()
        with pytest.warns(UserWarning, match="CC = 'no-such-cc-darrms' does not run"):
            assert solver_cache._compiler()[0] == sys.executable


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc")
def test_without_cc_gcc_is_the_compiler_so_digests_stay(monkeypatch, fresh_compiler):
    monkeypatch.delenv("CC", raising=False)
    assert solver_cache.jit_options(solver_cache.cache_dir())["jit_options"]["compiler"] == "gcc"


@needs_compiler
def test_a_relative_cache_directory_is_where_the_process_started(cache, monkeypatch):
    monkeypatch.chdir(cache)
    monkeypatch.setenv("DARRMS_SOLVER_CACHE", "rel/solvers")
    assert solver_cache.cache_dir() == cache / "rel" / "solvers"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a child building elsewhere would warn that the build failed
        assert nlp.Compiled(*SPEC, jit=True).jit
    assert (cache / "rel" / "solvers" / f"{nlp.Definition.of(*SPEC).key}{solver_cache.SUFFIX}").is_file()


def test_a_cache_directory_that_cannot_be_written_warns_before_any_build(cache, monkeypatch):
    blocker = cache / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("DARRMS_SOLVER_CACHE", str(blocker / "solvers"))
    job = ("k" * 32, [sys.executable, "-c", "raise SystemExit('a child must not run')"])
    with pytest.warns(UserWarning, match="cache directory .*a-file/solvers cannot be written to") as record:
        solver_cache.build([job])
    assert len(record) == 1 and solver_cache._failed == {"k" * 32}  # no child ran: it would have warned too


def test_failed_builds_warn_once_together_and_are_not_retried(cache):
    job = ("k" * 32, [sys.executable, "-c", "raise SystemExit('compiler exploded')"])
    other = ("j" * 32, job[1])
    with pytest.warns(
        UserWarning, match="for 2 of 2 problem shape\\(s\\): compiling to C failed \\(compiler exploded\\)"
    ):
        solver_cache.build([job, other])
    assert solver_cache._failed == {"k" * 32, "j" * 32}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        solver_cache.build([job])
    assert caught == []
