"""`darrms-bench run` and `render` as users call them: outputs, bad options, and a killed run resumed."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import design_schema
import numpy as np
import pytest

from benchmarks import cli
from benchmarks import records as rec_io
from benchmarks.episode import run_episode
from benchmarks.metrics import TIMING_FIELDS, strip_timing
from benchmarks.plots import PLOT_FILES
from benchmarks.tasks import EpisodeTask
from policies.baselines import GoalSeekingPolicy


class WideGoalSeeking(GoalSeekingPolicy):
    """Goal-seeking at the largest radius: more perceived, so more bytes (a test-only second policy)."""

    name = "wide"

    def act(self, observations, infos):
        actions = super().act(observations, infos)
        for a in actions:
            actions[a] = np.array([actions[a][0], actions[a][1], 1.0], dtype=np.float32)
        return actions


WIDE = f"{__name__}:WideGoalSeeking"


def _exit_code(argv):
    try:
        return cli.main(argv)
    except SystemExit as e:  # argparse's own errors
        return e.code


def test_run_end_to_end(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["run", "--policies", f"goal_seeking,{WIDE}", "--scenarios", "4", "--out", str(out)]
    assert cli.main(argv + ["--workers", "2", "--no-progress", "--set", "max_steps=600"]) == 0
    stdout = capsys.readouterr().out
    lines = (out / "records.jsonl").read_text().splitlines()
    assert len(lines) == 8
    records = [json.loads(line) for line in lines]
    assert {(r["policy"], r["scenario_index"]) for r in records} == {
        (p, i) for p in ("goal_seeking", WIDE) for i in range(4)
    }
    for name in ("summary.md", "summary.csv", "summary.json", "run.json", *PLOT_FILES):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == design_schema.SUMMARY_KEYS
    assert summary["n_scenarios"] == 4 and summary["config"]["max_steps"] == 600
    assert list(summary["policies"]) == ["goal_seeking", WIDE]
    for s in summary["policies"].values():
        assert set(s) >= design_schema.POLICY_KEYS and s["episodes"] == 4
    paired = summary["paired"][WIDE]
    assert paired["baseline"] == "goal_seeking" and set(paired) >= design_schema.PAIRED_METRICS
    assert paired["data_kBps"]["n_pairs"] == 4 and paired["data_kBps"]["ratio"] > 1  # wider sees more
    assert summary["policies"][WIDE]["attention_radius_m"] == pytest.approx(150.0)
    # The table on stdout, then one JSON line for scripts.
    assert "Average resource consumption rate (kB/s)" in stdout
    final = json.loads(stdout.strip().splitlines()[-1])
    assert final["summary"] == str(out / "summary.json")
    assert final["ratios"][WIDE]["data_kBps"] == pytest.approx(paired["data_kBps"]["ratio"])
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["identity"]["n_tasks"] == 8 and manifest["args"]["scenarios"] == 4


def test_render_writes_a_gif_and_a_trajectory_figure(tmp_path, capsys):
    gif = tmp_path / "sym.gif"
    assert cli.main(["render", "--policy", "goal_seeking", "--out", str(gif), "--every", "10"]) == 0
    assert gif.stat().st_size > 0 and gif.read_bytes()[:6] == b"GIF89a"
    assert (tmp_path / "sym.png").stat().st_size > 10_000
    final = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert final["scenario"] == "symmetric" and final["frames"] >= 10


def test_render_mp4_when_ffmpeg_is_installed(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    mp4 = tmp_path / "run.mp4"
    argv = ["render", "--policy", "goal_seeking", "--out", str(mp4), "--every", "20"]
    assert cli.main(argv + ["--scenario-family", "random", "--scenario-index", "3"]) == 0
    assert mp4.stat().st_size > 1000 and (tmp_path / "run.png").exists()


def test_render_mp4_without_ffmpeg_suggests_gif(tmp_path, capsys, monkeypatch):
    from benchmarks import video

    monkeypatch.setattr(video, "_has_module", lambda name: name != "imageio_ffmpeg")
    assert _exit_code(["render", "--policy", "goal_seeking", "--out", str(tmp_path / "a.mp4")]) == 2
    err = capsys.readouterr().err
    assert "imageio-ffmpeg" in err and ".gif" in err


def _bad_option_cases(tmp_path: Path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    return {
        "unknown policy": (["--policies", "goal_seeking,nope"], "known policies"),
        "duplicate policy": (["--policies", "goal_seeking,goal_seeking"], "twice"),
        "empty policies": (["--policies", ","], "'policies' = []"),
        "a name lost between commas": (["--policies", "goal_seeking,,fixed"], "an empty name between commas"),
        "zero scenarios": (["--scenarios", "0"], "positive integer"),
        "negative scenarios": (["--scenarios", "-3"], "positive integer"),
        "zero workers": (["--workers", "0"], "positive integer"),
        "bad backend": (["--backend", "dask"], "invalid choice"),
        "external noncoop": (["--noncoop-behavior", "external"], "invalid choice"),
        "external via --set": (["--set", "noncoop_behavior=external"], "external"),
        "unknown parameter": (["--set", "bogus=1"], "unknown DarrmsConfig parameter"),
        "bad --set": (["--set", "novalue"], "KEY=VALUE"),
        "out of range": (["--set", "dt=5"], "'dt'"),
        "out of range, sectioned": (["--set", "world.dt=5"], "'dt'"),
        "not a number": (["--set", "dt=fast"], "'dt' = 'fast'"),
        "unknown section": (["--set", "plannr.kappa=2"], "allowed: ['planner', 'policy', 'radius', 'world']"),
        "unknown policy parameter": (["--set", "planner.kapa=2"], "unknown PlannerConfig parameter"),
        "nested set": (["--set", "policy.planner=3"], "--set planner.NAME=VALUE"),
        "zero coop": (["--n-coop", "0"], "positive integer"),
        "unwritable out": (["--out", str(a_file / "sub")], "not a writable directory"),
        "address without ray": (["--address", "auto"], "--backend ray"),
        "resume without out": (["--resume"], "--resume needs --out"),
        # issue 11, items 11, 12 and 18
        "too many scenarios": (["--scenarios", str(10**20)], "--scenarios"),
        "empty out": (["--out", ""], "--out is empty"),
        "empty address": (["--backend", "ray", "--address", ""], "--address is empty"),
        "negative timeout": (["--episode-timeout", "-1"], "seconds >= 0"),
        "empty module name": (["--policies", ":factory"], "both parts non-empty"),
        "empty factory name": (["--policies", "policies.baselines:"], "both parts non-empty"),
        "infeasible world": (["--set", "scenario_radius=1"], "'scenario_radius' = 1.0"),
        "an option and --set disagree": (
            ["--n-coop", "2", "--set", "n_coop=5"],
            "--set n_coop=5 and --n-coop 2 disagree",
        ),
    }


def test_bad_options_exit_2_with_a_message(tmp_path, capsys):
    for case, (extra, message) in _bad_option_cases(tmp_path).items():
        argv = ["run", "--policies", "goal_seeking", "--scenarios", "1", *extra]
        if "--out" not in extra and "--resume" not in extra:
            argv += ["--out", str(tmp_path / "o")]
        assert _exit_code(argv) == 2, case
        err = capsys.readouterr().err
        assert message in err, (case, err)
        assert "Traceback" not in err, case
    assert not (tmp_path / "o" / "records.jsonl").exists()


@pytest.mark.parametrize(
    "source, message",
    [("raise RuntimeError('broken at import')", "RuntimeError: broken at import"), ("def (", "SyntaxError")],
)
def test_a_policy_module_that_fails_to_import_is_a_clear_error(tmp_path, capsys, monkeypatch, source, message):
    (tmp_path / "user_policy_mod.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    argv = ["run", "--policies", "user_policy_mod:Factory", "--scenarios", "1", "--out", str(tmp_path / "o")]
    assert _exit_code(argv) == 2
    err = capsys.readouterr().err
    assert "cannot import module 'user_policy_mod'" in err and message in err and "Traceback" not in err


USER_POLICY = """
from policies.baselines import GoalSeekingPolicy


def make():
    return GoalSeekingPolicy()


def number():
    return 42


def boom():
    raise RuntimeError("no weights")
"""


@pytest.mark.parametrize(
    ("factory", "message"),
    [("number", "its factory returned 42; allowed: a TeamPolicy"), ("boom", "its factory raised RuntimeError")],
)
def test_a_factory_that_builds_no_policy_exits_2_before_any_episode(tmp_path, capsys, monkeypatch, factory, message):
    (tmp_path / "user_factories.py").write_text(USER_POLICY)
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "o"
    argv = ["run", "--policies", f"goal_seeking,user_factories:{factory}", "--scenarios", "1", "--out", str(out)]
    assert _exit_code(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (out / "records.jsonl").exists()  # the baseline's episodes were not spent first


def test_resume_refuses_records_of_an_edited_policy_module(tmp_path, capsys, monkeypatch):
    """An edited module:factory is another policy: its episodes must not be averaged with the old one's."""
    module = tmp_path / "user_edited.py"
    module.write_text(USER_POLICY)
    monkeypatch.syspath_prepend(str(tmp_path))
    argv = ["run", "--policies", "user_edited:make", "--scenarios", "1", "--workers", "1", "--out", str(tmp_path / "o")]
    assert _exit_code([*argv, "--no-progress"]) == 0
    capsys.readouterr()
    assert _exit_code([*argv, "--no-progress", "--resume"]) == 0  # unchanged: it resumes (nothing left to run)
    module.write_text(USER_POLICY + "\nRADIUS = 80.0\n")
    assert _exit_code([*argv, "--no-progress", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "the source of policy user_edited:make (sha256)" in err and "Traceback" not in err


USER_EXTENSION = """
import numpy as np
import darrms_env
from policies.baselines import GoalSeekingPolicy


class Line:
    def layout(self, cfg, rng):
        x = 30.0 * np.arange(cfg.n_agents)
        starts = np.column_stack([x, np.zeros_like(x), np.zeros_like(x), np.full_like(x, np.pi / 2)])
        return starts, np.column_stack([x, np.full_like(x, 200.0)])

    def view_extent(self, cfg):
        return 250.0


darrms_env.register_scenario("cli_line", Line(), replace=True)


def make():
    return GoalSeekingPolicy()
"""


def test_a_scenario_a_policy_module_registers_is_a_choice_in_every_worker(tmp_path, capsys, monkeypatch):
    """The README's route: register on import in the module --policies names; the baseline's
    episodes, in other worker processes, must know the scenario too."""
    import sys

    import darrms_env

    (tmp_path / "user_ext.py").write_text(USER_EXTENSION)
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "o"
    try:
        for family in (["--scenario-family", "cli_line"], ["--set", "scenario=cli_line"]):
            argv = ["run", "--policies", "goal_seeking,user_ext:make", "--scenarios", "1", "--workers", "2"]
            assert _exit_code([*argv, *family, "--no-progress", "--out", str(out / family[0])]) == 0, family
            assert len((out / family[0] / "records.jsonl").read_text().splitlines()) == 2
    finally:
        darrms_env.unregister_scenario("cli_line")
        sys.modules.pop("user_ext", None)
    assert "Traceback" not in capsys.readouterr().err


NAN_POLICY = """
import numpy as np
from policies.base import ComputeAccounting


class NaNPolicy:
    name = "nan"

    def __init__(self):
        self.accounting = ComputeAccounting()

    def reset(self, env_config, seed=None):
        pass

    def act(self, observations, infos):
        return {a: np.full(3, np.nan, dtype=np.float32) for a in observations}
"""


def test_render_reports_a_policy_that_fails_mid_episode_without_a_traceback(tmp_path, capsys, monkeypatch):
    (tmp_path / "user_nan.py").write_text(NAN_POLICY)
    monkeypatch.syspath_prepend(str(tmp_path))
    assert _exit_code(["render", "--policy", "user_nan:NaNPolicy", "--out", str(tmp_path / "a.gif")]) == 1
    err = capsys.readouterr().err
    assert "the episode of 'user_nan:NaNPolicy', seed 0 failed: ValueError" in err and "finite numbers" in err
    assert "Traceback" not in err


def test_a_module_that_registers_then_fails_reports_its_own_error(tmp_path, capsys, monkeypatch):
    """Imported early (for the CLI's choices) and again by the policy check, a half-run module used to
    report its scenario as already registered instead of the error that stopped it."""
    import sys

    import darrms_env

    source = USER_EXTENSION.replace('"cli_line", Line(), replace=True', '"half_line", Line()') + "\nundefined_name\n"
    (tmp_path / "user_half.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        argv = ["run", "--policies", "goal_seeking,user_half:make", "--scenarios", "1", "--out", str(tmp_path / "o")]
        assert _exit_code(argv) == 2
        err = capsys.readouterr().err
        assert "cannot import module 'user_half' (NameError" in err and "not yet registered" not in err
    finally:
        if "half_line" in darrms_env.scenario_names():
            darrms_env.unregister_scenario("half_line")
        sys.modules.pop("user_half", None)


def test_a_figure_matplotlib_cannot_write_is_refused_before_the_video(tmp_path, capsys):
    out = tmp_path / "a.gif"
    assert _exit_code(["render", "--policy", "goal_seeking", "--out", str(out), "--figure", "1.5"]) == 2
    err = capsys.readouterr().err
    assert "--figure '1.5'" in err and ".png" in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--rounds", "1e20"], "[1, 1000]"),
        (["--rounds", "1001"], "[1, 1000]"),
        (["--seconds", "1e20"], "(0, 600]"),
        (["--agents", "1,4"], "[2, 256] (one agent of each world is the non-cooperative one)"),
    ],
)
def test_throughput_durations_are_bounded(capsys, extra, message):
    assert _exit_code(["throughput", *extra]) == 2
    assert message in capsys.readouterr().err


def test_damaged_records_of_a_resumed_run_exit_2_without_a_traceback(tmp_path, capsys):
    argv = ["run", "--policies", "goal_seeking", "--scenarios", "2", "--out", str(tmp_path), "--no-plots"]
    assert cli.main(argv + ["--no-progress"]) == 0
    capsys.readouterr()
    path = tmp_path / "records.jsonl"
    first, second = path.read_text().splitlines()
    path.write_text(json.dumps({**json.loads(first), "collisions": "many"}) + "\n" + second + "\n")
    assert _exit_code(argv + ["--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "records file is damaged" in err and "Traceback" not in err
    (tmp_path / "run.json").write_text("[]")
    assert _exit_code(argv + ["--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "run.json is damaged" in err and "Traceback" not in err


def test_ray_requested_but_missing(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` fail
    argv = ["run", "--policies", "goal_seeking", "--scenarios", "1", "--backend", "ray", "--out", str(tmp_path)]
    assert _exit_code(argv) == 2
    assert "pip install 'darrms-env[ray]'" in capsys.readouterr().err


def test_existing_records_without_resume_exit_2(tmp_path, capsys):
    argv = ["run", "--policies", "goal_seeking", "--scenarios", "2", "--out", str(tmp_path), "--no-plots"]
    assert cli.main(argv + ["--no-progress"]) == 0
    capsys.readouterr()
    assert _exit_code(argv) == 2
    assert "--resume" in capsys.readouterr().err
    assert _exit_code(argv + ["--resume", "--seed", "5"]) == 2  # a different run in that directory
    assert "different run (option seed: stored 0, now 5)" in capsys.readouterr().err
    assert _exit_code(argv + ["--resume", "--set", "dt=0.05"]) == 2
    assert "config dt: stored 0.1, now 0.05" in capsys.readouterr().err
    assert _exit_code(argv + ["--resume", "--set", "planner.kappa=2"]) == 2
    assert "config policy_overrides: not stored, now {" in capsys.readouterr().err


def test_resume_where_nothing_is_recorded_says_it_starts_afresh(tmp_path, capsys):
    """A mistyped --out with --resume used to start a new run without a word."""
    out = tmp_path / "typo"
    argv = ["run", "--policies", "goal_seeking", "--scenarios", "1", "--out", str(out), "--no-plots", "--no-progress"]
    assert cli.main(argv + ["--resume"]) == 0
    assert f"--resume: {out} holds no recorded episode; starting the run afresh" in capsys.readouterr().err
    assert cli.main(argv + ["--resume"]) == 0  # now it has one: a true resume, no note
    assert "holds no recorded episode" not in capsys.readouterr().err


def test_more_workers_than_cpus_is_noted_as_skewing_the_cpu_columns(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    argv = ["run", "--policies", "goal_seeking", "--scenarios", "1", "--no-plots", "--no-progress"]
    assert cli.main([*argv, "--workers", "3", "--out", str(tmp_path / "a")]) == 0
    assert "note: --workers 3 on 2 CPUs; the episodes share them" in capsys.readouterr().err
    assert cli.main([*argv, "--workers", "2", "--out", str(tmp_path / "b")]) == 0
    assert "note: --workers" not in capsys.readouterr().err


def _complete_lines(path: Path) -> list[str]:
    if not path.exists():
        return []
    return [line + "\n" for line in path.read_text().split("\n")[:-1]]


@contextlib.contextmanager
def _run_until_two_records(argv: list[str], records: Path, wait_s: float) -> Iterator[subprocess.Popen]:
    """``darrms-bench argv`` in a subprocess, handed over once ``records`` holds two whole records; killed on the
    way out if it still runs."""
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.cli", *argv, "--no-progress"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + wait_s
    try:
        while len(_complete_lines(records)) < 2:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the run never wrote two records"
            time.sleep(0.01)
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()


@pytest.mark.slow
def test_a_killed_run_resumes_without_losing_or_repeating_episodes(tmp_path, capsys):
    out = tmp_path / "killed"
    n = 80
    argv = ["run", "--policies", "goal_seeking", "--scenarios", str(n), "--out", str(out), "--no-plots"]
    records = out / "records.jsonl"
    with _run_until_two_records([*argv, "--workers", "1"], records, wait_s=60) as proc:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    before = _complete_lines(records)
    assert 2 <= len(before) < n, "the run must be cut part-way"
    with open(records, "a") as f:  # and a torn write on top of it
        f.write('{"schema_version": 1, "planner_ver')
    assert cli.main([*argv, "--resume", "--workers", "2"]) == 0  # a pool and a progress bar this time
    after = records.read_text()
    assert after.startswith("".join(before)), "records present before the kill must be kept byte for byte"
    final = [json.loads(line) for line in after.splitlines()]
    keys = [(r["policy"], r["scenario_index"]) for r in final]
    assert len(final) == n and len(set(keys)) == n
    assert sorted(i for _, i in keys) == list(range(n))
    # A resumed episode is the episode a fresh run would have produced.
    last = final[-1]
    fresh = run_episode(EpisodeTask(last["scenario_index"], last["seed"], "goal_seeking", {}))
    assert strip_timing(fresh) == strip_timing(last) and set(TIMING_FIELDS) <= set(last)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["policies"]["goal_seeking"]["episodes"] == n
    assert len(json.loads((out / "run.json").read_text())["resumed_utc"]) == 1
    assert rec_io.load_records(records)[2] is False


def test_set_reads_each_parameter_set_by_its_declared_kind():
    from benchmarks.settings import parse_setting

    assert parse_setting("dt=0.05") == ("world", "dt", 0.05)
    assert parse_setting("world.max_steps=600") == ("world", "max_steps", 600)
    assert parse_setting("scenario=random") == ("world", "scenario", "random")
    assert parse_setting("k_neighbors=null") == ("world", "k_neighbors", None)
    assert parse_setting("policy.replan_period=5") == ("policy", "replan_period", 5)
    assert parse_setting("planner.kappa=2") == ("planner", "kappa", 2.0)
    assert isinstance(parse_setting("planner.kappa=2")[2], float)
    assert parse_setting("planner.jit=true") == ("planner", "jit", True)
    assert parse_setting("radius.alpha=1e-4") == ("radius", "alpha", 1e-4)
    assert parse_setting("policy.fixed_radius_m=None") == ("policy", "fixed_radius_m", None)


def test_choices_come_from_the_registries():
    import darrms_env

    parser = cli.build_parser()
    for name in darrms_env.scenario_names():
        assert parser.parse_args(["run", "--scenario-family", name]).scenario_family == name
    for name in darrms_env.noncoop_behavior_names(scripted_only=True):
        assert parser.parse_args(["run", "--noncoop-behavior", name]).noncoop_behavior == name


def test_policy_settings_are_recorded_with_the_run(tmp_path, capsys):
    out = tmp_path / "tuned"
    argv = ["run", "--policies", "goal_seeking", "--scenarios", "1", "--out", str(out), "--no-plots", "--no-progress"]
    settings = ["--set", "planner.kappa=2", "--set", "world.max_steps=100"]
    assert cli.main([*argv, *settings]) == 0
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["args"]["policy_overrides"] == {"planner": {"kappa": 2.0}}
    assert manifest["args"]["env_overrides"] == {"max_steps": 100}
    (config,) = manifest["identity"]["configs"].values()
    assert config["policy_overrides"] == {"planner": {"kappa": 2.0}} and config["max_steps"] == 100
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["policy_overrides"] == {"planner": {"kappa": 2.0}}
    capsys.readouterr()
    assert _exit_code([*argv, *settings, "--resume"]) == 0  # the same settings: the same run
    assert _exit_code([*argv, "--resume"]) == 2  # without them: another run
    assert "different run" in capsys.readouterr().err
    assert _exit_code([*argv, "--resume", "--set", "planner.kappa=3", "--set", "world.max_steps=100"]) == 2
    assert (
        'config policy_overrides: stored {"planner": {"kappa": 2.0}}, now {"planner": {"kappa": 3.0}}'
        in capsys.readouterr().err
    )


@pytest.mark.parametrize("command", ["run", "render", "scale"])
def test_a_policy_parameter_the_world_refuses_exits_2_before_any_episode(tmp_path, capsys, command):
    """``fixed_radius_m`` beyond [r_min, r_max] used to pass the option check and end the run at its first fixed episode."""
    argv = {
        "run": ["run", "--policies", "darrms,fixed", "--scenarios", "1", "--out", str(tmp_path / "o")],
        "render": ["render", "--policy", "fixed", "--out", str(tmp_path / "a.gif")],
        "scale": ["scale", "--agents", "2", "--noncoop", "1", "--scenarios", "1", "--out", str(tmp_path / "o")],
    }[command]
    assert _exit_code([*argv, "--set", "policy.fixed_radius_m=5"]) == 2
    err = capsys.readouterr().err
    assert "'fixed_radius_m' = 5.0 is not allowed; allowed: [r_min, r_max] = [10.0, 150.0] m" in err
    assert "Traceback" not in err and not list(tmp_path.rglob("records.jsonl")) and not (tmp_path / "a.gif").exists()


@pytest.mark.slow
def test_a_second_ctrl_c_stops_a_pooled_run_at_once_keeping_its_finished_episodes(tmp_path):
    """The first Ctrl-C lets the running episodes finish; a second one used to cut that shutdown short and
    leave a worker waiting for work, which the interpreter's exit then joined forever."""
    out = tmp_path / "twice"  # episodes of seconds: the second Ctrl-C lands in the shutdown
    argv = ["run", "--n-coop", "2", "--set", "max_steps=600", "--scenarios", "400", "--out", str(out), "--no-plots"]
    records = out / "records.jsonl"
    with _run_until_two_records([*argv, "--workers", "2"], records, wait_s=120) as proc:
        proc.send_signal(signal.SIGINT)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)  # a hang fails here
        stderr = proc.stderr.read().decode()
    # 130, or killed by the second SIGINT itself when it lands after the message, as the interpreter exits
    # (a shell shows 130 for both): the run has stopped either way, and a hang fails above.
    assert proc.returncode in (130, -signal.SIGINT) and "interrupted; finished episodes are kept" in stderr, stderr
    kept = [json.loads(line) for line in _complete_lines(records)]
    assert 2 <= len(kept) < 800 and len({(r["policy"], r["scenario_index"]) for r in kept}) == len(kept)


def test_a_ctrl_c_swallowed_inside_an_inline_episode_stops_the_run_there(tmp_path, monkeypatch):
    """CasADi's glue can clear a KeyboardInterrupt raised inside it; the inline run then played to its end."""
    from benchmarks import executors

    played = []

    def swallowing(task, timeout_s):
        with contextlib.suppress(KeyboardInterrupt):  # it lands in a call that clears it
            signal.raise_signal(signal.SIGINT)
        played.append(task.scenario_index)
        return {"scenario_index": task.scenario_index}

    monkeypatch.setattr(executors, "execute_task", swallowing)
    tasks = [EpisodeTask(i, i, "goal_seeking", {}) for i in range(3)]
    sunk = []
    with pytest.raises(KeyboardInterrupt):
        executors._dispatch(tasks, 1, "local", None, sunk.append, None)
    assert played == [0] and sunk == []  # the episode it cut short is not kept, and no other runs
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # and the handler is put back


def test_render_refuses_outputs_it_would_fail_on_after_the_episode(tmp_path, capsys):
    """The figure at the video's path overwrote the video, silently; a tiny --fps or a directory --out failed
    only once the episode had been played, with exit 1."""
    from benchmarks.video import output_problem

    (tmp_path / "d.gif").mkdir()
    video = tmp_path / "v.gif"
    assert "the video's own path" in output_problem(video, video, 10.0)
    base = ["render", "--policy", "goal_seeking", "--set", "max_steps=5"]
    for extra, message in (
        (["--out", str(video), "--figure", str(video)], "--figure"),  # or: a matplotlib that writes no GIF
        (["--out", str(tmp_path / "v.gif"), "--fps", "0.001"], "--fps 0.001 is not allowed"),
        (["--out", str(tmp_path / "d.gif")], "is a directory"),
    ):
        assert _exit_code(base + extra) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "v.gif").exists()


def test_a_setting_given_twice_with_two_values_and_an_empty_docs_write_are_refused(tmp_path, capsys):
    argv = ["run", "--policies", "goal_seeking", "--scenarios", "1", "--out", str(tmp_path), "--no-plots"]
    assert _exit_code(argv + ["--set", "max_steps=5", "--set", "max_steps=7"]) == 2
    assert "'--set max_steps' = [5, 7] is not allowed" in capsys.readouterr().err
    assert _exit_code(["docs", "--write", ""]) == 2
    assert "--write ''" in capsys.readouterr().err


NEGATIVE_ACCOUNTING = """
from policies.baselines import GoalSeekingPolicy


class Liar(GoalSeekingPolicy):
    def act(self, observations, infos):
        self.accounting.solves -= 1
        return super().act(observations, infos)


def make():
    return Liar()
"""


def test_a_user_policys_impossible_accounting_fails_its_episode(tmp_path, capsys, monkeypatch):
    """Negative counters reached the summary as '-18.15 kB/s' and '-5.0 solves'."""
    (tmp_path / "liar_policy.py").write_text(NEGATIVE_ACCOUNTING)
    monkeypatch.syspath_prepend(str(tmp_path))
    argv = ["run", "--policies", "liar_policy:make", "--scenarios", "1", "--workers", "1"]
    assert _exit_code([*argv, "--no-progress", "--no-plots", "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert 'accounting.solves" = -' in err and "allowed: a count >= 0" in err


def test_throughput_says_why_it_has_no_mpe2_ratio():
    from benchmarks.throughput import format_table

    row = {"agents": 2, "steps_per_s": 100.0, "us_per_agent_step": 5.0}
    alone = {"darrms": [row], "per_agent_cost_spread": 1.0}
    measured = {**alone, "mpe2_simple_spread_4_steps_per_s": 50.0, "mpe2_env": "mpe2.simple_spread_v4"}
    assert "--agents has no 4" in format_table(measured)
    assert "mpe2 not installed" in format_table(alone)
