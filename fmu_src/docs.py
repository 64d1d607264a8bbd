"""The variable tables of docs/fmus.md, generated from the FMUs' model descriptions
(never typed by hand).

`python -m fmu_src.docs [docs/fmus.md]` rebuilds the FMUs in a temporary folder and rewrites the
blocks between `<!-- BEGIN <model> variables -->` and `<!-- END <model> variables -->`.
tests/test_readme.py fails when that page and the FMUs disagree.
"""

from __future__ import annotations

import re
import sys
import tempfile
from pathlib import Path

from fmpy import read_model_description

from fmu_src.build import build_fmus

ORDER = {"input": 0, "output": 1, "parameter": 2}


def variable_table(fmu: Path) -> str:
    md = read_model_description(str(fmu))
    deps = {u.variable.name: [d.name for d in u.dependencies] for u in md.outputs}
    lines = ["| name | causality | variability | unit | start | depends on | description |",
             "|---|---|---|---|---|---|---|"]
    for v in sorted(md.modelVariables, key=lambda v: ORDER.get(v.causality, 3)):
        description = (v.description or "").replace("|", "\\|")
        dep = ", ".join(deps[v.name]) if v.name in deps else ""
        if v.causality == "output" and not dep:
            dep = "(none)"
        lines.append(f"| `{v.name}` | {v.causality} | {v.variability} | {v.unit or ''} | "
                     f"{v.start if v.start is not None else ''} | {dep} | {description} |")
    return "\n".join(lines)


def tables(fmu_dir: Path) -> dict[str, str]:
    return {p.stem: variable_table(p) for p in sorted(fmu_dir.glob("*.fmu"))}


def render(readme: str, blocks: dict[str, str]) -> str:
    for model, table in blocks.items():
        pattern = re.compile(
            rf"(<!-- BEGIN {model} variables -->\n)(?:.*?\n)?(<!-- END {model} variables -->)",
            re.DOTALL)
        if not pattern.search(readme):
            raise ValueError(f"the page has no variable block for {model}")
        readme = pattern.sub(lambda m, t=table: m.group(1) + t + "\n" + m.group(2), readme)
    return readme


def main(argv: list[str]) -> int:
    readme = Path(argv[0] if argv else "docs/fmus.md")
    with tempfile.TemporaryDirectory() as tmp:
        build_fmus(Path(tmp))
        readme.write_text(render(readme.read_text(), tables(Path(tmp))))
    print(f"updated the variable tables in {readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
