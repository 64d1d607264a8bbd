"""The layers import downwards only (docs/layers.md): an AST scan of every module under
fmu_src/, design/ and cosim/, with the imports inside functions as well as those at the top.

From the bottom: the robot and its model (fmu_src/model, fmu_src/robot); the FMU back-ends
(the rest of fmu_src); the design stage (design/) and the master (cosim/), side by side, neither
importing the other; the pipeline (cosim/pipeline/), which chains them; the command line
(cosim/cli.py, design/cli.py) on top. A module may import its own layer and the layers below,
never one above; the design stage and the master are one level but two layers.

Not seen: imports whose module name is computed (fmu_src/fmi_glue.py's
`importlib.import_module(f"{package}.{name}")` loads the model inside an FMU).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fmu_src", "design", "cosim")
# (rank, name): a module may import a layer of lower rank, or its own layer
BOTTOM, BACKENDS, STAGE, PIPELINE, TOP = 0, 1, 2, 3, 4
COMMAND_LINE = ("cosim.cli", "design.cli")


def layer(module: str) -> tuple[int, str]:
    """The layer of a project module (dotted name)."""
    if module in COMMAND_LINE:
        return TOP, "command line"
    if module == "cosim.pipeline" or module.startswith("cosim.pipeline."):
        return PIPELINE, "pipeline"
    top = module.split(".")[0]
    if top == "design":
        return STAGE, "design stage"
    if top == "cosim":
        return STAGE, "master"
    if module.split(".")[:2] in (["fmu_src", "model"], ["fmu_src", "robot"]):
        return BOTTOM, "robot and model"
    return BACKENDS, "FMU back-ends"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported(tree: ast.AST, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, module) for every import in the tree, at any depth (functions, try, if),
    relative imports made absolute; `from P import N` gives P, and P.N if that is a module
    (`from cosim import cli`); `importlib.import_module("literal")` counts too."""
    package = module if is_package else module.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                base = ".".join(p for p in (base, node.module) if p)
            else:
                base = node.module or ""
            found.append((node.lineno, base))
            found += [(node.lineno, f"{base}.{alias.name}") for alias in node.names
                      if f"{base}.{alias.name}" in MODULES]
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and (getattr(node.func, "attr", None) == "import_module"
                   or getattr(node.func, "id", None) == "import_module")):
            found.append((node.lineno, node.args[0].value))
    return sorted(found)


def project_modules() -> list[tuple[str, Path]]:
    return [(module_name(p), p) for package in PACKAGES
            for p in sorted((ROOT / package).rglob("*.py"))]


MODULES = {module for module, _ in project_modules()}


def upward_imports(source: str, module: str, is_package: bool = False) -> list[str]:
    """What `module` (with this source) imports against the rule, one line each."""
    rank, name = layer(module)
    bad = []
    for line, target in imported(ast.parse(source), module, is_package):
        if target.split(".")[0] not in PACKAGES:
            continue  # the standard library, numpy, ...
        t_rank, t_name = layer(target)
        if t_rank > rank or (t_rank == rank and t_name != name):
            bad.append(f"{module}:{line} ({name}) imports {target} ({t_name})")
    return bad


def test_every_import_runs_downwards() -> None:
    bad = []
    for module, path in project_modules():
        bad += upward_imports(path.read_text(), module, path.name == "__init__.py")
    assert not bad, "imports against the layers (docs/layers.md):\n" + "\n".join(bad)


def test_the_scan_sees_every_kind_of_import() -> None:
    """The scan is not vacuous: an import inside a function, a relative one, one in a try or
    under TYPE_CHECKING, `from P import module` and a literal import_module are all seen."""
    source = '''
import numpy
from typing import TYPE_CHECKING
if TYPE_CHECKING:
    from cosim.execution import Execution
def f():
    from ..cosim import runner
    try:
        import cosim.pipeline.designed_fmus as d
    except ImportError:
        pass
    from cosim import cli
    importlib.import_module("cosim.sweep")
'''
    bad = upward_imports(source, "design.robust_design")
    assert [b.split(" imports ")[1] for b in bad] == [
        "cosim.execution (master)", "cosim (master)", "cosim.runner (master)",
        "cosim.pipeline.designed_fmus (pipeline)", "cosim (master)", "cosim.cli (command line)",
        "cosim.sweep (master)"]
    assert upward_imports("from .command import run_design\n", "design.cli") == []
    assert upward_imports("from . import cli\n", "cosim", is_package=True) == [
        "cosim:1 (master) imports cosim.cli (command line)"]
    # the bottom imports no back-end; a back-end imports the bottom
    assert upward_imports("from fmu_src.build import KINDS\n", "fmu_src.robot.model")
    assert not upward_imports("from fmu_src.model import parameters\n", "fmu_src.native.build")


def test_every_layer_has_modules_and_the_anchors_are_where_the_docs_say() -> None:
    layers = {layer(m)[1]: [] for m, _ in project_modules()}
    for module, _ in project_modules():
        layers[layer(module)[1]].append(module)
    assert set(layers) == {"robot and model", "FMU back-ends", "design stage", "master",
                           "pipeline", "command line"}
    assert sorted(layers["command line"]) == ["cosim.cli", "design.cli"]
    assert {"cosim.pipeline.designed_fmus", "cosim.pipeline.robust_vertices"} <= set(
        layers["pipeline"])
    assert "fmu_src.archive" in layers["FMU back-ends"]
    assert {"design.vertex_runs", "design.command"} <= set(layers["design stage"])
    assert "cosim.cache" in layers["master"]
    assert "fmu_src.robot.model" in layers["robot and model"]
