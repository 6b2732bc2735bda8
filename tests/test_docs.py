"""The README's tables are the code's: regenerate with `darrms-bench docs --write README.md`."""

from pathlib import Path

from benchmarks import docs

README = Path(__file__).resolve().parents[1] / "README.md"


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


def test_docs_write_to_a_missing_file_a_directory_or_binary_exits_2(tmp_path, capsys):
    from benchmarks import cli

    binary = tmp_path / "binary.md"
    binary.write_bytes(b"\xff\xfe\x00")
    for target, reason in [(tmp_path / "missing.md", "No such file"), (tmp_path, "Is a directory"), (binary, "utf-8")]:
        assert cli.main(["docs", "--write", str(target)]) == 2
        err = capsys.readouterr().err
        assert f"--write {str(target)!r}" in err and reason in err and "Traceback" not in err
