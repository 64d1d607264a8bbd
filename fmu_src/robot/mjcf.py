"""Reader of the planar MJCF subset (issue 17's contract) into plain immutable records.

The subset, and why each rule exists (docs/robots.md has the table):
- one body tree under <worldbody>; each body carries an <inertial> (mass > 0; only the z
  inertia matters in the plane) and a pose (pos; quat / euler / axisangle / xyaxes / zaxis)
  whose rotation is about z only, so that every body stays in planes parallel to xy;
- joints: hinge with axis +-z, slide with an axis in the xy plane; damping, range, ref;
- closures: <equality><connect site1 site2/> (two scalar restrictions each);
- actuators: <motor joint gear ctrlrange/>;
- <option gravity>: its z component does no work on a mechanism moving in xy and is dropped;
- the first <keyframe><key qpos qvel/>, and the site named `end_effector`.
Everything else that would change the physics is refused with a RobotFileError naming the
file, the element, its line and the fix; elements that only draw or measure (geom, light,
camera, sensor, asset, visual, ...) are ignored. Angles follow MJCF's compiler: degrees unless
<compiler angle="radian">, Euler sequence from <compiler eulerseq>; keyframe qpos is always in
radians (MuJoCo's own rule).

The file is parsed with the standard library's expat, not lxml: the pythonfmu robot FMUs read
their bundled robot file at instantiation inside the importer's Python (fmpy, OMSimulator),
which need not have lxml; expat also gives each element's line for the messages (the line
where its start tag opens).
"""

from __future__ import annotations

import math
import re
import string
from dataclasses import dataclass
from pathlib import Path
from xml.parsers import expat

from .errors import RobotFileError

__all__ = ["RobotFileError", "RobotSpec", "read_mjcf"]


@dataclass(frozen=True)
class JointSpec:
    name: str
    kind: str  # "hinge" or "slide"
    pos: tuple[float, float]  # anchor in the body frame [m]
    axis: tuple[float, float]  # hinge: (sign, 0) with sign +-1 for +-z; slide: unit (ax, ay)
    damping: float
    range: tuple[float, float] | None  # [rad] or [m]
    ref: float  # coordinate value at which the body has its file pose
    line: int


@dataclass(frozen=True)
class SiteSpec:
    name: str
    pos: tuple[float, float]  # in the body frame [m]
    line: int


@dataclass(frozen=True)
class BodySpec:
    name: str
    parent: str | None  # None: attached to the world
    pos: tuple[float, float]  # origin in the parent frame [m]
    angle: float  # rotation about z relative to the parent [rad]
    mass: float
    com: tuple[float, float]  # centre of mass in the body frame [m]
    izz: float  # inertia about the z axis through the centre of mass [kg m^2]
    joints: tuple[JointSpec, ...]
    sites: tuple[SiteSpec, ...]
    line: int


@dataclass(frozen=True)
class ConnectSpec:
    site1: str
    site2: str
    line: int


@dataclass(frozen=True)
class MotorSpec:
    name: str
    joint: str
    gear: float
    ctrlrange: tuple[float, float] | None
    line: int


@dataclass(frozen=True)
class RobotSpec:
    """The file's content in the subset, in file order, before any compilation."""

    path: str
    model: str
    bodies: tuple[BodySpec, ...]  # depth-first file order (MJCF's body order)
    world_sites: tuple[SiteSpec, ...]
    connects: tuple[ConnectSpec, ...]
    motors: tuple[MotorSpec, ...]
    gravity: tuple[float, float]
    key_qpos: tuple[float, ...] | None
    key_qvel: tuple[float, ...] | None
    key_line: int
    # <custom><numeric name="reference_circle" data="cx cy r rate phase"/>: the controller's
    # default task-space circle (fmu_src/robot/interface.py); None when the file has none
    reference_circle: tuple[float, ...] | None = None


# Elements that neither move nor load the mechanism: drawn, measured or metadata only.
_IGNORED_TOP = {"asset", "visual", "statistic", "sensor", "size", "extension"}
REFERENCE_CIRCLE = "reference_circle"  # the one <custom><numeric> entry read (5 numbers)
_IGNORED_IN_BODY = {"geom", "light", "camera"}
# a joint's viscous damping [N m s/rad or N s/m] above this is refused: with a 1 g cm^2
# inertia (1e-7 kg m^2) its time constant would be 1e-19 s, and 1e300 overflows the forces
# (the plant then reported a singular mass matrix, naming the wrong cause)
MAX_DAMPING = 1e12
MAX_DEPTH = 100  # bodies nested in bodies (the reader and the model recurse over the tree)
# Attributes read elsewhere or without effect on the planar rigid-body model
_COSMETIC = {"name", "class", "group", "rgba", "user", "material", "size", "type"}
_TOL = 1e-9  # "about z only", "in the plane": tolerance on the out-of-plane components
# an FMI 2.0 structured name without array subscripts (its "name.name" and identifiers)
_FMI_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*\Z")


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.angle_scale = math.pi / 180.0  # MJCF's default compiler angle="degree"
        self.eulerseq = "xyz"
        self.defaults: dict[str, dict[str, dict[str, str]]] = {}

    # ------------------------------------------------------------------ errors
    def fail(self, el, message: str) -> RobotFileError:
        name = el.get("name")
        what = f"<{el.tag} name=\"{name}\">" if name else f"<{el.tag}>"
        return RobotFileError(f"{self.path}:{el.sourceline}: {what} {message}")

    # ------------------------------------------------------------------ attributes
    def attrs(self, el, cls: str) -> dict[str, str]:
        """The element's attributes over its default class's (MJCF default inheritance)."""
        self.known_class(el, "class")
        merged = dict(self.defaults.get(el.get("class", cls), {}).get(el.tag, {}))
        merged.update({k: v for k, v in el.attrib.items()})
        return merged

    def known_class(self, el, key: str) -> None:
        """A class= or childclass= naming no <default class>: MuJoCo refuses it; taking no
        defaults instead would silently drop the attributes the user meant the class to give
        (a slide's axis, a damping). "main" is the top default, always defined."""
        name = el.get(key)
        if name is not None and name != "main" and name not in self.defaults:
            defined = ", ".join(sorted(set(self.defaults) - {"main"})) or "none"
            raise self.fail(el, f"{key}=\"{name}\" names no <default class=\"{name}\">; "
                                f"define it or use one of the classes defined ({defined})")

    def floats(self, el, attrs: dict[str, str], key: str, count: int | None,
               default: tuple[float, ...] | None = None) -> tuple[float, ...]:
        text = attrs.get(key)
        if text is None:
            if default is None:
                raise self.fail(el, f"needs the attribute {key}")
            return default
        try:
            values = tuple(float(v) for v in text.split())
        except ValueError:
            raise self.fail(el, f"{key}=\"{text}\" is not a list of numbers") from None
        if count is not None and len(values) != count:
            raise self.fail(el, f"{key}=\"{text}\" needs {count} numbers")
        if not all(math.isfinite(v) for v in values):
            raise self.fail(el, f"{key}=\"{text}\" is not finite")
        return values

    def only(self, el, attrs: dict[str, str], allowed: set[str],
             zero: tuple[str, ...] = ()) -> None:
        """Refuse attributes outside `allowed`; those in `zero` are accepted at 0 only."""
        for key, value in attrs.items():
            if key in allowed or key in _COSMETIC:
                continue
            if key in zero:
                try:
                    if all(float(v) == 0.0 for v in value.split()):
                        continue
                except ValueError:
                    pass
                raise self.fail(el, f"{key}=\"{value}\" changes the physics outside the "
                                    f"planar subset; remove it (only {key}=\"0\" is supported)")
            raise self.fail(el, f"attribute {key}=\"{value}\" is outside the supported MJCF "
                                "subset (docs/robots.md); remove it")

    def fmi_name(self, el, name: str) -> str:
        """A name the FMUs' variables are made of (`<joint>_rate`, `<body>.mass`,
        `<site>.pos_x`, `error_<joint>`, the motor's input): it must keep them legal FMI
        structured names, so identifiers (ASCII letters, digits, _; not starting with a digit)
        joined by dots."""
        if not _FMI_NAME.match(name):
            parts = [re.sub(r"[^A-Za-z0-9_]", "_", p) or "_" for p in name.split(".")]
            fix = ".".join("_" + p if p[0].isdigit() else p for p in parts)
            raise self.fail(el, f"name \"{name}\" would make FMU variable names that FMI does "
                                "not allow (letters, digits and _, not starting with a digit, "
                                f"parts joined by \".\"); rename it, e.g. \"{fix}\"")
        return name

    # ------------------------------------------------------------------ orientation
    def planar_angle(self, el, attrs: dict[str, str]) -> float:
        """Rotation about z of a pose given by quat, euler, axisangle, xyaxes or zaxis."""
        given = [k for k in ("quat", "euler", "axisangle", "xyaxes", "zaxis") if k in attrs]
        if len(given) > 1:
            raise self.fail(el, f"gives both {given[0]} and {given[1]}; give one orientation")
        if not given:
            return 0.0
        key = given[0]
        bad = self.fail(el, f"{key}=\"{attrs[key]}\" rotates out of the xy plane; a planar "
                            "robot's bodies may only rotate about z")
        if key == "quat":
            w, x, y, z = self.floats(el, attrs, key, 4)
            norm = math.sqrt(w * w + x * x + y * y + z * z)
            if norm == 0.0:
                raise self.fail(el, "quat=\"0 0 0 0\" is not a rotation")
            if abs(x) > _TOL * norm or abs(y) > _TOL * norm:
                raise bad
            return 2.0 * math.atan2(z, w)
        if key == "euler":
            angles = self.floats(el, attrs, key, 3)
            seq = self.eulerseq.lower()
            angle = 0.0
            for axis, value in zip(seq, angles, strict=True):
                if axis != "z" and abs(value) > _TOL:
                    raise bad
                if axis == "z":
                    angle += value * self.angle_scale
            return angle
        if key == "axisangle":
            x, y, z, a = self.floats(el, attrs, key, 4)
            norm = math.sqrt(x * x + y * y + z * z)
            if a == 0.0:
                return 0.0
            if norm == 0.0 or abs(x) > _TOL * norm or abs(y) > _TOL * norm:
                raise bad
            return a * self.angle_scale * (1.0 if z > 0.0 else -1.0)
        if key == "xyaxes":
            x0, x1, x2, y0, y1, y2 = self.floats(el, attrs, key, 6)
            if abs(x2) > _TOL or abs(y2) > _TOL or (x0 * y1 - x1 * y0) <= 0.0:
                raise bad
            return math.atan2(x1, x0)
        z0, z1, z2 = self.floats(el, attrs, key, 3)
        if abs(z0) > _TOL or abs(z1) > _TOL or z2 <= 0.0:
            raise bad
        return 0.0

    # ------------------------------------------------------------------ sections
    def compiler(self, el) -> None:
        attrs = dict(el.attrib)
        angle = attrs.get("angle", "degree")
        if angle not in ("degree", "radian"):
            raise self.fail(el, f"angle=\"{angle}\" must be degree or radian")
        self.angle_scale = 1.0 if angle == "radian" else math.pi / 180.0
        # MJCF allows repeated axes (e.g. zxz) and upper case (intrinsic vs extrinsic): with
        # only the z entries non-zero every such sequence is one rotation about z
        self.eulerseq = attrs.get("eulerseq", "xyz")
        if len(self.eulerseq) != 3 or any(c not in "xyzXYZ" for c in self.eulerseq):
            raise self.fail(el, f"eulerseq=\"{self.eulerseq}\" must be three of x, y, z")
        if attrs.get("inertiafromgeom", "auto") == "true":
            raise self.fail(el, "inertiafromgeom=\"true\" takes the inertia from the geoms, "
                                "which this reader ignores; remove it and give <inertial>")
        if attrs.get("coordinate", "local") != "local":
            raise self.fail(el, "coordinate=\"global\" is not supported; use local frames")
        allowed = {"angle", "eulerseq", "inertiafromgeom", "coordinate", "autolimits",
                   "meshdir", "texturedir", "assetdir", "boundmass", "boundinertia",
                   "settotalmass", "balanceinertia", "strippath", "discardvisual",
                   "fitaabb", "fusestatic", "inertiagrouprange", "exactmeshinertia",
                   "usethread", "alignfree", "saveinertial", "maxhullvert"}
        self.only(el, attrs, allowed - {"boundmass", "boundinertia", "settotalmass",
                                        "balanceinertia", "fusestatic"},
                  zero=("boundmass", "boundinertia", "settotalmass"))
        if attrs.get("balanceinertia", "false") == "true":
            raise self.fail(el, "balanceinertia=\"true\" rewrites the inertias; remove it")

    def option(self, el) -> tuple[float, float]:
        attrs = dict(el.attrib)
        g = self.floats(el, attrs, "gravity", 3, (0.0, 0.0, -9.81))
        self.only(el, attrs, {"gravity", "timestep", "integrator", "iterations", "tolerance",
                              "solver", "cone", "jacobian", "impratio", "noslip_iterations",
                              "ls_iterations", "ls_tolerance", "magnetic", "o_margin",
                              "o_solref", "o_solimp", "ccd_iterations", "ccd_tolerance",
                              "sdf_iterations", "sdf_initpoints", "apirate",
                              "noslip_tolerance", "mpr_iterations", "mpr_tolerance",
                              "collision", "o_friction"},
                  zero=("wind", "density", "viscosity"))
        for child in el:
            if child.tag != "flag":
                raise self.fail(child, "is outside the supported MJCF subset; remove it")
            for key in ("gravity", "equality", "constraint", "damper", "actuation",
                        "passive"):
                if child.get(key, "enable") != "enable":
                    raise self.fail(child, f"{key}=\"{child.get(key)}\" switches off part of "
                                           "the physics the model always has; remove it")
        # the z component is along every hinge axis: it does no work in the plane
        return g[0], g[1]

    def default(self, el, parent: str | None) -> None:
        name = el.get("class", "main")
        inherited = self.defaults.get(parent, {}) if parent else {}
        mine = {tag: dict(a) for tag, a in inherited.items()}
        for child in el:
            if child.tag == "default":
                continue
            mine.setdefault(child.tag, {}).update(child.attrib)
        self.defaults[name] = mine
        for child in el:
            if child.tag == "default":
                self.default(child, name)

    def site(self, el, cls: str) -> SiteSpec:
        attrs = self.attrs(el, cls)
        name = attrs.get("name")
        if not name:
            raise self.fail(el, "needs a name (closures and the end effector refer to sites "
                                "by name)")
        self.fmi_name(el, name)
        pos = self.floats(el, attrs, "pos", 3, (0.0, 0.0, 0.0))
        self.only(el, attrs, {"pos", "quat", "euler", "axisangle", "xyaxes", "zaxis",
                              "fromto"})
        return SiteSpec(name, (pos[0], pos[1]), el.sourceline)

    def joint(self, el, cls: str) -> JointSpec:
        attrs = self.attrs(el, cls)
        if el.tag == "freejoint":
            raise self.fail(el, "is a free joint, not planar; use hinge (axis 0 0 1) and "
                                "slide (axis in xy) joints")
        kind = attrs.get("type", "hinge")
        name = attrs.get("name")
        if kind in ("free", "ball"):
            raise self.fail(el, f"type=\"{kind}\" is not planar; use hinge (axis 0 0 1) and "
                                "slide (axis in xy) joints")
        if kind not in ("hinge", "slide"):
            raise self.fail(el, f"type=\"{kind}\" must be hinge or slide")
        if not name:
            raise self.fail(el, "needs a name (joint coordinates are named after joints)")
        self.fmi_name(el, name)
        pos = self.floats(el, attrs, "pos", 3, (0.0, 0.0, 0.0))
        ax, ay, az = self.floats(el, attrs, "axis", 3, (0.0, 0.0, 1.0))
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        if norm == 0.0:
            raise self.fail(el, "axis=\"0 0 0\" is not an axis")
        if kind == "hinge":
            if abs(ax) > _TOL * norm or abs(ay) > _TOL * norm:
                raise self.fail(el, f"axis=\"{attrs['axis']}\" is not along z: a planar "
                                    "robot's hinges turn about z; use axis=\"0 0 1\" (or "
                                    "\"0 0 -1\")")
            axis = (math.copysign(1.0, az), 0.0)
        else:
            if abs(az) > _TOL * norm:
                raise self.fail(el, f"axis=\"{attrs['axis']}\" leaves the xy plane: a "
                                    "planar robot's slides move in xy; set its z component 0")
            n2 = math.hypot(ax, ay)
            axis = (ax / n2, ay / n2)
        scale = self.angle_scale if kind == "hinge" else 1.0
        rng = None
        if "range" in attrs and attrs.get("limited", "auto") != "false":
            lo, hi = self.floats(el, attrs, "range", 2)
            if not lo < hi:
                raise self.fail(el, f"range=\"{attrs['range']}\" needs lower < upper")
            rng = (lo * scale, hi * scale)
        damping = self.floats(el, attrs, "damping", 1, (0.0,))[0]
        if damping < 0.0:
            raise self.fail(el, f"damping=\"{attrs['damping']}\" must not be negative")
        if damping > MAX_DAMPING:
            raise self.fail(el, f"damping=\"{attrs['damping']}\" is above {MAX_DAMPING:g} "
                                f"({'N m s/rad' if kind == 'hinge' else 'N s/m'}): against any "
                                "body's inertia its time constant is far below an integrator "
                                "step and the forces overflow; give a physical damping")
        ref = self.floats(el, attrs, "ref", 1, (0.0,))[0] * scale
        self.only(el, attrs, {"pos", "axis", "range", "limited", "damping", "ref",
                              "springref", "margin", "solreflimit", "solimplimit",
                              "solreffriction", "solimpfriction", "actuatorgravcomp"},
                  zero=("stiffness", "armature", "frictionloss", "springdamper"))
        return JointSpec(name, kind, (pos[0], pos[1]), axis, damping, rng, ref, el.sourceline)

    def inertial(self, el) -> tuple[float, tuple[float, float], float]:
        attrs = dict(el.attrib)
        mass = self.floats(el, attrs, "mass", 1)[0]
        if not mass > 0.0:
            raise self.fail(el, f"mass=\"{attrs['mass']}\" must be positive")
        pos = self.floats(el, attrs, "pos", 3)
        if "diaginertia" in attrs and "fullinertia" in attrs:
            raise self.fail(el, "gives both diaginertia and fullinertia; give one")
        if "fullinertia" in attrs:
            izz = self.floats(el, attrs, "fullinertia", 6)[2]
            if any(k in attrs for k in ("quat", "euler", "axisangle", "xyaxes", "zaxis")):
                raise self.fail(el, "fullinertia is given in the body frame; remove the "
                                    "orientation")
        elif "diaginertia" in attrs:
            d = self.floats(el, attrs, "diaginertia", 3)
            izz = self._principal_izz(el, attrs, d)
        else:
            raise self.fail(el, "needs diaginertia or fullinertia (only the z inertia "
                                "matters in the plane)")
        if izz < 0.0:
            raise self.fail(el, f"z inertia {izz} must not be negative")
        self.only(el, attrs, {"mass", "pos", "diaginertia", "fullinertia", "quat", "euler",
                              "axisangle", "xyaxes", "zaxis"})
        return mass, (pos[0], pos[1]), izz

    def _principal_izz(self, el, attrs, d) -> float:
        """(R diag(d) R^T)_zz for the inertial frame's orientation R (any rotation here: only
        the z-z entry is needed, tilted principal axes are fine)."""
        if "quat" in attrs:
            w, x, y, z = self.floats(el, attrs, "quat", 4)
            n = math.sqrt(w * w + x * x + y * y + z * z)
            w, x, y, z = w / n, x / n, y / n, z / n
            row = (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))
            return sum(r * r * di for r, di in zip(row, d, strict=True))
        if any(k in attrs for k in ("euler", "axisangle", "xyaxes", "zaxis")):
            self.planar_angle(el, attrs)  # z rotations leave Izz unchanged; others refused
        return d[2]

    def body(self, el, parent: str | None, cls: str, out: list[BodySpec],
             depth: int = 1) -> None:
        if depth > MAX_DEPTH:  # the reader recurses over the tree: refuse before Python does
            raise self.fail(el, f"is nested {depth} bodies deep; a planar parallel robot's "
                                f"chains have at most {MAX_DEPTH} links: flatten the tree")
        attrs = dict(el.attrib)
        name = attrs.get("name")
        if not name:
            raise self.fail(el, "needs a name (parameters are named after bodies)")
        self.fmi_name(el, name)
        self.known_class(el, "childclass")
        cls = attrs.get("childclass", cls)
        pos = self.floats(el, attrs, "pos", 3, (0.0, 0.0, 0.0))
        angle = self.planar_angle(el, attrs)
        self.only(el, attrs, {"pos", "quat", "euler", "axisangle", "xyaxes", "zaxis",
                              "childclass"}, zero=("gravcomp",))
        if attrs.get("mocap", "false") == "true":
            raise self.fail(el, "mocap=\"true\" bodies are moved by the user, not by the "
                                "dynamics; remove it")
        joints, sites, inertial, children = [], [], None, []
        for child in el:
            tag = child.tag
            if tag in ("joint", "freejoint"):
                joints.append(self.joint(child, cls))
            elif tag == "site":
                sites.append(self.site(child, cls))
            elif tag == "inertial":
                inertial = self.inertial(child)
            elif tag == "body":
                children.append(child)
            elif tag in _IGNORED_IN_BODY:
                continue
            else:
                raise self.fail(child, "is outside the supported MJCF subset "
                                       "(docs/robots.md); remove it")
        if inertial is None:
            raise self.fail(el, "has no <inertial>; give it one with a positive mass (e.g. "
                                "<inertial mass=\"0.1\" pos=\"0 0 0\" diaginertia=\"1e-5 1e-5 "
                                "1e-5\"/>)")
        mass, com, izz = inertial
        out.append(BodySpec(name, parent, (pos[0], pos[1]), angle, mass, com, izz,
                            tuple(joints), tuple(sites), el.sourceline))
        for child in children:
            self.body(child, name, cls, out, depth + 1)

    def equality(self, el) -> list[ConnectSpec]:
        out = []
        for child in el:
            if child.tag != "connect":
                raise self.fail(child, "is not supported; closures are <connect site1=.. "
                                       "site2=../> (two coinciding sites)")
            attrs = dict(child.attrib)
            if "body1" in attrs or "anchor" in attrs or "body2" in attrs:
                raise self.fail(child, "uses the body1/body2/anchor form; put a site on each "
                                       "body at the joint and write <connect site1=\"..\" "
                                       "site2=\"..\"/>")
            if "site1" not in attrs or "site2" not in attrs:
                raise self.fail(child, "needs site1 and site2")
            if attrs.get("active", "true") != "true":
                raise self.fail(child, "active=\"false\" is not supported; remove the closure")
            self.only(child, attrs, {"site1", "site2", "active", "solref", "solimp"})
            out.append(ConnectSpec(attrs["site1"], attrs["site2"], child.sourceline))
        return out

    def actuators(self, el) -> list[MotorSpec]:
        out = []
        for child in el:
            if child.tag != "motor":
                raise self.fail(child, "is not supported; actuators are <motor joint=.. "
                                       "gear=.. ctrlrange=../> (a torque or force on a joint)")
            attrs = self.attrs(child, "main")
            name = attrs.get("name")
            if not name:  # the FMUs name each actuator's input: <joint>_motor then
                name = f"{attrs.get('joint', '')}_motor"
            self.fmi_name(child, name)
            if "joint" not in attrs:
                raise self.fail(child, "needs joint=\"..\" (motors on tendons or sites are not "
                                       "supported)")
            gear = self.floats(child, attrs, "gear", None, (1.0,))
            if any(g != 0.0 for g in gear[1:]):
                raise self.fail(child, "gear has non-zero entries beyond the first, which a "
                                       "joint motor does not use; give one number")
            if gear[0] == 0.0:
                raise self.fail(child, "gear=\"0\" transmits no torque")
            rng = None
            if attrs.get("ctrllimited") == "true" and "ctrlrange" not in attrs:
                # MuJoCo refuses it (its default range 0 0 is empty); running unlimited
                # would drop the limit the user asked for
                raise self.fail(child, "ctrllimited=\"true\" needs ctrlrange=\"lower upper\" "
                                       "(the input's limits); give it, or drop ctrllimited")
            if "ctrlrange" in attrs and attrs.get("ctrllimited", "auto") != "false":
                lo, hi = self.floats(child, attrs, "ctrlrange", 2)
                if not lo < hi:
                    raise self.fail(child, f"ctrlrange=\"{attrs['ctrlrange']}\" needs lower "
                                           "< upper")
                rng = (lo, hi)
            self.only(child, attrs, {"joint", "gear", "ctrlrange", "ctrllimited",
                                     "forcelimited", "forcerange"})
            if "forcerange" in attrs and attrs.get("forcelimited", "auto") != "false":
                raise self.fail(child, "forcerange is not supported; limit the input with "
                                       "ctrlrange")
            out.append(MotorSpec(name, attrs["joint"], gear[0], rng, child.sourceline))
        return out

    def reference_circle(self, el) -> tuple[float, ...] | None:
        """<numeric name="reference_circle" data="cx cy r rate phase"/> of a <custom> section
        (metres, rad/s, rad); every other custom entry is metadata and ignored."""
        for child in el:
            if child.tag == "numeric" and child.get("name") == REFERENCE_CIRCLE:
                data = self.floats(child, dict(child.attrib), "data", 5)
                if not data[2] > 0.0:
                    raise self.fail(child, f"data=\"{child.get('data')}\": the radius (third "
                                           "number) must be positive")
                return data
        return None


class _Element:
    """The part of an XML element the reader uses (lxml's names: tag, attrib, get,
    sourceline, iteration over the child elements); comments and text are dropped."""

    __slots__ = ("tag", "attrib", "sourceline", "children")

    def __init__(self, tag: str, attrib: dict[str, str], sourceline: int) -> None:
        self.tag, self.attrib, self.sourceline = tag, attrib, sourceline
        self.children: list[_Element] = []

    def get(self, key: str, default: str | None = None) -> str | None:
        return self.attrib.get(key, default)

    def __iter__(self):
        return iter(self.children)


class _EntityDeclared(Exception):
    def __init__(self, line: int) -> None:
        self.line = line


def _parse_xml(path: Path) -> _Element:
    """The file's element tree (expat); OSError, expat.ExpatError or _EntityDeclared."""
    data = path.read_bytes()
    parser = expat.ParserCreate()
    stack: list[_Element] = []
    roots: list[_Element] = []

    def start(tag: str, attrib: dict[str, str]) -> None:
        el = _Element(tag, attrib, parser.CurrentLineNumber)
        (stack[-1].children if stack else roots).append(el)
        stack.append(el)

    def entity(*_args) -> None:  # MJCF has no DTD: refuse entities (no expansion bombs)
        raise _EntityDeclared(parser.CurrentLineNumber)

    parser.StartElementHandler = start
    parser.EndElementHandler = lambda tag: stack.pop()
    parser.EntityDeclHandler = entity
    parser.Parse(data, True)
    return roots[0]


def _check_sites(path: Path, bodies: list[BodySpec], world_sites: list[SiteSpec]) -> None:
    """Two rules MJCF's separate namespaces do not give but the model needs: a site may not
    share a body's name (both make the parameters `<name>.pos_x/pos_y`, the body's origin
    and the site's position: one would silently take the other's value in every
    `with_parameters`, so the FMUs would integrate another robot), and the end effector
    must move (on the world, or on a body welded to it, it has no task Jacobian: the
    controller's circle cannot be tracked and the plant starts at a serial singularity)."""
    body_of = {b.name: b for b in bodies}
    for site in [*world_sites, *(x for b in bodies for x in b.sites)]:
        if site.name in body_of:
            raise RobotFileError(
                f"{path}:{site.line}: <site name=\"{site.name}\"> has the name of a body: "
                f"both would name the parameters {site.name}.pos_x, {site.name}.pos_y (the "
                "body's origin and the site's position); rename the site")
    if not any(b.joints for b in bodies):  # nothing moves: the model's count says so
        return
    fixed = "the world"
    if not any(x.name == "end_effector" for x in world_sites):
        carrier = next((b for b in bodies for x in b.sites if x.name == "end_effector"), None)
        if carrier is None:  # no end effector at all: the model's check says so
            return
        fixed = f"body {carrier.name}, welded to the world (no joint on its path)"
        body: BodySpec | None = carrier
        while body is not None:
            if body.joints:
                return
            body = body_of.get(body.parent) if body.parent is not None else None
    line = next(x.line for x in [*world_sites, *(x for b in bodies for x in b.sites)]
                if x.name == "end_effector")
    raise RobotFileError(f"{path}:{line}: <site name=\"end_effector\"> cannot move: it is on "
                         f"{fixed}; put it on the body that carries the task point (a distal "
                         "link, the platform)")


def read_mjcf(path: str | Path) -> RobotSpec:
    """Parse the file into a RobotSpec; RobotFileError (one line) outside the subset."""
    path = Path(path)
    try:
        root = _parse_xml(path)
    except OSError as exc:
        raise RobotFileError(f"{path}: cannot read the robot file ({exc}); give the path of "
                             "an MJCF file") from None
    except expat.ExpatError as exc:
        raise RobotFileError(f"{path}:{exc.lineno}: not well-formed XML "
                             f"({expat.ErrorString(exc.code)}); the robot file must be MJCF "
                             "(<mujoco>...</mujoco>)") from None
    except _EntityDeclared as exc:
        raise RobotFileError(f"{path}:{exc.line}: declares an XML entity, which MJCF does not "
                             "use; remove the <!DOCTYPE> and write the values out") from None
    r = _Reader(path)
    if root.tag != "mujoco":
        raise r.fail(root, "is not an MJCF file (the root element must be <mujoco>)")
    model = root.get("model") or path.stem  # model="" names nothing: as without one
    if not model[:1] or model[0] not in string.ascii_letters + string.digits:
        # <Model>Plant.fmu is the name made a C identifier (non-alphanumerics -> _), which
        # must start with a letter (the FMI model identifier, the log's protobuf message)
        raise r.fail(root, f"model=\"{model}\" must start with a letter or digit: the FMUs are "
                           "named <Model>Plant and <Model>Controller after it; give e.g. "
                           "model=\"MyRobot\"")
    sections: dict[str, list] = {}
    for child in root:
        sections.setdefault(child.tag, []).append(child)
    known = {"compiler", "option", "default", "worldbody", "equality", "actuator", "keyframe",
             "contact", "custom"} | _IGNORED_TOP
    for tag, els in sections.items():
        if tag not in known:
            raise r.fail(els[0], "is outside the supported MJCF subset (docs/robots.md); "
                                 "remove it")
    for el in sections.get("compiler", []):
        r.compiler(el)
    for el in sections.get("default", []):
        r.default(el, None)
    gravity = (0.0, 0.0)
    for el in sections.get("option", []):
        gravity = r.option(el)
    for el in sections.get("contact", []):
        for child in el:
            if child.tag != "exclude":
                raise r.fail(child, "adds a contact, which the model does not have; remove it")
    worlds = sections.get("worldbody", [])
    if len(worlds) != 1:
        raise RobotFileError(f"{path}: needs exactly one <worldbody>, found {len(worlds)}")
    bodies: list[BodySpec] = []
    world_sites: list[SiteSpec] = []
    for child in worlds[0]:
        if child.tag == "body":
            r.body(child, None, "main", bodies)
        elif child.tag == "site":
            world_sites.append(r.site(child, "main"))
        elif child.tag in _IGNORED_IN_BODY:
            continue
        elif child.tag in ("joint", "freejoint"):
            raise r.fail(child, "cannot move the world; put the joint in a body")
        else:
            raise r.fail(child, "is outside the supported MJCF subset (docs/robots.md); "
                                "remove it")
    if not bodies:
        raise r.fail(worlds[0], "has no body")
    _check_sites(path, bodies, world_sites)
    connects = [c for el in sections.get("equality", []) for c in r.equality(el)]
    motors = [m for el in sections.get("actuator", []) for m in r.actuators(el)]
    qpos = qvel = None
    key_line = 0
    for el in sections.get("keyframe", [])[:1]:
        keys = list(el)
        for k in keys:
            if k.tag != "key":
                raise r.fail(k, "must be <key>")
        if keys:
            key = keys[0]
            attrs = dict(key.attrib)
            r.only(key, attrs, {"qpos", "qvel", "time", "ctrl", "act"})
            key_line = key.sourceline
            if "qpos" in attrs:
                qpos = r.floats(key, attrs, "qpos", None)
            if "qvel" in attrs:
                qvel = r.floats(key, attrs, "qvel", None)
    circle = None
    for el in sections.get("custom", []):
        circle = circle or r.reference_circle(el)
    return RobotSpec(str(path), model, tuple(bodies), tuple(world_sites), tuple(connects),
                     tuple(motors), gravity, qpos, qvel, key_line, circle)
