"""The five-bar drawn for Foxglove's 3D panel: `foxglove.SceneUpdate` messages, in JSON or
in protobuf (the Foxglove SDK's typed messages, the schema of foxglove-schemas-protobuf).

Links are line strips (base -> elbow -> end effector, one per chain), joints are spheres, the
reference circle is a line loop, and the end effector's recent trace is a line strip. Both
encodings draw the same scene; JSON rounds the polylines' points to 0.1 um, protobuf keeps
every double.
"""

from __future__ import annotations

import json
import math
import struct
from collections import deque
from dataclasses import dataclass

import foxglove.messages as _pb

from .observers.encodings import varint

LINE_STRIP, LINE_LOOP = 0, 1
FRAME = "world"

CHAIN_COLORS = ({"r": 0.12, "g": 0.47, "b": 0.71, "a": 1.0},
                {"r": 0.84, "g": 0.15, "b": 0.16, "a": 1.0})
JOINT_COLOR = {"r": 0.2, "g": 0.2, "b": 0.2, "a": 1.0}
REFERENCE_COLOR = {"r": 0.17, "g": 0.63, "b": 0.17, "a": 0.8}
TRACE_COLOR = {"r": 1.0, "g": 0.5, "b": 0.05, "a": 1.0}
IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


@dataclass(frozen=True)
class Geometry:
    l11: float
    l12: float
    l21: float
    l22: float
    base_distance: float = 0.0
    center_x: float | None = None  # reference circle, if known
    center_y: float | None = None
    radius: float | None = None


def _point(x: float, y: float) -> dict[str, float]:
    return {"x": x, "y": y, "z": 0.0}


def _drawn(x: float, y: float) -> str:
    """A point of a long polyline (trace, circle) as JSON text, to 0.1 um: the polylines are
    serialised once per point, not once per message, and take a third of the bytes."""
    return f'{{"x":{round(x, 7)!r},"y":{round(y, 7)!r},"z":0}}'


_TRACE, _CIRCLE = "@trace-points@", "@circle-points@"  # placeholders in the JSON text


def _line(kind: int, points: list[dict[str, float]] | str, color: dict,
          thickness: float) -> dict:
    return {"type": kind, "pose": IDENTITY, "thickness": thickness, "scale_invariant": False,
            "points": points, "color": color, "colors": [], "indices": []}


def _sphere(x: float, y: float, diameter: float, color: dict) -> dict:
    return {"pose": {"position": _point(x, y), "orientation": IDENTITY["orientation"]},
            "size": {"x": diameter, "y": diameter, "z": diameter}, "color": color}


def _entity(entity_id: str, t_ns: int, lines=(), spheres=()) -> dict:
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return {"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": FRAME, "id": entity_id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
            "arrows": [], "cubes": [], "spheres": list(spheres), "cylinders": [],
            "lines": list(lines), "triangles": [], "texts": [], "models": []}


# ----------------------------------------------------------------------------- protobuf by hand
# foxglove.SceneUpdate written field by field as the SDK's encoder (prost) writes it: fields
# in number order, zero scalars and empty strings and lists left out, a present message
# always written (even empty). The SDK's typed messages cost a Python object per point and
# per primitive, 100 us a scene, which made /scene the writer's largest cost (a test compares
# the bytes with the SDK's, scene for scene).
_DOUBLE = struct.Struct("<d")


def _varint(value: int) -> bytes:
    """varint, from a table for the lengths a scene's fields have."""
    return _VARINTS[value] if value < len(_VARINTS) else varint(value)


_VARINTS = [varint(n) for n in range(1 << 14)]  # every length of a scene's fields
_XY = struct.Struct("<BdBd")  # x (field 1) and y (field 2) of a Vector3 / Point3, z = 0


def _sub(number: int, body: bytes) -> bytes:
    """A length-delimited field (a message or a string), field number < 16."""
    return _TAGS[number] + _varint(len(body)) + body


_TAGS = [bytes((n << 3 | 2,)) for n in range(16)]


def _dbl(number: int, value: float) -> bytes:
    return b"" if value == 0.0 else bytes((number << 3 | 1,)) + _DOUBLE.pack(value)


def _xyz(x: float, y: float, z: float = 0.0) -> bytes:  # Vector3, Point3
    if z == 0.0 and x != 0.0 and y != 0.0:  # the usual point: one pack
        return _XY.pack(0x09, x, 0x11, y)
    return _dbl(1, x) + _dbl(2, y) + _dbl(3, z)


def _time_body(t_ns: int) -> bytes:  # Timestamp / Duration: seconds 1, nanos 2
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return (b"\x08" + _varint(sec) if sec else b"") + (b"\x10" + _varint(nsec) if nsec else b"")


def _color(c: dict) -> bytes:
    return _dbl(1, c["r"]) + _dbl(2, c["g"]) + _dbl(3, c["b"]) + _dbl(4, c["a"])


_UPRIGHT = _sub(2, _dbl(4, 1.0))  # Pose.orientation = (0, 0, 0, 1)
_IDENTITY = _sub(1, b"") + _UPRIGHT  # Pose body: position (0, 0, 0), upright
_FOREVER = _sub(4, b"")  # SceneEntity.lifetime = Duration(0, 0)
_FRAME = _sub(2, FRAME.encode())


def _pb_sphere(x: float, y: float, size_color: bytes) -> bytes:
    """SceneEntity.spheres (9): a SpherePrimitive; size_color: its size and colour fields
    (`_size_color`)."""
    if x != 0.0 and y != 0.0:  # the usual sphere: the pose's lengths are fixed
        body = b"\x0a\x1f\x0a\x12" + _XY.pack(0x09, x, 0x11, y) + _UPRIGHT + size_color
        return b"\x4a" + _varint(len(body)) + body
    return _sub(9, _sub(1, _sub(1, _xyz(x, y)) + _UPRIGHT) + size_color)


def _size_color(d: float, color: bytes) -> bytes:
    return _sub(2, _xyz(d, d, d)) + _sub(3, color)


def _pb_line(kind: int, points: bytes, color: bytes, thickness: float) -> bytes:
    """SceneEntity.lines (11): a LinePrimitive; points: its encoded points (field 5)."""
    return _sub(11, (b"\x08" + _varint(kind) if kind else b"") + _sub(2, _IDENTITY)
                + _dbl(3, thickness) + points + _sub(6, color))


def _pb_point(x: float, y: float) -> bytes:
    if x != 0.0 and y != 0.0:
        return b"\x2a\x12" + _XY.pack(0x09, x, 0x11, y)
    return _sub(5, _xyz(x, y))


# The usual scene (every moving point with x, y != 0) as one struct: the same bytes as the
# functions above, laid out once as constant bytes with the points' doubles between them, so
# that a scene costs one pack instead of some 60 small calls (44 us a scene, a third of the
# writer process's work on the native run). _HOLE stands for a moving point's x and y as
# _XY packs them (x's tag, x, y's tag, y).
_HOLE = None


def _parts_sphere(size_color: bytes) -> list:
    """_pb_sphere(x, y, size_color) for x, y != 0."""
    body_length = 4 + _XY.size + len(_UPRIGHT) + len(size_color)
    return [b"\x4a" + _varint(body_length) + b"\x0a\x1f\x0a\x12", _HOLE,
            _UPRIGHT + size_color]


def _parts_line(kind: int, points: list, color: bytes, thickness: float) -> list:
    """_pb_line(kind, points, ...); points: encoded (constant) points or _HOLE, one
    _pb_point(x, y) for x, y != 0."""
    size = sum(2 + _XY.size if p is _HOLE else len(p) for p in points)
    head = (b"\x08" + _varint(kind) if kind else b"") + _sub(2, _IDENTITY) + _dbl(3, thickness)
    tail = _sub(6, color)
    parts = [_TAGS[11] + _varint(len(head) + size + len(tail)) + head]
    for point in points:
        parts += [b"\x2a\x12", _HOLE] if point is _HOLE else [point]
    return [*parts, tail]


class _Template:
    """Constant bytes with holes: pack(x0, y0, x1, y1, ...) gives the bytes."""

    def __init__(self, parts: list) -> None:
        consts = [b""]  # alternating with the doubles: c0 x0 c1 y0 c2 x1 c3 y1 ... c_last
        for part in parts:
            if part is _HOLE:
                consts[-1] += b"\x09"
                consts += [b"\x11", b""]
            else:
                consts[-1] += part
        self.struct = struct.Struct("<" + "".join(f"{len(c)}sd" for c in consts[:-1])
                                    + f"{len(consts[-1])}s")
        self._args: list = [None] * (2 * len(consts) - 1)
        self._args[0::2] = consts

    def pack(self, *xy: float) -> bytes:
        args = self._args
        args[1::2] = xy
        return self.struct.pack(*args)


class _EncodedTrace:
    """The last `maxlen` encoded points, back to back in one bytearray: the trace of a scene
    is one slice (one copy), not a join of 162 small byte strings; the points dropped at
    the front are cut off the array now and then, not at every scene."""

    def __init__(self, maxlen: int) -> None:
        self.maxlen = maxlen
        self.data = bytearray()
        self.ends: deque = deque()  # where each point kept ends in `data`
        self.start = 0  # where the first point kept starts

    def append(self, point: bytes) -> None:
        self.data += point
        self.ends.append(len(self.data))
        if len(self.ends) > self.maxlen:
            self.start = self.ends.popleft()
            if self.start > 1 << 16:  # the dropped points: cut off, once in a while
                del self.data[:self.start]
                self.ends = deque(end - self.start for end in self.ends)
                self.start = 0

    def points(self) -> bytes:
        return bytes(self.data[self.start:])


class FiveBarScene:
    """Builds one SceneUpdate per call from the joint angles (absolute, from the x axis);
    `encoding` is "json" or "protobuf"."""

    sdk = False  # protobuf through the SDK's typed messages (the reference for the test)

    def __init__(self, geometry: Geometry, trace_points: int = 200,
                 encoding: str = "json") -> None:
        self.g = geometry
        self.protobuf = encoding == "protobuf"
        self.sdk = self.sdk  # fixed for this scene's life
        self.trace: deque = deque(maxlen=trace_points)
        size = geometry.l11 + geometry.l12
        self.link_width = 0.02 * size
        self.joint_size = 0.05 * size
        self._circle = None
        if geometry.radius is not None and geometry.center_x is not None:
            n, cx, cy, r = 96, geometry.center_x, geometry.center_y, geometry.radius
            circle = [(cx + r * math.cos(2 * math.pi * i / n),
                       cy + r * math.sin(2 * math.pi * i / n)) for i in range(n)]
            if not self.protobuf:
                self._circle = "[" + ",".join(_drawn(x, y) for x, y in circle) + "]"
            elif self.sdk:
                self._circle = _pb_points(circle)
            else:
                self._circle = b"".join(_pb_point(x, y) for x, y in circle)
        if self.protobuf and not self.sdk:
            w, j = self.link_width, self.joint_size
            self._colors = [_color(c) for c in CHAIN_COLORS]
            self._joint, self._tip = _color(JOINT_COLOR), _color(TRACE_COLOR)
            self._ref_color = _color(REFERENCE_COLOR)
            self._circle_line = None if self._circle is None else _pb_line(
                LINE_LOOP, self._circle, self._ref_color, 0.3 * w)
            self._spheres = (_size_color(j, self._joint), _size_color(0.8 * j, self._tip),
                             _size_color(0.5 * j, self._ref_color))
            joint, tip, ref = self._spheres
            b1x, b2x = -0.5 * geometry.base_distance, 0.5 * geometry.base_distance
            # the mechanism's body for moving points a1, a2, e (the tip), e2 with x, y != 0:
            # the fixed bases as constants; holes a1, a2, e, then the chains' a1, e, a2, e2
            self._mechanism = _Template([
                _pb_sphere(b1x, 0.0, joint), _pb_sphere(b2x, 0.0, joint),
                *_parts_sphere(joint), *_parts_sphere(joint), *_parts_sphere(tip),
                *_parts_line(LINE_STRIP, [_pb_point(b1x, 0.0), _HOLE, _HOLE],
                             self._colors[0], w),
                *_parts_line(LINE_STRIP, [_pb_point(b2x, 0.0), _HOLE, _HOLE],
                             self._colors[1], w)])
            self._ref_sphere = _Template(_parts_sphere(ref))
            self._points = _EncodedTrace(trace_points)
            # the constant pieces of the usual scene around its variable parts (the time,
            # the mechanism's doubles, the trace, the reference point): see `_usual`
            self._trace_head = _sub(2, _IDENTITY) + _dbl(3, 0.3 * w)
            self._trace_tail = _sub(6, self._tip)
            self._mechanism_size = self._mechanism.struct.size

    def update(self, t_ns: int, th11: float, th21: float, th12: float, th22: float,
               ref: tuple[float, float] | None = None) -> bytes:
        g = self.g
        b1x, b2x = -0.5 * g.base_distance, 0.5 * g.base_distance
        a1x, a1y = b1x + g.l11 * math.cos(th11), g.l11 * math.sin(th11)
        a2x, a2y = b2x + g.l21 * math.cos(th21), g.l21 * math.sin(th21)
        ex, ey = a1x + g.l12 * math.cos(th12), a1y + g.l12 * math.sin(th12)
        e2x, e2y = a2x + g.l22 * math.cos(th22), a2y + g.l22 * math.sin(th22)
        if not (math.isfinite(ex) and math.isfinite(ey) and math.isfinite(e2x)
                and math.isfinite(e2y)):
            return b""
        if self.protobuf and not self.sdk:
            point = (b"\x2a\x12" + _XY.pack(0x09, ex, 0x11, ey) if ex != 0.0 and ey != 0.0
                     else _pb_point(ex, ey))
            self._points.append(point)
            if (a1x != 0.0 and a1y != 0.0 and a2x != 0.0 and a2y != 0.0 and ex != 0.0
                    and ey != 0.0 and e2x != 0.0 and e2y != 0.0 and (
                        ref is None or ref[0] != 0.0 and ref[1] != 0.0)):
                return self._usual(t_ns, a1x, a1y, a2x, a2y, ex, ey, e2x, e2y, ref)
        chains = ([(b1x, 0.0), (a1x, a1y), (ex, ey)], [(b2x, 0.0), (a2x, a2y), (e2x, e2y)])
        joints = [(b1x, 0.0), (b2x, 0.0), (a1x, a1y), (a2x, a2y)]
        if self.protobuf and not self.sdk:  # a moving point on an axis: the generic path
            return self._protobuf_bytes(t_ns, chains, joints, (ex, ey), ref)
        if self.protobuf:
            self.trace.append(_pb.Point3(x=ex, y=ey, z=0.0))
            return self._protobuf(t_ns, chains, joints, (ex, ey), ref)
        self.trace.append(_drawn(ex, ey))
        return self._json(t_ns, chains, joints, (ex, ey), ref)

    def _json(self, t_ns, chains, joints, tip, ref) -> bytes:
        w, j = self.link_width, self.joint_size
        entities = [
            _entity("mechanism", t_ns, lines=[
                _line(LINE_STRIP, [_point(x, y) for x, y in chain], color, w)
                for chain, color in zip(chains, CHAIN_COLORS, strict=True)
            ], spheres=[_sphere(x, y, j, JOINT_COLOR) for x, y in joints]
            + [_sphere(*tip, 0.8 * j, TRACE_COLOR)]),
            _entity("trace", t_ns, lines=[_line(LINE_STRIP, _TRACE, TRACE_COLOR, 0.3 * w)]),
        ]
        if self._circle is not None:
            spheres = [] if ref is None else [_sphere(ref[0], ref[1], 0.5 * j, REFERENCE_COLOR)]
            entities.append(_entity("reference", t_ns, spheres=spheres, lines=[
                _line(LINE_LOOP, _CIRCLE, REFERENCE_COLOR, 0.3 * w)]))
        text = json.dumps({"deletions": [], "entities": entities}, separators=(",", ":"))
        text = text.replace(f'"{_TRACE}"', "[" + ",".join(self.trace) + "]", 1)
        if self._circle is not None:
            text = text.replace(f'"{_CIRCLE}"', self._circle, 1)
        return text.encode()

    def _protobuf_bytes(self, t_ns, chains, joints, tip, ref) -> bytes:
        """The entities of `_protobuf`, encoded by hand (the same bytes)."""
        w = self.link_width
        joint, tip_sphere, ref_sphere = self._spheres
        head = _sub(1, _time_body(t_ns)) + _FRAME

        def entity(entity_id: bytes, body: bytes) -> bytes:
            return _sub(2, head + entity_id + _FOREVER + body)  # SceneUpdate.entities

        (a1x, a1y), (a2x, a2y) = joints[2], joints[3]
        (ex, ey), (e2x, e2y) = tip, chains[1][2]
        usual = (a1x != 0.0 and a1y != 0.0 and a2x != 0.0 and a2y != 0.0 and ex != 0.0
                 and ey != 0.0 and e2x != 0.0 and e2y != 0.0)
        if usual:
            mechanism = self._mechanism.pack(a1x, a1y, a2x, a2y, ex, ey, a1x, a1y, ex, ey,
                                             a2x, a2y, e2x, e2y)
        else:
            mechanism = (b"".join(_pb_sphere(x, y, joint) for x, y in joints)
                         + _pb_sphere(tip[0], tip[1], tip_sphere)
                         + b"".join(_pb_line(LINE_STRIP,
                                             b"".join(_pb_point(x, y) for x, y in c), color, w)
                                    for c, color in zip(chains, self._colors, strict=True)))
        out = (entity(b"\x1a\x09mechanism", mechanism)
               + entity(b"\x1a\x05trace", _pb_line(LINE_STRIP, self._points.points(),
                                                      self._tip, 0.3 * w)))
        if self._circle_line is not None:
            spheres = (b"" if ref is None else self._ref_sphere.pack(*ref)
                       if ref[0] != 0.0 and ref[1] != 0.0 else
                       _pb_sphere(ref[0], ref[1], ref_sphere))
            out += entity(b"\x1a\x09reference", spheres + self._circle_line)
        return out

    def _usual(self, t_ns: int, a1x: float, a1y: float, a2x: float, a2y: float, ex: float,
               ey: float, e2x: float, e2y: float, ref: tuple[float, float] | None) -> bytes:
        """`_protobuf_bytes` for the usual pose (every moving point and the reference off
        the axes), the same bytes as one join of its pieces: the entities' lengths are sums
        of known lengths, the mechanism one pack, the trace one slice."""
        head = _sub(1, _time_body(t_ns)) + _FRAME
        mechanism = self._mechanism.pack(a1x, a1y, a2x, a2y, ex, ey, a1x, a1y, ex, ey,
                                         a2x, a2y, e2x, e2y)
        points = self._points.points()
        line = len(self._trace_head) + len(points) + len(self._trace_tail)
        line_head = _varint(line)
        n = len(head) + len(_FOREVER)
        parts = [b"\x12", _varint(n + 11 + self._mechanism_size), head,
                 b"\x1a\x09mechanism" + _FOREVER, mechanism,
                 b"\x12", _varint(n + 7 + 1 + len(line_head) + line), head,
                 b"\x1a\x05trace" + _FOREVER + b"\x5a", line_head, self._trace_head, points,
                 self._trace_tail]
        if self._circle_line is not None:
            sphere = b"" if ref is None else self._ref_sphere.pack(*ref)
            parts += [b"\x12", _varint(n + 11 + len(sphere) + len(self._circle_line)), head,
                      b"\x1a\x09reference" + _FOREVER, sphere, self._circle_line]
        return b"".join(parts)

    def _protobuf(self, t_ns, chains, joints, tip, ref) -> bytes:
        """The same entities as `_json`, as the SDK's typed messages (the constant parts,
        colours, poses and the reference circle, built once: converting them is most of the
        cost of a message)."""
        w, j = self.link_width, self.joint_size
        m = _pb
        if not hasattr(self, "_pbc"):
            upright = m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
            identity = m.Pose(position=m.Vector3(x=0.0, y=0.0, z=0.0), orientation=upright)
            colors = {id(c): m.Color(r=c["r"], g=c["g"], b=c["b"], a=c["a"]) for c in (
                *CHAIN_COLORS, JOINT_COLOR, REFERENCE_COLOR, TRACE_COLOR)}
            circle = None if self._circle is None else m.LinePrimitive(
                type=m.LinePrimitiveLineType.LineLoop, pose=identity, thickness=0.3 * w,
                points=self._circle, color=colors[id(REFERENCE_COLOR)])
            self._pbc = (upright, identity, colors, circle, m.Duration(sec=0, nsec=0))
        upright, identity, colors, circle, forever = self._pbc
        sec, nsec = divmod(t_ns, 1_000_000_000)
        stamp = m.Timestamp(sec=sec, nsec=nsec)
        strip = m.LinePrimitiveLineType.LineStrip

        def line(points, c, thickness):
            return m.LinePrimitive(type=strip, pose=identity, thickness=thickness,
                                   points=points, color=colors[id(c)])

        def sphere(x, y, d, c):
            return m.SpherePrimitive(pose=m.Pose(position=m.Vector3(x=x, y=y, z=0.0),
                                                 orientation=upright),
                                     size=m.Vector3(x=d, y=d, z=d), color=colors[id(c)])

        def entity(entity_id, lines=(), spheres=()):
            return m.SceneEntity(timestamp=stamp, frame_id=FRAME, id=entity_id,
                                 lifetime=forever, lines=list(lines), spheres=list(spheres))

        entities = [
            entity("mechanism", lines=[line(_pb_points(chain), c, w)
                                       for chain, c in zip(chains, CHAIN_COLORS, strict=True)],
                   spheres=[sphere(x, y, j, JOINT_COLOR) for x, y in joints]
                   + [sphere(*tip, 0.8 * j, TRACE_COLOR)]),
            entity("trace", lines=[line(list(self.trace), TRACE_COLOR, 0.3 * w)]),
        ]
        if circle is not None:
            spheres = [] if ref is None else [sphere(ref[0], ref[1], 0.5 * j, REFERENCE_COLOR)]
            entities.append(entity("reference", spheres=spheres, lines=[circle]))
        return m.SceneUpdate(entities=entities).encode()


def _pb_points(points) -> list:
    return [_pb.Point3(x=x, y=y, z=0.0) for x, y in points]


# ----------------------------------------------------------------------------- any robot
BODY_COLORS = (CHAIN_COLORS[0], CHAIN_COLORS[1], {"r": 0.58, "g": 0.40, "b": 0.74, "a": 1.0},
               {"r": 0.55, "g": 0.34, "b": 0.29, "a": 1.0},
               {"r": 0.09, "g": 0.75, "b": 0.81, "a": 1.0})
SITE_COLOR = {"r": 0.5, "g": 0.5, "b": 0.5, "a": 1.0}


def _hull(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The convex hull, counter-clockwise (Andrew's monotone chain); collinear points give
    the segment between the two extremes, one point itself."""
    pts = sorted(set(points))
    if len(pts) <= 2:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    upper: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 1e-15:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 1e-15:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def body_shapes(model) -> tuple[list[list[tuple[float, float]]], list[tuple[float, float]]]:
    """(outlines, anchors): per body, the outline drawn for it in its own frame, the convex
    hull of its joint
    anchor, its child bodies' anchors and its sites (a link: the segment joint to joint; a
    platform: a polygon). The points are rigid in the body's frame, so they are found once,
    at the model's start, and moved with the body's pose at every message; and its own
    joint anchor (where its sphere is drawn) in the same frame."""
    from fmu_src.robot.kinematics import frames, point_position

    fr = frames(model, list(model.qpos0))
    poses, offsets, jd = fr
    world: list[list[tuple[float, float]]] = [[] for _ in model.bodies]

    def anchor(b: int) -> tuple[float, float]:
        """Where body b hangs from its parent: its first hinge's anchor (fixed in the parent
        and in b), else its frame's origin before its joints."""
        body = model.bodies[b]
        for k in body.joints:
            if model.joints[k].kind == "hinge":
                return (jd[k][0], jd[k][1])
            break
        if body.parent < 0:
            return (offsets[b][0], offsets[b][1])
        px, py = poses[body.parent][:2]
        return (px + offsets[b][0], py + offsets[b][1])

    for b, body in enumerate(model.bodies):
        hinges = [k for k in body.joints if model.joints[k].kind == "hinge"]
        world[b].append((jd[hinges[-1]][0], jd[hinges[-1]][1]) if hinges else poses[b][:2])
        if body.parent >= 0:
            world[body.parent].append(anchor(b))
    for site in model.sites:
        if site.body >= 0:
            world[site.body].append(tuple(point_position(fr, site.body, site.pos)))
    shapes, anchors = [], []
    for b, points in enumerate(world):
        x, y, _, c, s = poses[b]
        local = [((px - x) * c + (py - y) * s, -(px - x) * s + (py - y) * c) for px, py in points]
        anchors.append(local[0])
        shapes.append(_hull([(round(u, 12), round(v, 12)) for u, v in local]))
    return shapes, anchors


class RobotScene:
    """The scene of any planar robot (fmu_src/robot's model; docs/log.md's /scene topic):
    one entity per body (its outline as a line, or a polygon for three or more points, and
    a sphere at its joint anchor), the sites, the end effector's trace and the reference
    circle, from the joint coordinates q (the plant's outputs, MJCF order)."""

    def __init__(self, model, trace_points: int = 200, encoding: str = "json",
                 circle: tuple[float, float, float] | None = None) -> None:
        self.model = model
        self.protobuf = encoding == "protobuf"
        self.shapes, self.anchors = body_shapes(model)
        self.trace: deque = deque(maxlen=trace_points)
        size = model.length_scale / max(1, len(model.bodies))
        self.link_width = 0.04 * size
        self.joint_size = 0.1 * size
        self.circle = None
        if circle is not None:
            n, (cx, cy, r) = 96, circle
            self.circle = [(cx + r * math.cos(2 * math.pi * i / n),
                            cy + r * math.sin(2 * math.pi * i / n)) for i in range(n)]

    def update(self, t_ns: int, q, ref: tuple[float, float] | None = None) -> bytes:
        from fmu_src.robot.kinematics import frames, point_position

        fr = frames(self.model, list(q))
        outlines, anchors = [], []
        for (x, y, _, c, s), shape, (u, v) in zip(fr[0], self.shapes, self.anchors,
                                                 strict=True):
            outlines.append([(x + c * a - s * b, y + s * a + c * b) for a, b in shape])
            anchors.append((x + c * u - s * v, y + s * u + c * v))
        sites = [point_position(fr, site.body, site.pos) for site in self.model.sites]
        if not all(math.isfinite(v) for points in outlines for p in points for v in p):
            return b""
        tip = sites[self.model.end_effector]
        self.trace.append((tip[0], tip[1]))
        if self.protobuf:
            return self._protobuf(t_ns, outlines, anchors, sites, tip, ref)
        return self._json(t_ns, outlines, anchors, sites, tip, ref)

    def _primitives(self, outlines, anchors, sites, tip, ref):
        """(entity id, lines [(kind, points, colour, thickness)], spheres [(x, y, d, colour)])
        in the order drawn."""
        w, j = self.link_width, self.joint_size
        out = []
        for b, (body, points, anchor) in enumerate(zip(self.model.bodies, outlines, anchors,
                                                        strict=True)):
            color = BODY_COLORS[b % len(BODY_COLORS)]
            kind = LINE_LOOP if len(points) >= 3 else LINE_STRIP
            # a welded body (a payload) is a point: drawn as a sphere in its colour
            spheres = [(anchor[0], anchor[1], j if body.joints else 0.8 * j,
                        JOINT_COLOR if body.joints else color)]
            out.append((f"body/{body.name}", [(kind, points, color, w)], spheres))
        out.append(("sites", [], [(x, y, 0.5 * j, SITE_COLOR) for x, y in sites]
                    + [(tip[0], tip[1], 0.8 * j, TRACE_COLOR)]))
        out.append(("trace", [(LINE_STRIP, list(self.trace), TRACE_COLOR, 0.3 * w)], []))
        if self.circle is not None:
            out.append(("reference", [(LINE_LOOP, self.circle, REFERENCE_COLOR, 0.3 * w)],
                        [] if ref is None else [(ref[0], ref[1], 0.5 * j, REFERENCE_COLOR)]))
        return out

    def _json(self, t_ns, outlines, anchors, sites, tip, ref) -> bytes:
        entities = [
            _entity(name, t_ns,
                    lines=[_line(kind, [_point(x, y) for x, y in points], color, width)
                           for kind, points, color, width in lines],
                    spheres=[_sphere(x, y, d, color) for x, y, d, color in spheres])
            for name, lines, spheres in self._primitives(outlines, anchors, sites, tip, ref)]
        return json.dumps({"deletions": [], "entities": entities},
                          separators=(",", ":")).encode()

    def _protobuf(self, t_ns, outlines, anchors, sites, tip, ref) -> bytes:
        """The same entities through the SDK's typed messages (a robot's scene is drawn 25
        times per simulated second: their cost is not the writer's bottleneck)."""
        m = _pb
        sec, nsec = divmod(t_ns, 1_000_000_000)
        stamp = m.Timestamp(sec=sec, nsec=nsec)
        upright = m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        identity = m.Pose(position=m.Vector3(x=0.0, y=0.0, z=0.0), orientation=upright)
        types = {LINE_STRIP: m.LinePrimitiveLineType.LineStrip,
                 LINE_LOOP: m.LinePrimitiveLineType.LineLoop}

        def color(c):
            return m.Color(r=c["r"], g=c["g"], b=c["b"], a=c["a"])

        entities = []
        for name, lines, spheres in self._primitives(outlines, anchors, sites, tip, ref):
            entities.append(m.SceneEntity(
                timestamp=stamp, frame_id=FRAME, id=name, lifetime=m.Duration(sec=0, nsec=0),
                lines=[m.LinePrimitive(type=types[kind], pose=identity, thickness=width,
                                       points=_pb_points(points), color=color(c))
                       for kind, points, c, width in lines],
                spheres=[m.SpherePrimitive(pose=m.Pose(position=m.Vector3(x=x, y=y, z=0.0),
                                                       orientation=upright),
                                           size=m.Vector3(x=d, y=d, z=d), color=color(c))
                         for x, y, d, c in spheres]))
        return m.SceneUpdate(entities=entities).encode()


# ----------------------------------------------------------------------------- the JSON schema
def _obj(title: str, props: dict, description: str = "") -> dict:
    return {"title": title, "description": description, "type": "object", "properties": props,
            "required": list(props)}


_NUM = {"type": "number"}
_XYZ = {k: _NUM for k in "xyz"}
_VECTOR3 = _obj("foxglove.Vector3", _XYZ)
_POINT3 = _obj("foxglove.Point3", _XYZ)
_QUAT = _obj("foxglove.Quaternion", {k: _NUM for k in "xyzw"})
_POSE = _obj("foxglove.Pose", {"position": _VECTOR3, "orientation": _QUAT})
_COLOR = _obj("foxglove.Color", {k: _NUM for k in "rgba"})
_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_DURATION = {"type": "object", "title": "duration",
             "properties": {"sec": {"type": "integer"},
                            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_LINE = _obj("foxglove.LinePrimitive", {
    "type": {"title": "foxglove.LineType", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST",
             "oneOf": [{"title": "LINE_STRIP", "const": 0}, {"title": "LINE_LOOP", "const": 1},
                       {"title": "LINE_LIST", "const": 2}]},
    "pose": _POSE, "thickness": _NUM, "scale_invariant": {"type": "boolean"},
    "points": {"type": "array", "items": _POINT3}, "color": _COLOR,
    "colors": {"type": "array", "items": _COLOR},
    "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}},
}, "A primitive representing a series of points connected by lines")
_SPHERE = _obj("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR},
               "A primitive representing a sphere or ellipsoid")
_ANY_ARRAY = {"type": "array", "items": {"type": "object"}}
_ENTITY = _obj("foxglove.SceneEntity", {
    "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
    "lifetime": _DURATION, "frame_locked": {"type": "boolean"},
    "metadata": {"type": "array", "items": _obj("foxglove.KeyValuePair", {
        "key": {"type": "string"}, "value": {"type": "string"}})},
    "arrows": _ANY_ARRAY, "cubes": _ANY_ARRAY, "spheres": {"type": "array", "items": _SPHERE},
    "cylinders": _ANY_ARRAY, "lines": {"type": "array", "items": _LINE},
    "triangles": _ANY_ARRAY, "texts": _ANY_ARRAY, "models": _ANY_ARRAY,
}, "A visual element in a 3D scene")
SCENE_UPDATE_SCHEMA = _obj("foxglove.SceneUpdate", {
    "deletions": {"type": "array", "items": {"type": "object"}},
    "entities": {"type": "array", "items": _ENTITY},
}, "An update to the entities displayed in a 3D scene")

LOG_SCHEMA = _obj("foxglove.Log", {
    "timestamp": _TIME,
    "level": {"title": "foxglove.LogLevel", "description": "1 DEBUG, 2 INFO, 3 WARNING, "
              "4 ERROR, 5 FATAL", "type": "integer", "minimum": 0, "maximum": 5},
    "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
    "line": {"type": "integer", "minimum": 0},
}, "A log message")


def schema_bytes(schema: dict) -> bytes:
    return json.dumps(schema, separators=(",", ":")).encode()
