"""Runs that survive faults and each other: the run lock, a full disk, killed parents, changed env code,
hanging episodes, and the packaging that ships the tests (issue 11, items 13-17 and 19-20)."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmarks import cli, executors, summary
from benchmarks import records as rec_io
from benchmarks.executors import run_benchmark
from benchmarks.metrics import strip_timing
from benchmarks.tasks import derive_seed, env_version, make_tasks, run_identity
from policies.baselines import GoalSeekingPolicy

ROOT = Path(__file__).resolve().parents[1]
HANG_SCENARIO = 1


class HangingPolicy(GoalSeekingPolicy):
    """Goal-seeking, except that it hangs for ever on scenario HANG_SCENARIO of base seed 0 (a policy bug)."""

    name = "hanging"

    def reset(self, env_config, seed=None):
        super().reset(env_config, seed)
        self._hang = seed == derive_seed(0, HANG_SCENARIO)

    def act(self, observations, infos):
        while self._hang:
            time.sleep(0.05)
        return super().act(observations, infos)


class AlwaysHanging(GoalSeekingPolicy):
    name = "always_hanging"

    def act(self, observations, infos):
        while True:
            time.sleep(0.05)


HANGING = f"{__name__}:HangingPolicy"
ALWAYS_HANGING = f"{__name__}:AlwaysHanging"


def _cli(*argv: str, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")])}
    return subprocess.Popen(
        [sys.executable, "-m", "benchmarks.cli", *argv],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


# --- item 13: one writer per --out ---------------------------------------------------------------
def test_a_second_writer_is_refused_while_the_first_holds_the_run(tmp_path, capsys):
    argv = ["run", "--policies", "goal_seeking", "--scenarios", "1", "--no-progress", "--no-plots"]
    with rec_io.RunLock(tmp_path):  # a run in progress
        assert cli.main([*argv, "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert "in use by another darrms-bench run" in err and f"pid {os.getpid()}" in err
        assert cli.main([*argv, "--out", str(tmp_path), "--resume"]) == 2
        assert "in use" in capsys.readouterr().err
    assert not (tmp_path / rec_io.RECORDS_FILE).exists()
    assert cli.main([*argv, "--out", str(tmp_path)]) == 0  # released: the folder is usable


def test_a_lock_left_by_a_killed_process_does_not_block(tmp_path, capsys):
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from pathlib import Path; from benchmarks.records import RunLock\n"
            "with RunLock(Path(sys.argv[1])):\n    print('held', flush=True); time.sleep(600)",
            str(tmp_path),
        ],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(rec_io.RunDirError, match="in use"):
        run_benchmark(make_tasks(["goal_seeking"], 1), tmp_path, progress=False)
    holder.kill()
    holder.wait()
    assert (tmp_path / rec_io.LOCK_FILE).exists()  # the file stays; the kernel dropped the lock
    assert len(run_benchmark(make_tasks(["goal_seeking"], 1), tmp_path, progress=False)) == 1


# --- item 14: a full disk ------------------------------------------------------------------------
def test_a_failed_summary_write_leaves_the_old_file_whole_and_no_temp_file(tmp_path, monkeypatch):
    records = run_benchmark(make_tasks(["goal_seeking"], 1), tmp_path, progress=False)
    s = summary.summarize(records)
    summary.write_summary(s, tmp_path)
    before = {n: (tmp_path / n).read_text() for n in ("summary.md", "summary.csv", "summary.json")}

    def full_disk(self, row):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("csv.DictWriter.writerow", full_disk)
    with pytest.raises(OSError, match="No space"):
        summary.write_summary(s, tmp_path)
    assert {n: (tmp_path / n).read_text() for n in before} == before
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_file_size_limit_is_one_line_and_exit_2(tmp_path):
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (3000, 3000))

    proc = _cli(
        "run", "--policies", "goal_seeking", "--scenarios", "3", "--workers", "1", "--no-progress", "--no-plots",
        "--out", str(tmp_path), preexec_fn=limit,
    )  # fmt: skip
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, err
    assert "Traceback" not in err
    assert "cannot write" in err and "File too large" in err and "--resume" in err
    assert len(err.strip().splitlines()) == 1
    summary_csv = tmp_path / "summary.csv"
    assert not summary_csv.exists() or summary_csv.stat().st_size > 0


# --- item 15: workers die with their parent ------------------------------------------------------
def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            children.setdefault(int(fields[1]), []).append(int(entry.name))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _parent(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited; only its reaper is late


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process tree from /proc")
def test_sigkill_of_the_main_process_leaves_no_worker_alive(tmp_path):
    proc = _cli(
        "run", "--policies", ALWAYS_HANGING, "--scenarios", "2", "--workers", "2", "--no-progress",
        "--out", str(tmp_path),
    )  # fmt: skip
    deadline = time.monotonic() + 60
    workers: set[int] = set()
    while time.monotonic() < deadline and len(workers) < 2:
        time.sleep(0.2)
        # the workers are the forkserver's children (or, under spawn, ours that are not helpers)
        workers = {p for p in _descendants(proc.pid) if _alive(p) and _parent(p) != proc.pid}
    assert len(workers) >= 2, "the pool never started"
    everything = _descendants(proc.pid)
    proc.kill()
    proc.communicate()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(p) for p in everything):
        time.sleep(0.2)
    assert not [p for p in everything if _alive(p)], "workers outlived their parent"


# --- item 16: the env's code is part of a run's identity -----------------------------------------
def test_env_version_fingerprints_the_env_source_and_resume_refuses_changed_code(tmp_path, monkeypatch):
    version = env_version()
    assert version.startswith("0.2.0+") and len(version.split("+")[1]) == 12
    tasks = make_tasks(["goal_seeking"], 1)
    assert run_identity(tasks)["env_version"] == version
    run_benchmark(tasks, tmp_path, progress=False)
    monkeypatch.setattr("benchmarks.tasks.env_version", lambda: "0.2.0+changedcode0")
    with pytest.raises(rec_io.RunDirError, match="env_version"):
        run_benchmark(tasks, tmp_path, resume=True, progress=False)


def test_the_fingerprint_changes_with_any_env_source_file(tmp_path):
    import shutil

    import darrms_env

    package = Path(darrms_env.__file__).parent
    assert env_version() == darrms_env.__version__ == f"0.2.0+{darrms_env.source_fingerprint(package)}"
    copy = tmp_path / "darrms_env"
    shutil.copytree(package, copy, ignore=shutil.ignore_patterns("__pycache__"))
    same = darrms_env.source_fingerprint(copy)
    (copy / "scenarios" / "base.py").write_text((copy / "scenarios" / "base.py").read_text() + "\n# changed\n")
    assert darrms_env.source_fingerprint(copy) != same
    assert same == darrms_env.source_fingerprint(package)  # the hash is of the source, not of where it lies


# --- item 17: a hanging episode times out --------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_a_hanging_episode_times_out_as_a_failure_and_the_others_are_untouched(tmp_path, workers):
    tasks = make_tasks(["goal_seeking", HANGING], 2)
    records = run_benchmark(tasks, tmp_path, workers=workers, progress=False, episode_timeout_s=8)
    failed = [r for r in records if r.get("timed_out")]
    assert [(r["policy"], r["scenario_index"], r["timeout_s"]) for r in failed] == [(HANGING, HANG_SCENARIO, 8)]
    normal = [r for r in records if not r.get("timed_out")]
    assert len(normal) == 3 and all("timed_out" not in r for r in normal)
    reference = run_benchmark(
        [t for t in tasks if (t.policy, t.scenario_index) != (HANGING, HANG_SCENARIO)], tmp_path / "ref", progress=False
    )
    assert [strip_timing(r) for r in normal] == [strip_timing(r) for r in reference]
    s = summary.summarize(records, ["goal_seeking", HANGING])
    assert s["policies"][HANGING]["timed_out"] == 1 and s["policies"][HANGING]["episodes"] == 1
    assert "timed_out" not in s["policies"]["goal_seeking"]
    assert "Timed out" in summary.format_markdown(s)
    # a resume keeps the failure recorded rather than hanging again
    again = run_benchmark(tasks, tmp_path, workers=workers, resume=True, progress=False, episode_timeout_s=8)
    assert again == records


def test_a_hanging_episode_times_out_on_ray_too(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        # Untimed first: a fresh Ray worker imports this module, the env and its kernels inside its
        # first episode's budget, and on a loaded CI machine that once took the normal episode past 20 s.
        run_benchmark(
            make_tasks(["goal_seeking", HANGING], 1), tmp_path / "warm", workers=2, backend="ray", progress=False
        )
        records = run_benchmark(
            make_tasks([HANGING], 2), tmp_path, workers=2, backend="ray", progress=False, episode_timeout_s=20
        )
    finally:
        ray.shutdown()
    assert [(r["scenario_index"], r.get("timed_out", False)) for r in records] == [(0, False), (HANG_SCENARIO, True)]


def test_the_cli_reports_timed_out_episodes_and_a_normal_summary_has_no_such_key(tmp_path, capsys):
    argv = ["run", "--policies", f"goal_seeking,{HANGING}", "--scenarios", "2", "--workers", "1", "--no-progress"]
    assert cli.main([*argv, "--no-plots", "--episode-timeout", "5", "--out", str(tmp_path / "t")]) == 0
    out, err = capsys.readouterr()
    assert "timed out" in err and json.loads(out.splitlines()[-1])["timed_out"] == {HANGING: 1}
    assert "timed_out" in (tmp_path / "t" / "summary.csv").read_text().splitlines()[0]
    assert cli.main(["run", "--policies", "goal_seeking", "--scenarios", "1", "--no-progress", "--no-plots",
                     "--out", str(tmp_path / "n")]) == 0  # fmt: skip
    assert "timed_out" not in json.loads(capsys.readouterr().out.splitlines()[-1])
    assert "timed_out" not in (tmp_path / "n" / "summary.json").read_text()


def test_the_default_timeout_is_ten_times_the_simulated_episode_and_at_least_a_minute():
    [task] = make_tasks(["goal_seeking"], 1)
    assert executors.default_episode_timeout(task) == 10 * 1200 * 0.1
    [short] = make_tasks(["goal_seeking"], 1, env_overrides={"max_steps": 10})
    assert executors.default_episode_timeout(short) == 60.0
    with pytest.raises(ValueError, match="'episode_timeout_s' = -1"):
        run_benchmark([task], Path("/nonexistent"), episode_timeout_s=-1)


# --- item 19: packaging --------------------------------------------------------------------------
def test_the_pool_never_forks_a_threaded_process():
    assert executors.pool_context().get_start_method() in ("forkserver", "spawn")


def _pyproject(key: str) -> str:
    """A top-level string of pyproject.toml's [project] (tomllib is 3.11+, and 3.10 is supported)."""
    return re.search(rf'^{key} = "([^"]*)"$', (ROOT / "pyproject.toml").read_text(), re.M).group(1)


def test_license_is_an_spdx_string():
    assert _pyproject("license") == "MIT"


def test_the_sdist_holds_every_test_file(tmp_path):
    setuptools = pytest.importorskip("setuptools")
    if int(setuptools.__version__.split(".")[0]) < 77:
        pytest.skip("the SPDX license string needs setuptools >= 77 (the [dev] extra brings it)")
    import shutil
    import tarfile

    from setuptools import build_meta

    src = tmp_path / "src"
    junk = shutil.ignore_patterns(
        ".git", "__pycache__", "*.egg-info", "runs", "results", ".pytest_cache", "build", ".hypothesis"
    )
    shutil.copytree(ROOT, src, ignore=junk)
    cwd = os.getcwd()
    os.chdir(src)
    try:
        name = build_meta.build_sdist(str(tmp_path))
    finally:
        os.chdir(cwd)
    with tarfile.open(tmp_path / name) as sdist:
        names = {n.split("/", 1)[1] for n in sdist.getnames() if "/" in n}
    tests = {p.relative_to(src).as_posix() for p in (src / "tests").rglob("*") if p.is_file()}
    assert tests <= names, sorted(tests - names)
    assert {"README.md", "pyproject.toml", ".ci/run"} <= names


# --- item 20: CI covers the oldest and the newest Python -----------------------------------------
def test_ci_runs_the_oldest_supported_and_the_newest_python():
    script = (ROOT / ".ci" / "run").read_text()
    oldest = _pyproject("requires-python").lstrip(">=")
    assert f"OLDEST={oldest}" in script and "3.13" in script.split("NEWEST_CANDIDATES=")[1].splitlines()[0]
    subprocess.run(["bash", "-n", str(ROOT / ".ci" / "run")], check=True)


def test_the_episode_timer_keeps_a_callers_alarm():
    import signal

    fired = []
    previous = signal.signal(signal.SIGALRM, lambda *_: fired.append(time.monotonic()))
    try:
        signal.setitimer(signal.ITIMER_REAL, 1.5)
        t0 = time.monotonic()
        [task] = make_tasks(["goal_seeking"], 1, env_overrides={"max_steps": 20})
        assert not executors.execute_task(task, timeout_s=30).get("timed_out")
        while not fired and time.monotonic() - t0 < 5:
            time.sleep(0.05)
        assert fired and 1.2 < fired[0] - t0 < 3.0
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def test_a_timeout_swallowed_inside_the_episode_is_raised_again():
    """A signal landing in CasADi's Python glue can be cleared there: the episode is stopped all the same."""
    t0 = time.monotonic()
    with pytest.raises(executors.EpisodeTimeout), executors._deadline(0.2):
        with contextlib.suppress(executors.EpisodeTimeout):  # as SWIG clears one pending while it probes an argument
            time.sleep(10)
        time.sleep(10)
    assert time.monotonic() - t0 < 5


def test_a_ray_address_no_head_answers_is_refused_at_once(tmp_path, capsys):
    """``ray.init`` retried an unreachable host:port for minutes, and Ray's own failure read as a write error."""
    pytest.importorskip("ray")
    from benchmarks import cli

    with socket.socket() as free:  # a port nothing listens on once closed
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    cases = ((f"127.0.0.1:{port}", "Connection refused"), ("auto", "Could not find any running Ray"))
    for address, why in cases + (("127.0.0.1:70000", "a port in [1, 65535]"),):
        argv = ["run", "--scenarios", "1", "--backend", "ray", "--address", address, "--out", str(tmp_path / "r")]
        assert cli.main([*argv, "--no-plots", "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert f"{address!r}" in err and why in err and "cannot write" not in err
