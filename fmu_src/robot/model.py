"""The compiled planar robot model: immutable, built once from the file (Pinocchio's "model").

Coordinates (docs/robots.md): q holds the MJCF joint coordinates in file order (depth-first
over the body tree, each body's joints in the order written): hinge angles relative to the
parent body [rad], slide displacements [m]. A body has its file pose at q = ref. The model
never changes after compilation; studies make a new one with `with_parameters`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from .errors import RobotFileError
from .mjcf import RobotSpec, read_mjcf


@dataclass(frozen=True)
class Joint:
    name: str
    kind: str  # "hinge" | "slide"
    body: int
    pos: tuple[float, float]  # anchor in the body frame [m]
    axis: tuple[float, float]  # hinge: (+-1, 0); slide: unit vector in the body frame
    damping: float  # viscous friction on the joint's own rate [N m s/rad] or [N s/m]
    range: tuple[float, float] | None
    ref: float


@dataclass(frozen=True)
class Body:
    name: str
    parent: int  # -1: the world
    pos: tuple[float, float]  # origin in the parent frame [m] (the link length vector)
    angle: float  # fixed rotation about z relative to the parent [rad]
    mass: float
    com: tuple[float, float]  # centre of mass in the body frame [m]
    izz: float  # z inertia about the centre of mass [kg m^2]
    joints: tuple[int, ...]  # this body's joints, in file order


@dataclass(frozen=True)
class Site:
    name: str
    body: int  # -1: a world site
    pos: tuple[float, float]


@dataclass(frozen=True)
class Actuator:
    name: str
    joint: int
    gear: float  # generalised force on the joint = gear * input
    ctrlrange: tuple[float, float] | None  # input limits (torque limits are gear * these)


@dataclass(frozen=True)
class RobotModel:
    """A planar parallel robot: tree, closures (pairs of sites), actuators, gravity, start."""

    name: str
    path: str
    bodies: tuple[Body, ...]
    joints: tuple[Joint, ...]
    sites: tuple[Site, ...]
    closures: tuple[tuple[int, int], ...]  # (site1, site2): Phi rows site1 - site2 (x, y)
    actuators: tuple[Actuator, ...]
    gravity: tuple[float, float]
    qpos0: tuple[float, ...]  # the keyframe's qpos (or every joint's ref without a keyframe)
    qvel0: tuple[float, ...]
    end_effector: int  # site index
    # derived once: which joints move each body (root to body), and the partition
    ancestors: tuple[tuple[int, ...], ...]
    actuated: tuple[int, ...]  # joint indices in actuator order
    passive: tuple[int, ...]  # the other joints, in file order
    length_scale: float  # sum of all body, joint and site offsets [m]: "size of the robot"
    hinge_signs: tuple[float, ...]  # per joint: +-1 for a hinge about +-z, 0 for a slide
    keyframe_line: int = 0  # where the start came from (0: no keyframe, the refs)
    # (cx, cy, r, rate, phase) from <custom><numeric name="reference_circle">, or None
    reference_circle: tuple[float, ...] | None = None

    @property
    def nq(self) -> int:
        return len(self.joints)

    @property
    def nc(self) -> int:
        """Number of scalar restrictions m (two per connect)."""
        return 2 * len(self.closures)

    @property
    def dof(self) -> int:
        return self.nq - self.nc

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    def site_index(self, name: str) -> int:
        for i, s in enumerate(self.sites):
            if s.name == name:
                return i
        raise KeyError(f"robot {self.name} has no site {name!r}")


def _where(spec: RobotSpec, line: int) -> str:
    return f"{spec.path}:{line}:"


def compile_model(spec: RobotSpec) -> RobotModel:
    """RobotSpec -> RobotModel: resolve names, partition the joints, check the counts."""
    names: dict[str, int] = {}
    for i, b in enumerate(spec.bodies):
        if b.name in names:
            raise RobotFileError(f"{_where(spec, b.line)} <body name=\"{b.name}\"> repeats a "
                                 "body name; give every body its own name")
        names[b.name] = i
    bodies, joints, sites = [], [], [Site(s.name, -1, s.pos) for s in spec.world_sites]
    site_lines = [s.line for s in spec.world_sites]
    joint_lines = []
    for b in spec.bodies:
        idx = len(bodies)
        mine = []
        for j in b.joints:
            mine.append(len(joints))
            joints.append(Joint(j.name, j.kind, idx, j.pos, j.axis, j.damping, j.range, j.ref))
            joint_lines.append(j.line)
        for s in b.sites:
            sites.append(Site(s.name, idx, s.pos))
            site_lines.append(s.line)
        parent = -1 if b.parent is None else names[b.parent]
        bodies.append(Body(b.name, parent, b.pos, b.angle, b.mass, b.com, b.izz, tuple(mine)))
    for kind, items, lines in (("joint", joints, joint_lines), ("site", sites, site_lines)):
        seen = set()
        for item, line in zip(items, lines, strict=True):
            if item.name in seen:
                raise RobotFileError(f"{_where(spec, line)} <{kind} name=\"{item.name}\"> "
                                     f"repeats a {kind} name; give every {kind} its own name")
            seen.add(item.name)
    site_of = {s.name: i for i, s in enumerate(sites)}
    joint_of = {j.name: i for i, j in enumerate(joints)}
    closures = []
    for c in spec.connects:
        for attr, name in (("site1", c.site1), ("site2", c.site2)):
            if name not in site_of:
                raise RobotFileError(
                    f"{_where(spec, c.line)} <connect> {attr}=\"{name}\" names no site; "
                    f"define <site name=\"{name}\"/> in the body it belongs to "
                    f"(sites: {', '.join(sorted(site_of)) or 'none'})")
        if c.site1 == c.site2:
            raise RobotFileError(f"{_where(spec, c.line)} <connect> joins site "
                                 f"\"{c.site1}\" to itself; name two sites")
        closures.append((site_of[c.site1], site_of[c.site2]))
    actuated, motor_names = [], set()
    for a in spec.motors:
        if a.name in motor_names:  # each names an input of the plant, an output of the control
            raise RobotFileError(f"{_where(spec, a.line)} <motor name=\"{a.name}\"> repeats an "
                                 "actuator name; give every motor its own name")
        motor_names.add(a.name)
        if a.joint not in joint_of:
            raise RobotFileError(f"{_where(spec, a.line)} <motor name=\"{a.name}\"> joint="
                                 f"\"{a.joint}\" names no joint; use one of "
                                 f"{', '.join(joint_of)}")
        if joint_of[a.joint] in actuated:
            raise RobotFileError(f"{_where(spec, a.line)} <motor name=\"{a.name}\"> drives "
                                 f"joint \"{a.joint}\" a second time; one motor per joint")
        actuated.append(joint_of[a.joint])
    n, m, na = len(joints), 2 * len(closures), len(actuated)
    if n - m < 1:
        where = f"{_where(spec, spec.connects[-1].line)} <connect>:" if spec.connects else (
            f"{spec.path}:")
        raise RobotFileError(
            f"{where} {n} joint coordinates - {m} closure restrictions leave {n - m} degrees "
            "of freedom; the robot cannot move: add joints or remove a connect")
    if na != n - m:
        line = spec.motors[-1].line if spec.motors else 1
        more = "more" if na > n - m else "fewer"
        raise RobotFileError(
            f"{_where(spec, line)} <actuator> has {na} motors, {more} than the {n - m} degrees "
            f"of freedom ({n} joint coordinates - {m} closure restrictions); a non-redundant "
            f"parallel robot needs exactly one motor per degree of freedom")
    if "end_effector" not in site_of:
        raise RobotFileError(f"{spec.path}: no <site name=\"end_effector\"/>; put one on the "
                             "body that carries the task point")
    actuators = tuple(Actuator(a.name, joint_of[a.joint], a.gear, a.ctrlrange)
                      for a in spec.motors)
    ancestors = []
    for b in bodies:
        chain = list(b.joints)
        p = b.parent
        while p >= 0:
            chain = list(bodies[p].joints) + chain
            p = bodies[p].parent
        ancestors.append(tuple(chain))
    qpos0 = tuple(j.ref for j in joints)
    qvel0 = (0.0,) * n
    if spec.key_qpos is not None:
        if len(spec.key_qpos) != n:
            raise RobotFileError(f"{_where(spec, spec.key_line)} <key> qpos has "
                                 f"{len(spec.key_qpos)} numbers for {n} joint coordinates "
                                 f"({', '.join(joint_of)}); give one per joint, in file order")
        qpos0 = spec.key_qpos
    if spec.key_qvel is not None:
        if len(spec.key_qvel) != n:
            raise RobotFileError(f"{_where(spec, spec.key_line)} <key> qvel has "
                                 f"{len(spec.key_qvel)} numbers for {n} joint coordinates")
        qvel0 = spec.key_qvel
    act = tuple(actuated)
    return RobotModel(
        name=spec.model, path=spec.path, bodies=tuple(bodies), joints=tuple(joints),
        sites=tuple(sites), closures=tuple(closures), actuators=actuators,
        gravity=spec.gravity, qpos0=tuple(qpos0), qvel0=tuple(qvel0),
        end_effector=site_of["end_effector"], ancestors=tuple(ancestors), actuated=act,
        passive=tuple(i for i in range(n) if i not in act),
        length_scale=_length_scale(bodies, joints, sites),
        hinge_signs=tuple(j.axis[0] if j.kind == "hinge" else 0.0 for j in joints),
        keyframe_line=spec.key_line, reference_circle=spec.reference_circle)


def _length_scale(bodies, joints, sites) -> float:
    """Sum of every body, joint-anchor and site offset [m]: a bound on the robot's size, the
    unit in which closure residuals and Newton tolerances are measured."""
    scale = sum(math.hypot(*b.pos) for b in bodies) + sum(math.hypot(*j.pos) for j in joints)
    scale += sum(math.hypot(*s.pos) for s in sites)
    return scale if scale > 0.0 else 1.0


def load_model(path) -> RobotModel:
    """Read and compile a robot file, and check that its start (the first keyframe, or the
    joints' refs) can be assembled: every error is a one-line RobotFileError."""
    from .errors import RobotError, SingularConfiguration
    from .simulation import consistent_start  # the start's solve sits above the model

    model = compile_model(read_mjcf(path))
    where = (f"{model.path}:{model.keyframe_line}: <key>" if model.keyframe_line
             else f"{model.path}: the joints' ref values (no <keyframe>)")
    try:
        consistent_start(model)
    except SingularConfiguration as exc:
        raise RobotFileError(f"{where} is no start: {exc}; move its actuated coordinates away "
                             "from the singularity") from None
    except RobotError as exc:
        raise RobotFileError(f"{where} cannot be assembled: {exc}; give a keyframe qpos "
                             "whose actuated coordinates the closure can reach, with "
                             "passive entries near a solution") from None
    return model


# ---------------------------------------------------------------------- parameters
def parameters(model: RobotModel) -> dict[str, float]:
    """Every physical parameter by name, for studies: `<body>.mass`, `<body>.Izz`,
    `<body>.com_x`/`com_y` (centre of mass in the body frame), `<body>.pos_x`/`pos_y` (the
    body's origin in its parent: the link length vector), `<site>.pos_x`/`pos_y`,
    `<joint>.damping`, `gravity_x`, `gravity_y`."""
    out: dict[str, float] = {}
    for b in model.bodies:
        out[f"{b.name}.mass"] = b.mass
        out[f"{b.name}.Izz"] = b.izz
        out[f"{b.name}.com_x"], out[f"{b.name}.com_y"] = b.com
        out[f"{b.name}.pos_x"], out[f"{b.name}.pos_y"] = b.pos
    for s in model.sites:
        out[f"{s.name}.pos_x"], out[f"{s.name}.pos_y"] = s.pos
    for j in model.joints:
        out[f"{j.name}.damping"] = j.damping
    out["gravity_x"], out["gravity_y"] = model.gravity
    return out


def with_parameters(model: RobotModel, changes: dict[str, float]) -> RobotModel:
    """A new model with the named parameters changed (the original is untouched)."""
    known = parameters(model)
    for name, value in changes.items():
        if name not in known:
            raise ValueError(f"robot {model.name} has no parameter {name!r}; its parameters "
                             f"are {', '.join(known)}")
        if not math.isfinite(float(value)):
            raise ValueError(f"parameter {name} = {value} is not finite")
        if name.endswith(".mass") and not float(value) > 0.0:
            raise ValueError(f"parameter {name} = {value} kg must be positive")
        if (name.endswith(".Izz") or name.endswith(".damping")) and float(value) < 0.0:
            raise ValueError(f"parameter {name} = {value} must not be negative")
    values = {**known, **{k: float(v) for k, v in changes.items()}}
    bodies = tuple(replace(
        b, mass=values[f"{b.name}.mass"], izz=values[f"{b.name}.Izz"],
        com=(values[f"{b.name}.com_x"], values[f"{b.name}.com_y"]),
        pos=(values[f"{b.name}.pos_x"], values[f"{b.name}.pos_y"])) for b in model.bodies)
    sites = tuple(replace(s, pos=(values[f"{s.name}.pos_x"], values[f"{s.name}.pos_y"]))
                  for s in model.sites)
    joints = tuple(replace(j, damping=values[f"{j.name}.damping"]) for j in model.joints)
    return replace(model, bodies=bodies, sites=sites, joints=joints,
                   gravity=(values["gravity_x"], values["gravity_y"]),
                   length_scale=_length_scale(bodies, joints, sites))
