"""Check a scenario against its FMUs and plan the calls at a communication point.

Everything here runs before any FMU is loaded: the model descriptions are read from the zip
archives. Errors name the instance and the variable, and say what would be valid.

The call order comes from the declared output dependencies: a graph whose nodes are the
connected outputs and inputs, with an edge output -> input for every connection and
input -> output inside an instance when the output depends on that input (direct
feedthrough; a missing `dependencies` attribute means "depends on every input", as FMI 2.0
says). A topological order of that graph is the sequence of get/set calls; a cycle is an
algebraic loop and is reported with its variables.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .errors import ScenarioError
from .fmu import FmuArchive
from .scenario import DECIMAL, INTEGER, RawValue, Scenario, Value

SETTABLE_CAUSALITIES = ("parameter", "input")


@dataclass
class InstancePlan:
    name: str
    archive: FmuArchive
    parameters: dict[str, Value]  # typed, validated
    outputs: list[str] = field(default_factory=list)  # Real outputs, in layout order
    inputs: list[str] = field(default_factory=list)  # Real inputs, in layout order
    connected_inputs: dict[str, tuple[str, str]] = field(default_factory=dict)

    @property
    def log_names(self) -> list[str]:
        """Names of the values array: outputs first, then inputs."""
        return self.outputs + self.inputs

    def variable(self, name: str) -> Any:
        return self.archive.variables[name]


@dataclass(frozen=True)
class Get:
    instance: str
    names: tuple[str, ...]


@dataclass(frozen=True)
class Set:
    instance: str
    names: tuple[str, ...]
    sources: tuple[tuple[str, str], ...]  # (instance, output) per input


@dataclass
class SystemPlan:
    instances: dict[str, InstancePlan]
    operations: list[Get | Set]
    observed: set[tuple[str, str]]

    def describe(self) -> str:
        parts = []
        for op in self.operations:
            verb = "get" if isinstance(op, Get) else "set"
            parts.append(f"{verb} {op.instance}.{{{', '.join(op.names)}}}")
        return "; ".join(parts) or "(no transfers)"


# the controller's inputs for reference_kind = "external" (controller_slave.EXTERNAL_INPUTS)
EXTERNAL_INPUTS = ("theta11_d", "theta21_d", "omega11_d", "omega21_d", "alpha11_d", "alpha21_d")


def unused_inputs(inst: Any) -> set[str]:
    """Inputs the instance ignores with its parameters: the external reference's unless
    reference_kind = 'external' (the master does not warn that nothing drives them)."""
    var = inst.archive.variables.get("reference_kind")
    if var is None:
        return set()
    kind = inst.parameters.get("reference_kind", var.start)
    return set() if kind == "external" else set(EXTERNAL_INPUTS) & set(inst.archive.variables)


# ---------------------------------------------------------------------------- typing of values
def coerce(instance: str, variable: Any, value: Value) -> Value:
    """Type a scenario or --set value against the variable's declared type."""
    where = f"{instance}.{variable.name}"
    kind = variable.type
    raw = isinstance(value, RawValue)
    typed = _typed(kind, value, raw)
    if typed is not None:
        return typed
    if kind not in _EXAMPLES:
        raise ScenarioError(f"{where}: variables of type {kind} are not supported by the master")
    if raw and kind in ("Real", "Integer", "Enumeration") and value.strip() and (
            value.strip()[0] in "+-.0123456789"):
        example = "1.5, -0.25 or 2e-3" if kind == "Real" else "3 or -2"
        raise ScenarioError(f"--set {where}={value}: {value!r} is not a plain decimal "
                            f"{'number' if kind == 'Real' else 'integer'}; {where} is a "
                            f"{kind}, give e.g. {example} (no underscores)")
    raise ScenarioError(f"{where} = {value!r}: type mismatch, {where} is a {kind}; give "
                        f"{_EXAMPLES[kind]}")


_EXAMPLES = {"Real": "a number", "Integer": "an integer", "Enumeration": "an integer",
             "Boolean": "true or false", "String": "a quoted string"}


def _typed(kind: str, value: Value, raw: bool) -> Value | None:
    """The value typed as `kind`, or None when it does not fit."""
    if raw:  # command-line text: plain decimal only (Python's float() also takes "0_1")
        if kind == "Real":
            return float(value) if DECIMAL.match(value.strip()) else None
        if kind in ("Integer", "Enumeration"):
            return int(value) if INTEGER.match(value.strip()) else None
    elif kind == "Real" and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    elif kind in ("Integer", "Enumeration") and isinstance(value, int) and not isinstance(
            value, bool):
        return int(value)
    if kind == "Boolean":
        if raw and value.lower() in ("true", "1", "false", "0"):
            return value.lower() in ("true", "1")
        return value if isinstance(value, bool) else None
    if kind == "String" and isinstance(value, str):
        return str(value)
    return None


def _a(word: str) -> str:
    return f"an {word}" if word[0] in "aeiou" else f"a {word}"


def _unknown_variable(spec_name: str, name: str, archive: FmuArchive, wanted: str) -> ScenarioError:
    import difflib

    close = difflib.get_close_matches(name, list(archive.variables), n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    return ScenarioError(f"{spec_name}.{name}: {archive.path.name} has no variable {name!r} "
                         f"(wanted {wanted}){hint}")


# ---------------------------------------------------------------------------- building the plan
def open_archives(scenario: Scenario) -> dict[str, FmuArchive]:
    """Read every FMU's model description (no extraction, nothing loaded)."""
    return {spec.name: FmuArchive.open(spec.fmu) for spec in scenario.instances}


def build_system(scenario: Scenario, archives: dict[str, FmuArchive],
                 observe_all: bool = True,
                 observed: set[tuple[str, str]] | None = None) -> SystemPlan:
    """Validate the scenario against the FMUs and plan the transfers."""
    plans: dict[str, InstancePlan] = {}
    for spec in scenario.instances:
        archive = archives[spec.name]
        typed: dict[str, Value] = {}
        for name, value in spec.parameters.items():
            var = archive.variables.get(name)
            if var is None:
                raise _unknown_variable(spec.name, name, archive, "a parameter")
            if var.causality not in SETTABLE_CAUSALITIES or var.variability == "constant" or (
                    var.initial == "calculated"):
                raise ScenarioError(
                    f"{spec.name}.{name} is {_a(var.causality)} ({var.variability}); only "
                    "parameters and inputs can be set"
                )
            typed[name] = coerce(spec.name, var, value)
        md = archive.model_description
        plan = InstancePlan(spec.name, archive, typed)
        plan.outputs = [v.name for v in md.modelVariables
                        if v.causality == "output" and v.type == "Real"]
        plan.inputs = [v.name for v in md.modelVariables
                       if v.causality == "input" and v.type == "Real"]
        plans[spec.name] = plan

    for c in scenario.connections:
        for inst in (c.source, c.target):
            if inst not in plans:
                raise ScenarioError(f"connection {c}: no instance named {inst!r}; the scenario "
                                    f"has {', '.join(plans)}")
        src = plans[c.source].archive.variables.get(c.output)
        dst = plans[c.target].archive.variables.get(c.input)
        if src is None:
            raise _unknown_variable(c.source, c.output, plans[c.source].archive, "an output")
        if dst is None:
            raise _unknown_variable(c.target, c.input, plans[c.target].archive, "an input")
        if src.causality != "output":
            raise ScenarioError(f"connection {c}: {c.source}.{c.output} is {_a(src.causality)}, "
                                "not an output; a connection goes from an output to an input")
        if dst.causality != "input":
            raise ScenarioError(f"connection {c}: {c.target}.{c.input} is {_a(dst.causality)}, "
                                "not an input; a connection goes from an output to an input")
        if src.type != "Real" or dst.type != "Real":
            raise ScenarioError(f"connection {c}: the master connects Real variables only "
                                f"({src.type} -> {dst.type})")
        if c.input in plans[c.target].connected_inputs:
            first = plans[c.target].connected_inputs[c.input]
            raise ScenarioError(f"connection {c}: {c.target}.{c.input} is already connected "
                                f"from {first[0]}.{first[1]}; an input takes one connection")
        if c.input in plans[c.target].parameters:
            raise ScenarioError(f"{c.target}.{c.input} is connected from {c.source}.{c.output} "
                                "and also set as a parameter; drop one of the two")
        plans[c.target].connected_inputs[c.input] = (c.source, c.output)

    wanted = set(observed or ())
    if observe_all:
        wanted |= {(p.name, o) for p in plans.values() for o in p.outputs}
    for inst, name in wanted:
        if inst not in plans or name not in plans[inst].outputs:
            raise ScenarioError(f"{inst}.{name} is not a Real output of the scenario's instances")
    operations = plan_operations(scenario, plans, wanted)
    # layout: outputs in the order they are read, then inputs in the order they are set
    for plan in plans.values():
        read = [n for op in operations if isinstance(op, Get) and op.instance == plan.name
                for n in op.names]
        plan.outputs = read + [n for n in plan.outputs if n not in read]
        written = [n for op in operations if isinstance(op, Set) and op.instance == plan.name
                   for n in op.names]
        unused = unused_inputs(plan)  # neither driven nor used: not in the values array
        plan.inputs = written + [n for n in plan.inputs if n not in written and n not in unused]
    return SystemPlan(plans, operations, wanted)


def output_dependencies(archive: FmuArchive) -> dict[str, list[str] | None]:
    """Output name -> the inputs it depends on directly (None: every input)."""
    deps: dict[str, list[str] | None] = {}
    for unknown in archive.model_description.outputs:
        d = unknown.dependencies
        deps[unknown.variable.name] = None if d is None else [
            v.name for v in d if v.causality == "input"]
    return deps


def plan_operations(scenario: Scenario, plans: dict[str, InstancePlan],
                    observed: set[tuple[str, str]]) -> list[Get | Set]:
    order = {name: i for i, name in enumerate(plans)}
    deps = {name: output_dependencies(p.archive) for name, p in plans.items()}

    def inputs_of(inst: str, output: str) -> list[str]:
        d = deps[inst].get(output)
        return list(plans[inst].inputs) if d is None else d

    # nodes: ("out", inst, var) for connected outputs, ("in", inst, var) for connected inputs
    nodes: set[tuple[str, str, str]] = set()
    edges: dict[tuple[str, str, str], set[tuple[str, str, str]]] = {}
    for c in scenario.connections:
        o, i = ("out", c.source, c.output), ("in", c.target, c.input)
        nodes |= {o, i}
        edges.setdefault(o, set()).add(i)
    for node in list(nodes):
        kind, inst, var = node
        if kind == "out":
            for name in inputs_of(inst, var):
                src = ("in", inst, name)
                if src in nodes:
                    edges.setdefault(src, set()).add(node)
    indegree = {n: 0 for n in nodes}
    for targets in edges.values():
        for t in targets:
            indegree[t] += 1

    def rank(n: tuple[str, str, str]) -> tuple:
        kind, inst, var = n
        names = plans[inst].outputs if kind == "out" else plans[inst].inputs
        return (order[inst], 0 if kind == "out" else 1, names.index(var))

    ready = sorted((n for n in nodes if indegree[n] == 0), key=rank)
    sequence: list[tuple[str, str, str]] = []
    current: tuple[str, str] | None = None
    while ready:
        same = [n for n in ready if (n[0], n[1]) == current]
        node = same[0] if same else ready[0]
        ready.remove(node)
        sequence.append(node)
        current = (node[0], node[1])
        for t in sorted(edges.get(node, ()), key=rank):
            indegree[t] -= 1
            if indegree[t] == 0:
                ready.append(t)
        ready.sort(key=rank)
    if len(sequence) < len(nodes):
        raise ScenarioError(_describe_loop([n for n in nodes if indegree[n] > 0], edges))

    operations: list[Get | Set] = []
    for kind, inst, var in sequence:
        last = operations[-1] if operations else None
        if kind == "out":
            if isinstance(last, Get) and last.instance == inst:
                operations[-1] = Get(inst, last.names + (var,))
            else:
                operations.append(Get(inst, (var,)))
        else:
            source = plans[inst].connected_inputs[var]
            if isinstance(last, Set) and last.instance == inst:
                operations[-1] = Set(inst, last.names + (var,), last.sources + (source,))
            else:
                operations.append(Set(inst, (var,), (source,)))

    # observed outputs that no connection needs: read them at the first get of their instance
    # that follows the setting of every input they depend on, else in a get at the end
    scheduled = {(op.instance, n) for op in operations if isinstance(op, Get) for n in op.names}
    for inst, plan in plans.items():
        for output in plan.outputs:
            if (inst, output) not in observed or (inst, output) in scheduled:
                continue
            needed = set(inputs_of(inst, output)) & set(plan.connected_inputs)
            last_set = max((i for i, op in enumerate(operations)
                            if isinstance(op, Set) and op.instance == inst
                            and needed & set(op.names)), default=-1)
            for i, op in enumerate(operations):
                if i > last_set and isinstance(op, Get) and op.instance == inst:
                    operations[i] = Get(inst, op.names + (output,))
                    break
            else:
                operations.append(Get(inst, (output,)))
            scheduled.add((inst, output))
    return operations


def _describe_loop(remaining: list[tuple[str, str, str]],
                   edges: dict[tuple[str, str, str], set[tuple[str, str, str]]]) -> str:
    """Find one cycle among the nodes Kahn's algorithm left and name its variables.

    Every node left has a predecessor that is also left, so walking predecessors must close
    a cycle."""
    left = set(remaining)
    preds: dict[tuple[str, str, str], list[tuple[str, str, str]]] = {}
    for src, targets in edges.items():
        for t in targets:
            if src in left and t in left:
                preds.setdefault(t, []).append(src)
    node = min(left)
    seen: dict[tuple[str, str, str], int] = {}
    walk: list[tuple[str, str, str]] = []
    while node not in seen:
        seen[node] = len(walk)
        walk.append(node)
        node = min(preds[node])
    cycle = list(reversed(walk[seen[node]:]))
    cycle.append(cycle[0])
    names = " -> ".join(f"{inst}.{var}" for _, inst, var in cycle)
    return (f"algebraic loop: {names}. Every output in it depends directly on an input in it "
            "(declared direct feedthrough); break the loop, e.g. with an FMU that has no direct "
            "feedthrough on one of these variables")
