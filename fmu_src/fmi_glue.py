"""FMI glue shared by the slaves: variable declaration with units, an honest model description.

pythonfmu 0.7.0 writes no units, lists every output as depending on every input (FMI's
reading of a missing `dependencies` attribute, which makes masters see a false algebraic
loop) and writes no InitialUnknowns. `ModelSlave.to_xml` fixes all three at build time, from
what each slave declares: units on every Real, `OUTPUT_DEPENDENCIES` for the direct
feedthrough, and every output as an initial unknown.

Error policy. pythonfmu's C layer maps every Python exception to fmi2Fatal, after which FMI
forbids every call (and pythonfmu 0.7.0 crashed the host on the next one), and can return
nothing but fmi2OK otherwise. So no exception leaves the FMI entry points of `ModelSlave`: a
call the slave refuses (out of order, an unknown or wrong-type value reference, an output
set, a bad set-up, a failure of the model) logs its cause at status Error and returns a
harmless value, and the build's guard in front of pythonfmu's wrapper (wrapper_guard.c)
turns "returned, but logged an Error" into fmi2Error, as the native FMUs return. A failed
`do_step` logs the cause at status Error, leaves the state at the start of the step and
returns False (fmi2Discard); the master may retry or stop. The lifecycle is FMI 2.0's state
machine, with the native FMUs' masks and messages (c/fmi2_glue.c, c/messages.h).
"""

from __future__ import annotations

import hashlib
import importlib
import math
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Initial, Fmi2Status

# FMI 2.0 co-simulation states, and the states each call is allowed in (c/fmi2_glue.c)
INSTANTIATED = "instantiated"
INITIALIZATION_MODE = "initialization mode"
STEP_COMPLETE = "step complete"
TERMINATED = "terminated"
ALLOWED = {
    "fmi2SetupExperiment": (INSTANTIATED,),
    "fmi2EnterInitializationMode": (INSTANTIATED,),
    "fmi2ExitInitializationMode": (INITIALIZATION_MODE,),
    "fmi2DoStep": (STEP_COMPLETE,),
    "fmi2Terminate": (INITIALIZATION_MODE, STEP_COMPLETE),
    "set": (INSTANTIATED, INITIALIZATION_MODE, STEP_COMPLETE),
    "get": (INSTANTIATED, INITIALIZATION_MODE, STEP_COMPLETE, TERMINATED),
}
# what a refused call hands back to pythonfmu's C layer (which needs one value per reference)
REFUSED_VALUE = {"Real": float("nan"), "Integer": 0, "Boolean": False, "String": ""}


def own_module(package: str, name: str, slave_file: str) -> ModuleType:
    """Import `package.name`, refusing a copy that is not bundled with this slave.

    pythonfmu puts every FMU's resources folder on one shared sys.path and imports by name,
    so two FMUs bundling a module of the same name would silently share whichever copy was
    imported first. The build names the bundled package after a hash of its sources
    (fivebar_bundle_<hash>) and writes that name into the slave; this checks the result
    against the copy next to the slave file the namespace names, i.e. the copy of the FMU
    that first imported this slave module in the process (see the comment below).
    """
    module = importlib.import_module(f"{package}.{name}")
    if package == "fmu_src":  # running from the source tree, not inside an FMU
        return module
    slave = Path(slave_file).resolve()
    if not slave.is_file():
        # pythonfmu 0.7.0 re-executes the slave's source at every fmi2Instantiate in the
        # namespace of its first import, whose __file__ names the first extraction; a host
        # may have deleted that since (fmpy's simulate_fmu does after each run). The module
        # name carries the hash of the sources, and they were checked at that first import.
        return module
    own_copy = slave.parent / package / (name.replace(".", "/") + ".py")
    imported = getattr(module, "__bundle_sha256__", None)
    if imported is None:  # digest of what was imported, taken while its file exists
        imported = module.__bundle_sha256__ = _sha256(Path(module.__file__))
    if not own_copy.is_file() or imported != _sha256(own_copy):
        raise ImportError(
            f"{package}.{name} was imported from {module.__file__}, which differs from the "
            f"copy bundled with this slave, {own_copy}; load the two FMUs into separate "
            "processes"
        )
    return module


def _text(value: Any) -> str:
    if not isinstance(value, str):
        raise TypeError(f"a String value must be text, not {type(value).__name__}")
    return value


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class ModelSlave(Fmi2Slave):
    """A pythonfmu slave whose variables all carry a unit and a description."""

    # output name -> names of the inputs it depends on directly (absent: no feedthrough)
    OUTPUT_DEPENDENCIES: dict[str, tuple[str, ...]] = {}

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.values: dict[str, Any] = {}  # inputs and parameters, by FMI name
        self._units: dict[str, str] = {}
        self.initialised = False  # set by exit_initialization_mode; reset re-creates us
        self.state = INSTANTIATED

    # ------------------------------------------------------------------ variable access
    def value_getter(self, name: str) -> Callable[[], Any]:
        return lambda: self.values[name]

    def value_setter(self, name: str, on_change: Callable[[], None]) -> Callable[[Any], None]:
        """Store into self.values and tell the slave what the change invalidates."""
        def set_value(value: Any) -> None:
            self.values[name] = value
            on_change()
        return set_value

    def parameter_setter(self, name: str, on_change: Callable[[], None],
                         tunable: bool = False) -> Callable[[Any], None]:
        """A setter for a parameter: a fixed one is refused once initialised (FMI 2.0 allows
        it only before; silently rebuilding the start from it would rewind the state).

        The refusal is logged at status Error and the value is not applied, but the setter
        does not raise: pythonfmu 0.7.0 turns any exception into fmi2Fatal, after which FMI
        forbids every further call on the instance (a host that went on crashed), whereas
        the refused value changes nothing. The native FMUs return fmi2Error here."""
        def set_parameter(value: Any) -> None:
            if self.initialised and not tunable:
                self.log_error(f"{self.instance_name}: parameter {name} is fixed and cannot be "
                               "set after initialisation; set it before "
                               "fmi2ExitInitializationMode (or reset the instance)")
                return
            self.values[name] = value
            on_change()
        return set_parameter

    def output_getter(self, name: str) -> Callable[[], float]:
        return lambda: self.real_values()[0][name]

    # ------------------------------------------------------------------ declaration
    def declare_real(
        self,
        name: str,
        causality: Fmi2Causality,
        unit: str,
        description: str,
        getter: Callable[[], float],
        setter: Callable[[float], None] | None = None,
        variability: Fmi2Variability | None = None,
    ) -> None:
        if causality in (Fmi2Causality.parameter, Fmi2Causality.input):
            initial = Fmi2Initial.exact if causality == Fmi2Causality.parameter else None
        else:
            initial = None
        self.register_variable(
            Real(name, causality=causality, description=f"{description} [{unit}]",
                 variability=variability or (Fmi2Variability.fixed
                                             if causality == Fmi2Causality.parameter
                                             else Fmi2Variability.continuous),
                 initial=initial, getter=getter, setter=setter),
            nested=False,
        )
        self._units[name] = unit

    def declare_input(self, name: str, unit: str, description: str) -> None:
        self.declare_real(name, Fmi2Causality.input, unit, description,
                          getter=self.value_getter(name),
                          setter=self.value_setter(name, self._input_changed))

    def declare_output(self, name: str, unit: str, description: str) -> None:
        self.declare_real(name, Fmi2Causality.output, unit, description,
                          getter=self.output_getter(name))

    def declare_parameter(self, name: str, unit: str, description: str,
                          tunable: bool = False) -> None:
        self.declare_real(name, Fmi2Causality.parameter, unit, description,
                          getter=self.value_getter(name),
                          setter=self.parameter_setter(name, self._parameter_changed, tunable),
                          variability=Fmi2Variability.tunable if tunable else None)

    def declare_string_parameter(self, name: str, description: str) -> None:
        self.register_variable(
            String(name, causality=Fmi2Causality.parameter, description=description,
                   variability=Fmi2Variability.fixed, initial=Fmi2Initial.exact,
                   getter=self.value_getter(name),
                   setter=self.parameter_setter(name, self._parameter_changed)),
            nested=False,
        )

    # what a set invalidates: the declare_* setters above call these (slaves override)
    def _input_changed(self) -> None:
        """An input was set (nothing to drop without direct feedthrough)."""

    def _parameter_changed(self) -> None:
        """A parameter was set: drop whatever was built from the parameters."""

    # ------------------------------------------------------------------ fast access
    # pythonfmu's get_real/set_real check every variable's type and call one Python closure
    # per variable; a master reads every output at every step, so the slaves read whole
    # dictionaries instead. Names are resolved once, per value reference.
    def real_values(self) -> tuple[dict[str, float], ...]:
        """Dictionaries holding the current value of every Real, by name (slaves override)."""
        raise NotImplementedError

    def _read_reals(self, picked: list[str]) -> list[float]:
        sources = self.real_values()
        if len(sources) == 1:
            (first,) = sources
            return [first[n] for n in picked]
        first, second = sources
        return [first[n] if n in first else second[n] for n in picked]

    def _real_names(self) -> dict[int, str]:
        names = getattr(self, "_names_by_vr", None)
        if names is None:
            names = self._names_by_vr = {
                vr: v.name for vr, v in self.vars.items() if isinstance(v, Real)}
        return names

    # ------------------------------------------------------------------ FMI entry points
    # What pythonfmu's C layer calls. None raises (see the module's error policy); the
    # slaves implement the hooks _setup_experiment, _exit_initialization and _do_step.
    def _refuse(self, message: str) -> None:
        self.log_error(f"{self.instance_name}: {message}")

    def _allowed(self, function: str, kind: str | None = None) -> bool:
        if self.state in ALLOWED[kind or function]:
            return True
        self._refuse(f"{function} is not allowed in the current state of the instance "
                     f"({self.state})")
        return False

    def _run(self, function: str, call: Callable[[], Any], refused: Any) -> Any:
        """call(), or `refused` with the cause logged at status Error when it raises (a
        model error the slave logged already is not logged twice)."""
        before = len(self.log_queue)
        try:
            return call()
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu as Fatal
            self._failed(function, exc, before)
            return refused

    def _variables(self, function: str, vrs: list[int], kind: type) -> list | None:
        """The variables of those value references, or None (refused) when one is unknown
        or of another type."""
        found = []
        for vr in vrs:
            var = self.vars.get(vr)
            if not isinstance(var, kind):
                self._refuse(f"value reference {vr} is not a {kind.__name__} variable of this "
                             "FMU")
                return None
            found.append(var)
        return found

    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        if self._allowed("fmi2SetupExperiment"):
            self._run("fmi2SetupExperiment", lambda: self._setup_experiment(start_time), None)

    def enter_initialization_mode(self) -> None:
        if self._allowed("fmi2EnterInitializationMode"):
            self.state = INITIALIZATION_MODE

    def exit_initialization_mode(self) -> None:
        """Leave initialisation mode; on failure the instance stays in it, to be fixed (set
        a valid value) and retried."""
        if not self._allowed("fmi2ExitInitializationMode"):
            return
        before = len(self.log_queue)
        self._run("fmi2ExitInitializationMode", self._exit_initialization, None)
        if not any(m.status == Fmi2Status.error for m in self.log_queue[before:]):
            self.state = STEP_COMPLETE
            self.initialised = True

    def do_step(self, current_time: float, step_size: float) -> bool:
        # a refused call returns True: the guard turns the logged Error into fmi2Error (False
        # would be fmi2Discard, "this step cannot be taken", which is not what went wrong)
        if self.state != STEP_COMPLETE:
            self._allowed("fmi2DoStep")
            return True
        before = len(self.log_queue)
        try:
            return bool(self._do_step(current_time, step_size))
        except Exception as exc:  # noqa: BLE001
            self._failed("fmi2DoStep", exc, before)
            return True

    def terminate(self) -> None:
        if self._allowed("fmi2Terminate"):
            self.state = TERMINATED

    # get_real, set_real and do_step are the master's per-step calls: checked inline, with
    # the names and setters resolved once per value reference (a get is allowed in every
    # state)
    def get_real(self, vrs: list[int]) -> list[float]:
        names = self._real_names()
        try:
            picked = [names[vr] for vr in vrs]
        except KeyError:
            self._variables("fmi2GetReal", vrs, Real)  # says which one
            return [REFUSED_VALUE["Real"]] * len(vrs)
        before = len(self.log_queue)
        try:
            return self._read_reals(picked)
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu as Fatal
            self._failed("fmi2GetReal", exc, before)
            return [REFUSED_VALUE["Real"]] * len(vrs)

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        if self.state not in ALLOWED["set"]:
            self._allowed("fmi2SetReal", "set")
            return
        setters = self._real_setters()
        try:
            chosen = [setters[vr] for vr in vrs]
        except KeyError:
            self._set("fmi2SetReal", vrs, values, Real, float)  # says which one, and why
            return
        before = len(self.log_queue)
        try:
            for setter, value in zip(chosen, values, strict=True):
                setter(float(value))
        except Exception as exc:  # noqa: BLE001
            self._failed("fmi2SetReal", exc, before)

    def _real_setters(self) -> dict[int, Callable[[Any], None]]:
        setters = getattr(self, "_setters_by_vr", None)
        if setters is None:
            setters = self._setters_by_vr = {
                vr: v.setter for vr, v in self.vars.items()
                if isinstance(v, Real) and v.setter is not None
                and v.causality != Fmi2Causality.output}
        return setters

    def _failed(self, function: str, exc: Exception, before: int) -> None:
        if not any(m.status == Fmi2Status.error for m in self.log_queue[before:]):
            self._refuse(f"{function} failed: {exc}")

    def get_string(self, vrs: list[int]) -> list[str]:
        refused = [REFUSED_VALUE["String"]] * len(vrs)
        variables = (self._variables("fmi2GetString", vrs, String)
                     if self._allowed("fmi2GetString", "get") else None)
        if variables is None:
            return refused
        return self._run("fmi2GetString", lambda: [str(v.getter()) for v in variables],
                         refused)

    def get_integer(self, vrs: list[int]) -> list[int]:
        if self._allowed("fmi2GetInteger", "get"):
            self._variables("fmi2GetInteger", vrs, Integer)  # there are none: refused
        return [REFUSED_VALUE["Integer"]] * len(vrs)

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        if self._allowed("fmi2GetBoolean", "get"):
            self._variables("fmi2GetBoolean", vrs, Boolean)
        return [REFUSED_VALUE["Boolean"]] * len(vrs)

    def _set(self, function: str, vrs: list[int], values: list, kind: type,
             convert: Callable[[Any], Any]) -> None:
        if not self._allowed(function, "set"):
            return
        variables = self._variables(function, vrs, kind)
        if variables is None:
            return
        for var in variables:
            if var.setter is None or var.causality == Fmi2Causality.output:
                self._refuse(f"variable {var.name} is an output and cannot be set")
                return
        for var, value in zip(variables, values, strict=True):
            if self._run(function, lambda var=var, value=value: var.setter(convert(value)),
                         False) is False:
                return

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._set("fmi2SetString", vrs, values, String, _text)

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._set("fmi2SetInteger", vrs, values, Integer, int)

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._set("fmi2SetBoolean", vrs, values, Boolean, bool)

    # the hooks (slaves override)
    def _setup_experiment(self, start_time: float) -> None:
        """fmi2SetupExperiment: the start time."""

    def _exit_initialization(self) -> None:
        """Check the set-up and build the model from it; raise (after logging) to refuse."""

    def _do_step(self, current_time: float, step_size: float) -> bool:
        raise NotImplementedError

    # ------------------------------------------------------------------ errors
    def fail_step(self, message: str) -> bool:
        """A step that could not be taken: log the cause at status Error and return False
        (fmi2Discard). The slave's state stays at the start of the step, so the master may
        retry (smaller, or with corrected inputs) or stop."""
        self.log(message, Fmi2Status.error)
        return False

    def log_error(self, message: str) -> None:
        self.log(message, Fmi2Status.error)

    def check_communication_point(self, current_time: float, step_size: float,
                                  model_time: float, model: str, *,
                                  check_step: bool = True) -> bool:
        """True when a step from `current_time` may be taken; else its cause is logged
        (fail_step) and False is returned. `check_step`: the time must be finite and the
        step positive (the plant's DAE step reports a bad step itself); always: current_time
        must be the slave's own `model_time` (to 1e-9 relative), `model` naming the slave in
        the message. The native models share the same checks (native/c/step_check.c)."""
        if check_step and not (math.isfinite(current_time) and math.isfinite(step_size)
                               and step_size > 0.0):
            return self.fail_step(
                f"{self.instance_name}: doStep(t = {current_time!r} s, h = {step_size!r} s): the "
                "time must be finite and the step positive")
        if abs(current_time - model_time) > 1e-9 * max(1.0, abs(current_time)):
            return self.fail_step(
                f"{self.instance_name}: doStep at t = {current_time!r} s but the {model} is at "
                f"t = {model_time!r} s; communication points must follow each other")
        return True

    # ------------------------------------------------------------------ model description
    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        root = super().to_xml(model_options or {})
        index_of = {}
        for i, var in enumerate(self.vars.values(), start=1):
            index_of[var.name] = i
        # units on every Real, and their definitions (placed after CoSimulation, per the schema)
        for sv in root.find("ModelVariables"):
            real = sv.find("Real")
            if real is not None and sv.get("name") in self._units:
                real.set("unit", self._units[sv.get("name")])
        unit_defs = Element("UnitDefinitions")
        for unit in sorted(set(self._units.values())):
            SubElement(unit_defs, "Unit", name=unit)
        position = list(root).index(root.find("CoSimulation")) + 1
        root.insert(position, unit_defs)
        # model structure: declared feedthrough only, and every output as an initial unknown
        root.remove(root.find("ModelStructure"))
        structure = SubElement(root, "ModelStructure")
        outputs = [v for v in self.vars.values() if v.causality == Fmi2Causality.output]
        if outputs:
            out_node = SubElement(structure, "Outputs")
            init_node = SubElement(structure, "InitialUnknowns")
            for v in outputs:
                deps = " ".join(str(index_of[n]) for n in self.OUTPUT_DEPENDENCIES.get(v.name, ()))
                kinds = " ".join("dependent" for _ in self.OUTPUT_DEPENDENCIES.get(v.name, ()))
                SubElement(out_node, "Unknown", index=str(index_of[v.name]),
                           dependencies=deps, dependenciesKind=kinds)
                SubElement(init_node, "Unknown", index=str(index_of[v.name]))
        return root


class DaeSlave(ModelSlave):
    """A plant: a DAE built from the parameters on first need (initialisation mode or later)
    and integrated over each communication step with its inputs held (the five-bar's and any
    robot's plant). Subclasses build it in `_initialise` (setting `self.dae`, whose `time`,
    `outputs()` and step the loop uses) and advance it in `_advance`; a step that raises one
    of `STEP_ERRORS` is discarded with the state left at its start."""

    STEP_ERRORS: tuple[type[Exception], ...] = (ValueError,)
    dae = None
    _start_time = 0.0

    def _initialise(self) -> None:
        raise NotImplementedError

    def _advance(self, step_size: float) -> None:
        """One communication step of the DAE with the current inputs held."""
        raise NotImplementedError

    def _parameter_changed(self) -> None:
        self.dae = None  # the consistent start depends on every parameter

    def real_values(self) -> tuple[dict[str, float], ...]:
        if self.dae is None:
            self._initialise()
        return self.dae.outputs(), self.values

    def _setup_experiment(self, start_time: float) -> None:
        self._start_time = float(start_time)
        self.dae = None

    def _do_step(self, current_time: float, step_size: float) -> bool:
        if self.dae is None:
            self._initialise()
        if not self.check_communication_point(current_time, step_size, self.dae.time, "plant",
                                              check_step=False):
            return False
        try:
            self._advance(step_size)
        except self.STEP_ERRORS as exc:
            return self.fail_step(f"{self.instance_name}: step from t = {current_time:.6g} s "
                                  f"failed: {exc}")
        # keep the grid exact: time is the master's, not a running sum
        self.dae.time = current_time + step_size
        return True


class ConfiguredSlave(ModelSlave):
    """A slave whose outputs are computed on need from the current time, its inputs and a
    configuration built from its parameters (the controller and the trajectory FMU; the
    native models keep the same two flags, config_valid and outputs_valid). A slave defines
    `_configure` (check the parameters, log and raise if they are bad; return the
    configuration) and `_compute` (the outputs by name), and steps `self.time`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.time = 0.0
        self._config: Any = None  # built from the parameters on need
        self._outputs: dict[str, float] | None = None

    def _configure(self) -> Any:
        raise NotImplementedError

    def _compute(self) -> dict[str, float]:
        raise NotImplementedError

    def configuration(self) -> Any:
        if self._config is None:
            self._config = self._configure()
        return self._config

    def _input_changed(self) -> None:
        self._outputs = None  # direct feedthrough: the outputs follow the inputs at once

    def _parameter_changed(self) -> None:
        self._config = None
        self._outputs = None

    def real_values(self) -> tuple[dict[str, float], ...]:
        if self._outputs is None:
            self._outputs = self._compute()
        return self._outputs, self.values

    def _setup_experiment(self, start_time: float) -> None:
        self.time = float(start_time)
        self._outputs = None

    def _exit_initialization(self) -> None:
        self._config = self._configure()  # a bad set-up is reported here, before any step
        self._outputs = None
