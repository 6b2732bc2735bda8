"""The README is the code's: its tables are generated, and its code blocks run as written.

Regenerate the tables with `darrms-bench docs --write README.md`. Every
```python block runs on its own, in a fresh interpreter in an empty
directory, as a user who copies it would run it; a block needing an optional
stack (torch, stable-baselines3, SuperSuit, TorchRL, Ray, ...) skips when that
stack is missing. Blocks must be small enough to run in CI: the README keeps
them small, the test does not shorten them. Every `darrms-bench` command of a
```bash block must parse, and a `run` must pass the checks made before any
episode starts.
"""

from __future__ import annotations

import ast
import importlib.util
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import docs

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BLOCK_TIMEOUT_S = 180
OPTIONAL_STACKS = ("torch", "stable_baselines3", "supersuit", "torchrl", "ray", "benchmarl", "vmas", "mpe2")
"""Modules a block may need without importing them by name (``base_class="stable_baselines3"``)."""
KNOWN_BROKEN: dict[str, str] = {}
"""Blocks that do not run as written yet, by first line, and why: strict xfails, so a fixed README fails
here until its entry is removed (the fixes are in the lead's hands: only the lead edits README.md)."""


def _blocks(lang: str) -> list[tuple[int, str]]:
    """``(line number, code)`` of every fenced block of ``lang`` in the README."""
    found, lines = [], README.read_text().splitlines()
    start = None
    for n, line in enumerate(lines, 1):
        if start is None and line.strip() == f"```{lang}":
            start = n
        elif start is not None and line.strip() == "```":
            found.append((start, "\n".join(lines[start : n - 1]) + "\n"))
            start = None
    return found


def _needs(code: str) -> list[str]:
    """The optional top-level modules a block imports or names, and are missing here."""
    try:
        tree = ast.parse(code)
    except SyntaxError:  # not a program: the run reports it
        return []
    imported = {a.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import) for a in node.names}
    imported |= {
        (node.module or "").split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and node.level == 0
    }
    named = {m for m in OPTIONAL_STACKS if re.search(rf"\b{m}\b", code)}
    return sorted(m for m in imported | named if m and importlib.util.find_spec(m) is None)


def _python_cases() -> list:
    cases = []
    for line, code in _blocks("python"):
        first = code.splitlines()[0].strip()
        marks = [pytest.mark.xfail(strict=True, reason=KNOWN_BROKEN[first])] if first in KNOWN_BROKEN else []
        cases.append(pytest.param(code, id=f"README.md:{line}", marks=marks))
    return cases


def test_the_readme_has_python_blocks_and_every_known_broken_one_still_exists():
    firsts = {code.splitlines()[0].strip() for _, code in _blocks("python")}
    assert len(firsts) >= 4
    assert set(KNOWN_BROKEN) <= firsts, "a KNOWN_BROKEN entry names no block any more: remove it"


@pytest.mark.parametrize("code", _python_cases())
def test_readme_python_block_runs_as_written(code, tmp_path):
    missing = _needs(code)
    if missing:
        pytest.skip(f"needs {', '.join(missing)}")
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    try:
        done = subprocess.run(
            [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=BLOCK_TIMEOUT_S
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"the block ran over {BLOCK_TIMEOUT_S} s: the README must keep it small enough for CI")
    assert done.returncode == 0, f"the block failed:\n{code}\n--- stderr ---\n{done.stderr[-3000:]}"


def _bench_commands() -> list[tuple[int, list[str]]]:
    """``darrms-bench`` argument lists in the README's bash blocks (chains and continuations split)."""
    commands = []
    for line, code in _blocks("bash"):
        for part in re.split(r"&&|;|\|\||\n", code.replace("\\\n", " ")):
            words = shlex.split(part, comments=True)
            if words[:1] == ["darrms-bench"]:
                commands.append((line, words[1:]))
    return commands


def test_readme_bench_commands_parse_and_pass_the_checks_before_any_episode(capsys):
    from benchmarks import cli
    from benchmarks.tasks import make_tasks

    commands = _bench_commands()
    assert commands, "the README shows no darrms-bench command"
    for line, argv in commands:
        try:
            args = cli.build_parser().parse_args(argv)
        except SystemExit:
            pytest.fail(f"README.md:{line}: darrms-bench {shlex.join(argv)} does not parse: {capsys.readouterr().err}")
        if args.command == "run" and not args.layouts:
            world, policy = cli._overrides(args)
            make_tasks(
                args.policies, args.scenarios or cli.DEFAULT_SCENARIOS, args.seed, world, policy_overrides=policy
            )


def test_readme_generated_blocks_are_current():
    text = README.read_text()
    assert docs.render(text) == text, "README is stale: run `darrms-bench docs --write README.md`"
    for name in docs.blocks():
        assert f"<!-- BEGIN GENERATED: {name} -->" in text


def _registering_examples() -> list[str]:
    """The Extending section's Python blocks that register something: complete programs, meant to be copied."""
    section = README.read_text().split("## Extending", 1)[1].split("\n## ", 1)[0]
    blocks = [b.split("\n", 1)[1] for b in section.split("```")[1::2] if b.startswith("python\n")]
    return [b for b in blocks if "darrms_env.register_" in b]


def test_readme_extending_examples_run_as_written():
    import darrms_env

    examples = _registering_examples()
    assert len(examples) == 2, "the Extending section lost its scenario or behaviour example"
    namespace: dict = {}
    try:
        for code in examples:
            exec(code, namespace)  # noqa: S102 - the README's own code, as a user copies it
        env = darrms_env.parallel_env(scenario="line_swap", noncoop_behavior="parked")
        _, infos = env.reset(seed=0)
        assert infos["coop_0"]["x"] == -100.0
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
        assert obs
    finally:
        if "line_swap" in darrms_env.scenario_names():
            darrms_env.unregister_scenario("line_swap")
        if "parked" in darrms_env.noncoop_behavior_names():
            darrms_env.unregister_noncoop_behavior("parked")


def test_docs_write_to_a_missing_file_a_directory_binary_or_one_without_blocks_exits_2(tmp_path, capsys):
    from benchmarks import cli

    binary = tmp_path / "binary.md"
    binary.write_bytes(b"\xff\xfe\x00")
    plain = tmp_path / "plain.md"
    plain.write_text("hello\n")  # no generated block: not "already current"
    cases = [(tmp_path / "missing.md", "No such file"), (tmp_path, "Is a directory"), (binary, "utf-8")]
    for target, reason in [*cases, (plain, "it has no generated block")]:
        assert cli.main(["docs", "--write", str(target)]) == 2
        err = capsys.readouterr().err
        assert f"--write {str(target)!r}" in err and reason in err and "Traceback" not in err
