"""The variable tables of docs/fmus.md are the FMUs' own model descriptions."""

from pathlib import Path

from fmu_src.docs import render, tables

FMU_DOC = Path(__file__).resolve().parents[1] / "docs" / "fmus.md"


def test_the_documented_variable_tables_match_the_fmus(fmu_dir: Path) -> None:
    text = FMU_DOC.read_text()
    assert render(text, tables(fmu_dir)) == text, (
        "docs/fmus.md variable tables are stale: run `.venv/bin/python -m fmu_src.docs`")
