"""The README's variable tables are the FMUs' own model descriptions."""

from pathlib import Path

from fmu_src.docs import render, tables

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_variable_tables_match_the_fmus(fmu_dir: Path) -> None:
    text = README.read_text()
    assert render(text, tables(fmu_dir)) == text, (
        "README variable tables are stale: run `.venv/bin/python -m fmu_src.docs README.md`")
