"""``darrms-bench``: the project's command line."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


def _counts(option: str, low: int, high: int, why: str = "") -> Callable[[str], tuple[int, ...]]:
    """An argparse type: comma-separated integers, each in ``[low, high]``."""

    def parse(text: str) -> tuple[int, ...]:
        try:
            counts = tuple(int(t) for t in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{option} {text!r}: expected comma-separated integers, e.g. 4,16"
            ) from None
        if not counts or any(n < low or n > high for n in counts):
            raise argparse.ArgumentTypeError(f"{option} {text!r}: each count must lie in [{low}, {high}]{why}")
        return counts

    parse.__name__ = "counts"
    return parse


def _number(kind: type, low: float, strict: bool, allowed: str, high: float | None = None) -> Callable[[str], Any]:
    """An argparse type: a finite ``kind`` that is > ``low`` (``strict``) or >= ``low``, and <= ``high``."""

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {allowed}") from None
        if not math.isfinite(value) or value < low or (strict and value == low) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"{text!r}: expected {allowed}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


_positive_float = _number(float, 0.0, strict=True, allowed="a positive finite number")
_positive_int = _number(int, 1, strict=False, allowed="a positive integer")
_seed = _number(int, 0, strict=False, allowed="an integer >= 0")
_non_negative_int = _number(int, 0, strict=False, allowed="a non-negative integer")
DEFAULT_SCENARIOS = 20
# Throughput measures for rounds x seconds per env and agent count: bounded so a typo cannot run for ever.
_rounds = _number(int, 1, strict=False, allowed="an integer in [1, 1000]", high=1000)
_round_seconds = _number(float, 0.0, strict=True, allowed="a number of seconds in (0, 600]", high=600.0)
_timeout = _number(float, 0.0, strict=False, allowed="a number of seconds >= 0 (0: no timeout)")


def _non_empty(option: str, wanted: str) -> Callable[[str], str]:
    """An argparse type refusing an empty string, which would otherwise silently mean the default."""

    def parse(text: str) -> str:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"{option} is empty; give {wanted}")
        return text

    parse.__name__ = "str"
    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="darrms-bench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    tp = sub.add_parser("throughput", help="env-steps/s for several agent counts, against mpe2 when installed")
    tp.add_argument(
        "--agents",
        type=_counts("--agents", 2, 256, " (one agent of each world is the non-cooperative one)"),
        default=(4, 16, 64, 256),
        help="agent counts (default 4,16,64,256)",
    )
    tp.add_argument(
        "--rounds", type=_rounds, default=5, help="interleaved measurement rounds, at most 1000 (median taken)"
    )
    tp.add_argument("--seconds", type=_round_seconds, default=0.5, help="seconds per env per round, at most 600")
    tp.add_argument("--seed", type=_seed, default=0)
    tp.add_argument("--planner", action="store_true", help="also measure planner latency (solves, order of play)")
    tp.add_argument(
        "--batch",
        type=_counts("--batch", 1, 65536),
        nargs="?",
        const=(1, 64, 1024),
        default=(),
        help="also measure B batched worlds of 4 agents beside VMAS navigation (default 1,64,1024)",
    )
    tp.add_argument(
        "--collector", action="store_true", help="also measure a TorchRL collector: native env vs PettingZooWrapper"
    )
    docs = sub.add_parser("docs", help="print the generated README tables, or rewrite them in a file")
    docs.add_argument("--write", metavar="FILE", help="rewrite the generated blocks of FILE (e.g. README.md)")
    _add_run_parser(sub)
    _add_scale_parser(sub)
    _add_render_parser(sub)
    return parser


def _setting(text: str) -> tuple[str, str, Any]:
    from benchmarks.settings import parse_setting

    try:
        return parse_setting(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _policy_names(text: str) -> list[str]:
    names = [p.strip() for p in text.split(",")]
    if any(names) and not all(names):  # "fixed,,darrms": a name lost between commas, not silently dropped
        raise argparse.ArgumentTypeError(f"{text!r}: an empty name between commas; allowed: names, comma-separated")
    return [p for p in names if p]


def _int_list(name: str, low: int) -> Callable[[str], tuple[int, ...]]:
    """An argparse type: comma-separated integers >= ``low``."""

    def parse(text: str) -> tuple[int, ...]:
        try:
            values = tuple(int(t) for t in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: expected comma-separated integers") from None
        if any(v < low for v in values):
            raise argparse.ArgumentTypeError(f"{name} {text!r}: each value must be >= {low}")
        return values

    parse.__name__ = "list"
    return parse


def _add_world_options(p: argparse.ArgumentParser, default_family: str | None, counts: bool = True) -> None:
    from darrms_env import DarrmsConfig, noncoop_behavior_names, scenario_names

    world = DarrmsConfig()
    scripted = noncoop_behavior_names(scripted_only=True)
    learned = ", ".join(repr(b) for b in noncoop_behavior_names() if b not in scripted) or "no other"
    p.add_argument(
        "--scenario-family",
        choices=scenario_names(),
        default=default_family,
        help=f"scenario (default {default_family or world.scenario})",
    )
    p.add_argument(
        "--noncoop-behavior",
        choices=scripted,
        help=f"scripted non-cooperative behaviour (default {world.noncoop_behavior}); {learned} needs a learner, "
        "not a team policy",
    )
    if counts:
        p.add_argument("--n-coop", type=_positive_int, help=f"cooperative agents (default {world.n_coop})")
        p.add_argument(
            "--n-noncoop", type=_non_negative_int, help=f"non-cooperative agents (default {world.n_noncoop})"
        )
    p.add_argument(
        "--set",
        dest="settings",
        type=_setting,
        action="append",
        default=[],
        metavar="[SECTION.]KEY=VALUE",
        help="any parameter, repeatable: a world field (--set max_steps=600, or world.max_steps=600) or a "
        "policy one (--set policy.replan_period=5 --set planner.kappa=2 --set radius.alpha=1e-4)",
    )


def _add_run_parser(sub: argparse._SubParsersAction) -> None:
    from benchmarks.tasks import MAX_SCENARIOS  # imported already: main imports the user modules through it

    scenario_count = _number(
        int, 1, strict=False, allowed=f"a positive integer, at most {MAX_SCENARIOS}", high=MAX_SCENARIOS
    )
    run = sub.add_parser(
        "run",
        help="the paired benchmark: every policy on the same seeded scenarios",
        description="Run every policy on the same seeded scenarios, append one JSON record per episode to "
        "OUT/records.jsonl, then write OUT/summary.{md,csv,json} and plots. The first policy is the baseline.",
    )
    run.add_argument(
        "--scenarios",
        type=scenario_count,
        help=f"scenarios per policy (default {DEFAULT_SCENARIOS}; the paper ran 500; at most {MAX_SCENARIOS})",
    )
    run.add_argument(
        "--layouts",
        metavar="FILE",
        help="play your own starts and goals, one scenario per entry (instead of --scenarios): JSON, a list of "
        '{"starts": [[x, y] or [x, y, v, theta], ...], "goals": [[x, y], ...]}, or NPZ with arrays starts '
        "(S, n, 2|4) and goals (S, n, 2); n = n_coop + n_noncoop, cooperative agents first",
    )
    run.add_argument(
        "--policies",
        type=_policy_names,
        default="fixed,darrms",
        help="comma-separated policies, baseline first (default fixed,darrms); learned:PATH is a saved policy "
        "(policies.learned), package.module:factory one of your own",
    )
    _add_world_options(run, None)
    _add_execution_options(run)


def _add_execution_options(p: argparse.ArgumentParser) -> None:
    from benchmarks.executors import BACKENDS

    p.add_argument("--seed", type=_seed, default=0, help="base seed; scenario i gets derive_seed(seed, i)")
    p.add_argument("--workers", type=_positive_int, default=os.cpu_count() or 1, help="parallel episodes")
    p.add_argument("--backend", choices=BACKENDS, default="local", help="process pool or Ray")
    p.add_argument(
        "--address",
        type=_non_empty("--address", "a Ray address such as auto or HOST:PORT"),
        help="Ray cluster address, passed to ray.init (only with --backend ray)",
    )
    p.add_argument(
        "--out", type=_non_empty("--out", "a directory"), help="output directory (default runs/<UTC timestamp>)"
    )
    p.add_argument("--resume", action="store_true", help="finish the run in --out, skipping recorded episodes")
    p.add_argument(
        "--episode-timeout",
        type=_timeout,
        metavar="SECONDS",
        help="wall time after which an episode is stopped and recorded as timed out (default: 10 x max_steps x dt, "
        "at least 60 s; 0: none)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_scale_parser(sub: argparse._SubParsersAction) -> None:
    scale = sub.add_parser(
        "scale",
        help="the paired benchmark swept over the team size: one table and one plot against N",
        description="Run the paired benchmark at each team size N (one run directory OUT/n<N> each, resumable), "
        "the layouts grown with N so the density of starts stays the paper's; then write OUT/scale.{md,csv,json} "
        "and OUT/scale.png. The issue-8 bar: --agents 4,8,16,32 --noncoop 1,2,2,2 --scenarios 50,50,50,20.",
    )
    scale.add_argument(
        "--agents",
        type=_counts("--agents", 1, 256),
        default=(4, 8, 16, 32),
        help="cooperative team sizes N (default 4,8,16,32)",
    )
    scale.add_argument(
        "--noncoop",
        type=_int_list("--noncoop", 0),
        help="non-cooperative agents: one count, or one per N (default 1 below N = 8, else 2)",
    )
    scale.add_argument(
        "--scenarios",
        type=_int_list("--scenarios", 1),
        default=(10,),
        help="scenarios per policy: one count, or one per N (default 10)",
    )
    scale.add_argument(
        "--policies", type=_policy_names, default="fixed,darrms", help="baseline first (default fixed,darrms)"
    )
    _add_world_options(scale, None, counts=False)
    _add_execution_options(scale)


def _add_render_parser(sub: argparse._SubParsersAction) -> None:
    render = sub.add_parser(
        "render",
        help="a GIF/MP4 of one scenario and a trajectory figure like the paper's Fig. 3",
        description="Play one scenario with one policy; write the video (OUT) and a trajectory PNG.",
    )
    render.add_argument("--policy", required=True, help="policy name (see darrms-bench run --policies)")
    render.add_argument("--seed", type=_seed, default=0, help="episode seed, as in a record's 'seed' field")
    render.add_argument(
        "--scenario-index",
        type=_non_negative_int,
        help="treat --seed as a run's base seed and render its scenario I (the seed a benchmark used)",
    )
    _add_world_options(render, "symmetric")
    render.add_argument(
        "--out",
        required=True,
        type=_non_empty("--out", "a file name ending in .gif or .mp4"),
        help="FILE.gif or FILE.mp4",
    )
    render.add_argument("--figure", help="trajectory PNG (default: --out with .png)")
    render.add_argument("--fps", type=_positive_float, default=10.0, help="frames per second of the video")
    render.add_argument("--every", type=_positive_int, default=2, help="one frame every N steps (default 2)")


def _fail(command: str, message: str) -> int:
    print(f"darrms-bench {command}: error: {message}", file=sys.stderr)
    return 2


def _overrides(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The world's overrides (``--set`` and the named options) and the policies' by section.

    A named option and a ``--set`` of the same field must agree: which one
    would win is nothing a user should have to know.
    """
    from benchmarks.settings import group

    world, policy = group(args.settings)
    named = {
        ("scenario", "--scenario-family"): args.scenario_family,
        ("noncoop_behavior", "--noncoop-behavior"): args.noncoop_behavior,
        ("n_coop", "--n-coop"): getattr(args, "n_coop", None),
        ("n_noncoop", "--n-noncoop"): getattr(args, "n_noncoop", None),
    }
    for (name, option), value in named.items():
        if value is None:
            continue
        if name in world and world[name] != value:
            raise ValueError(f"--set {name}={world[name]} and {option} {value} disagree: give one of them")
        world[name] = value
    return world, policy


def _writable_dir_problem(path: Path) -> str | None:
    import tempfile

    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError as e:
        return f"--out {str(path)!r} is not a writable directory ({e.strerror or e})"
    return None


def _execution_problem(args: argparse.Namespace) -> str | None:
    if args.address and args.backend != "ray":
        return "--address is for --backend ray"
    if args.resume and not args.out:
        return "--resume needs --out DIR, the directory of the run to finish"
    return None


def _note_oversubscribed(command: str, args: argparse.Namespace) -> None:
    """Say when more episodes run at once than this machine has CPUs (a cluster, ``--address``, brings its own)."""
    cores = os.cpu_count() or 1
    if args.workers > cores and not args.address:
        print(
            f"darrms-bench {command}: note: --workers {args.workers} on {cores} CPUs; the episodes share them, "
            "so the CPU columns (planner CPU, team-decision CPU) read high",
            file=sys.stderr,
        )


def _out_dir(args: argparse.Namespace) -> Path:
    from datetime import datetime, timezone

    return Path(args.out or f"runs/{datetime.now(timezone.utc).strftime('%Y%m%d-%H%M%S')}")


def _argv(args: argparse.Namespace) -> list[str]:
    return list(sys.argv[1:]) if args.argv is None else list(args.argv)


def _run(args: argparse.Namespace) -> int:
    from benchmarks.tasks import make_tasks

    problem = _execution_problem(args)
    if problem:
        return _fail("run", problem)
    if args.layouts and args.scenarios is not None:
        return _fail("run", "--layouts plays one scenario per entry of its file; drop --scenarios")
    if args.layouts and args.scenario_family is not None:
        return _fail("run", "--layouts gives every start and goal, so --scenario-family would be ignored; drop it")
    try:
        env_overrides, policy_overrides = _overrides(args)
        layouts = _load_layouts(args.layouts, env_overrides)
        n_scenarios = len(layouts) if layouts is not None else args.scenarios or DEFAULT_SCENARIOS
        tasks = make_tasks(
            args.policies, n_scenarios, args.seed, env_overrides, policy_overrides=policy_overrides, layouts=layouts
        )
    except ValueError as e:
        return _fail("run", str(e))
    out = _out_dir(args)
    problem = _writable_dir_problem(out)
    if problem:
        return _fail("run", problem)
    run_info = {
        "argv": _argv(args),
        "policies": args.policies,
        "scenarios": n_scenarios,
        "layouts": args.layouts,
        "layouts_sha256": tasks[0].layouts_sha256,
        "seed": args.seed,
        "env_overrides": env_overrides,
        "policy_overrides": policy_overrides,
        "workers": args.workers,
        "backend": args.backend,
    }
    try:
        code, records = _execute(args, tasks, out, run_info)
        return code if code is not None else _report(records, args.policies, tasks[0], out, plots=not args.no_plots)
    except OSError as e:  # a full disk, a file-size limit, a directory removed under the run
        return _fail("run", _os_error_text(e))


def _os_error_text(e: OSError) -> str:
    where = f" {e.filename}" if e.filename else ""
    return f"cannot write{where}: {e.strerror or e}; finished episodes are kept, continue with --resume once fixed"


def _load_layouts(path: str | None, env_overrides: dict[str, Any]) -> list | None:
    from benchmarks.layouts import load_layouts
    from darrms_env import make_config

    return load_layouts(path, make_config(**env_overrides)) if path else None


def _execute(args: argparse.Namespace, tasks: list, out: Path, run_info: dict) -> tuple[int | None, list[dict]]:
    """The run's records, or the exit code it stopped with."""
    from benchmarks.executors import run_benchmark

    def go() -> list[dict]:
        return run_benchmark(
            tasks,
            out,
            workers=args.workers,
            backend=args.backend,
            address=args.address,
            resume=args.resume,
            progress=not args.no_progress,
            run_info=run_info,
            episode_timeout_s=args.episode_timeout,
        )

    _note_nothing_to_resume("run", out, args.resume)
    _note_oversubscribed("run", args)
    return _guarded("run", out, go)


def _note_nothing_to_resume(command: str, out: Path, resume: bool) -> None:
    """``--resume`` where no episode is recorded starts the run afresh, and says so: a mistyped ``--out``
    used to pass unnoticed."""
    from benchmarks.records import RECORDS_FILE

    if resume and not any(p.stat().st_size for p in out.rglob(RECORDS_FILE)):
        print(
            f"darrms-bench {command}: --resume: {out} holds no recorded episode; starting the run afresh",
            file=sys.stderr,
        )


def _guarded(command: str, out: Path, go: Callable[[], Any]) -> tuple[int | None, Any]:
    """``go()``'s result, or the exit code a run directory, backend, episode or Ctrl-C problem stops it with."""
    from benchmarks.executors import BackendUnavailable, EpisodeError
    from benchmarks.records import RunDirError

    try:
        return None, go()
    except (RunDirError, BackendUnavailable) as e:
        return _fail(command, str(e)), None
    except EpisodeError as e:
        print(f"darrms-bench {command}: {e}", file=sys.stderr)
        print(
            f"darrms-bench {command}: finished episodes are kept in {out}; fix the policy, then rerun with "
            f"--resume --out {out}",
            file=sys.stderr,
        )
        return 1, None
    except KeyboardInterrupt:
        print(
            f"darrms-bench {command}: interrupted; finished episodes are kept in {out}; continue with "
            f"--resume --out {out}",
            file=sys.stderr,
        )
        return 130, None


def _scale(args: argparse.Namespace) -> int:
    from benchmarks.scale import format_markdown, point_tasks, run_scale, scale_points

    problem = _execution_problem(args)
    if problem:
        return _fail("scale", problem)
    try:
        env_overrides, policy_overrides = _overrides(args)
        points = scale_points(args.agents, args.noncoop, args.scenarios)
        for point in points:  # every point checked before any episode runs
            point_tasks(point, args.policies, args.seed, env_overrides, policy_overrides)
    except ValueError as e:
        return _fail("scale", str(e))
    out = _out_dir(args)
    problem = _writable_dir_problem(out)
    if problem:
        return _fail("scale", problem)
    run_info = {  # the options a changed --resume names (a point's own size and count come with it)
        "argv": _argv(args),
        "policies": args.policies,
        "seed": args.seed,
        "env_overrides": env_overrides,
        "policy_overrides": policy_overrides,
        "workers": args.workers,
        "backend": args.backend,
    }

    def go() -> dict:
        return run_scale(
            points,
            args.policies,
            out,
            seed=args.seed,
            env_overrides=env_overrides,
            policy_overrides=policy_overrides,
            workers=args.workers,
            backend=args.backend,
            address=args.address,
            resume=args.resume,
            progress=not args.no_progress,
            plots=not args.no_plots,
            run_info=run_info,
            episode_timeout_s=args.episode_timeout,
        )

    _note_nothing_to_resume("scale", out, args.resume)
    _note_oversubscribed("scale", args)
    code, result = _guarded("scale", out, go)
    if code is not None:
        return code
    print(format_markdown(result))
    print(json.dumps({"files": result["files"], "points": result["points"]}))
    return 0


def _report(records: list[dict], names: list[str], task: Any, out: Path, plots: bool) -> int:
    from benchmarks.summary import format_markdown, key_ratios, summarize, timed_out, timed_out_counts, write_summary

    try:
        summary = summarize(records, names, config=task.settings)
    except (KeyError, TypeError, ValueError) as e:  # a resumed records file with a field of the wrong kind
        fields = [frozenset(r) for r in records if not timed_out(r)]  # a timed-out record has no metrics
        uneven = sorted(frozenset.union(*fields) - frozenset.intersection(*fields)) if fields else []
        why = (
            f"some records lack {uneven}: they were written with different metrics (a metric registered at run "
            "time reaches only an inline --workers 1 run; register it on import of a --policies module)"
            if uneven
            else "the records file is damaged"
        )
        return _fail("run", f"{out / 'records.jsonl'}: cannot summarise the records ({type(e).__name__}: {e}); {why}")
    paths = write_summary(summary, out)
    plot_paths: list[str] = []
    if plots:
        from benchmarks.plots import write_plots

        finished = [r for r in records if not timed_out(r)]
        plot_paths = [str(p) for p in write_plots(finished, out, names, task.config.collision_distance)]
    print(format_markdown(summary))
    failed = timed_out_counts(summary)
    if failed:
        print(f"darrms-bench run: episodes timed out (left out of the summary): {failed}", file=sys.stderr)
    final = {
        "summary": str(paths["json"]),
        "summary_md": str(paths["md"]),
        "records": str(out / "records.jsonl"),
        "plots": plot_paths,
        "n_scenarios": summary["n_scenarios"],
        "episodes": len(records),
        "baseline": names[0],
        "ratios": key_ratios(summary),
        "collisions": {p: s["collisions"] if s["episodes"] else None for p, s in summary["policies"].items()},
        **({"timed_out": failed} if failed else {}),
    }
    print(json.dumps(final))
    return 0


def _render(args: argparse.Namespace) -> int:
    from benchmarks.tasks import derive_seed, make_tasks
    from benchmarks.video import figure_problem, output_problem, render_scenario, video_problem

    problem = video_problem(args.out) or (figure_problem(args.figure) if args.figure else None)
    if problem:
        return _fail("render", problem)
    try:
        env_overrides, policy_overrides = _overrides(args)
        cfg = make_tasks([args.policy], 1, args.seed, env_overrides, policy_overrides=policy_overrides)[0].config
    except ValueError as e:
        return _fail("render", str(e))
    index = args.scenario_index
    seed = derive_seed(args.seed, index) if index is not None else args.seed
    out = Path(args.out)
    figure = Path(args.figure) if args.figure else out.with_suffix(".png")
    for target in {out.parent, figure.parent}:
        problem = _writable_dir_problem(target)
        if problem:
            return _fail("render", problem.replace("--out", "output"))
    problem = output_problem(out, figure, args.fps)
    if problem:  # asked now: found when the episode ended, they cost it (or the figure overwrote the video)
        return _fail("render", problem)
    try:
        result = render_scenario(
            args.policy,
            seed,
            out,
            env_overrides,
            policy_overrides=policy_overrides,
            scenario_index=index or 0,
            fps=args.fps,
            every=args.every,
            figure_path=figure,
        )
    except Exception as e:  # noqa: BLE001 - a user policy may raise anything mid-episode; run reports it alike
        print(
            f"darrms-bench render: the episode of {args.policy!r}, seed {seed} failed: {type(e).__name__}: {e}",
            file=sys.stderr,
        )
        return 1
    rec = result["record"]
    print(
        f"{args.policy} on {cfg.scenario}, seed {seed}: {rec['arrived']}/{rec['n_coop']} arrived, "
        f"{rec['collisions']} collisions, {rec['sim_time_s']:.1f} s simulated; "
        f"{result['frames']} frames -> {out}; trajectories -> {figure}"
    )
    summary = {k: rec[k] for k in ("policy", "seed", "scenario", "arrived", "collisions", "success", "steps")}
    print(json.dumps({"video": str(out), "figure": str(figure), "frames": result["frames"], **summary}))
    return 0


def _docs(args: argparse.Namespace) -> int:
    from benchmarks import docs

    if args.write is not None and not args.write.strip():
        return _fail("docs", "--write '': give the file to rewrite (e.g. README.md), or leave --write out to print")
    if args.write:
        try:
            changed = docs.write(Path(args.write))
        except (OSError, UnicodeDecodeError) as e:
            reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
            return _fail("docs", f"--write {args.write!r}: cannot rewrite it ({reason}); give an existing text file")
        except ValueError as e:  # an unknown generated block
            return _fail("docs", f"--write {args.write!r}: {e}")
        print(f"{args.write}: {'updated' if changed else 'already current'}")
    else:
        for name, text in docs.blocks().items():
            print(f"## {name}\n\n{text}\n")
    return 0


def _throughput(args: argparse.Namespace) -> int:
    from benchmarks.throughput import format_table, run_throughput

    result = run_throughput(
        args.agents, rounds=args.rounds, seconds_per_round=args.seconds, seed=args.seed, batch_sizes=args.batch
    )
    print(format_table(result))
    if args.collector:
        from benchmarks.throughput import collector_rates

        result["collector"] = collector_rates()
        print(f"\nTorchRL collector: {result['collector']}")
    if args.planner:
        from benchmarks.planner_latency import format_table as planner_table
        from benchmarks.planner_latency import run_planner_latency

        result["planner"] = run_planner_latency(repeats=max(5, args.rounds * 4), seed=args.seed)
        print()
        print(planner_table(result["planner"]))
    print(json.dumps(result))
    return 0


def _import_user_modules(argv: Sequence[str]) -> None:
    """Import the modules ``--policies``/``--policy`` name as ``module:factory`` before the parser is built,
    so the scenarios and behaviours they register on import are choices of ``--scenario-family`` and
    ``--noncoop-behavior`` (:func:`benchmarks.tasks.import_early`; its failures reach the policy check)."""
    from benchmarks.tasks import import_early

    names = []
    for i, arg in enumerate(argv):
        flag, eq, value = arg.partition("=")
        if flag in ("--policies", "--policy"):
            value = value if eq else (argv[i + 1] if i + 1 < len(argv) else "")
            names += [name.strip() for name in value.split(",")]
    import_early(names)


def main(argv: Sequence[str] | None = None) -> int:
    _import_user_modules(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = None if argv is None else list(argv)
    handlers = {"throughput": _throughput, "docs": _docs, "run": _run, "scale": _scale, "render": _render}
    return handlers[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
