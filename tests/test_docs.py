"""The README's tables are the code's: regenerate with `darrms-bench docs --write README.md`."""

from pathlib import Path

from benchmarks import docs

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_generated_blocks_are_current():
    text = README.read_text()
    assert docs.render(text) == text, "README is stale: run `darrms-bench docs --write README.md`"
    for name in docs.blocks():
        assert f"<!-- BEGIN GENERATED: {name} -->" in text
