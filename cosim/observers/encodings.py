"""The binary encoding of the instance topics: one protobuf message per communication point.

Each instance's topic has a protobuf schema of its own, `fivebar.<model identifier>`, with
one `double` field per logged FMI variable, numbered 1.. in the order of the JSON encoding's
fields. Protobuf was chosen over ros2msg + CDR by measurement (benchmarks/bench_log.py): both
cost the same to encode here (the rows arrive as float64 already), CDR is 10 % smaller before
compression, but ros2msg field names must be lower case (`^[a-z][a-z0-9_]*$`, no `__`, no
trailing `_`), which would rename `x_E`, and `/scene` and `/log` are protobuf anyway (the
Foxglove SDK's typed messages), so the file is one family of encodings.

Field names (the mangling, stable for a given FMU): an FMI name that is a protobuf
identifier is kept as it is; otherwise every character outside [A-Za-z0-9_] becomes `_`,
`f_` is put in front of a name that does not start with a letter, and a name already taken
(by a variable whose FMI name it is, or by an earlier mangled name) gets `_2`, `_3`, ...
(`Kp[1,1]` -> `Kp_1_1_`, `der(x)` -> `der_x_`, `1x` -> `f_1x`).
The FMI name itself is the field's `json_name` (so protobuf's JSON mapping prints the FMI
names), and the channel's metadata `fivebar.fields` lists, per field, the FMI name, the field
name, unit, causality and description (a JSON array).

Encoding (no protobuf library, the schema below too): a message is, for each field in order, its
tag (varint of number << 3 | 1, one byte up to field 15, two up to 2047) and the value as 8
little-endian bytes. A batch of rows is encoded at once into a preset byte array in which the
tags never change: one strided copy per tag width.
"""

from __future__ import annotations

import json
import re

import numpy as np

PACKAGE = "fivebar"
_IDENT = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
_NOT_IDENT = re.compile(r"[^A-Za-z0-9_]")
MAX_FIELDS = 2047  # two-byte tags at most: one strided copy per tag width


def field_names(fmi_names: list[str]) -> list[str]:
    """The protobuf field name of each FMI name (the mangling described above)."""
    # names that are identifiers are kept and reserved first: a mangled name never takes one
    # (protobuf refuses a field named like another field's json_name)
    taken = {name for name in fmi_names if _IDENT.match(name)}
    out = []
    for name in fmi_names:
        if _IDENT.match(name):
            out.append(name)
            continue
        base = _NOT_IDENT.sub("_", name)
        if not (base[:1].isascii() and base[:1].isalpha()):
            base = f"f_{base}"
        candidate, n = base, 1
        while candidate in taken:
            n += 1
            candidate = f"{base}_{n}"
        taken.add(candidate)
        out.append(candidate)
    return out


def schema_name(model_identifier: str) -> str:
    return f"{PACKAGE}.{model_identifier}"


def file_descriptor_set(model_identifier: str, fields: list[dict[str, str]]) -> bytes:
    """The serialized FileDescriptorSet of an instance topic's message (MCAP schema data).

    Written by hand, field by field in number order as protobuf serializes it (the test
    compares it with google.protobuf's descriptor_pb2, byte for byte): importing
    descriptor_pb2 would add 20 ms of CPU (a tenth) to the writer process's start-up."""
    if not _IDENT.match(model_identifier):
        raise ValueError(f"model identifier {model_identifier!r} is not an identifier: it "
                         "cannot name a protobuf message; log with --log-encoding json")
    if len(fields) > MAX_FIELDS:
        raise ValueError(f"{model_identifier}: {len(fields)} logged variables; the protobuf "
                         f"encoding takes at most {MAX_FIELDS}: log it with --log-encoding json")
    message = _string(1, model_identifier)  # DescriptorProto.name
    for number, (spec, name) in enumerate(
            zip(fields, field_names([s["name"] for s in fields]), strict=True), start=1):
        # FieldDescriptorProto: name 1, number 3, label 4 (LABEL_OPTIONAL = 1),
        # type 5 (TYPE_DOUBLE = 1), json_name 10
        field = (_string(1, name) + _key(3, 0) + varint(number) + _key(4, 0) + varint(1)
                 + _key(5, 0) + varint(1) + _string(10, spec["name"]))
        message += _bytes(2, field)  # DescriptorProto.field
    file = (_string(1, f"{PACKAGE}/{model_identifier}.proto") + _string(2, PACKAGE)
            + _bytes(4, message) + _string(12, "proto3"))  # FileDescriptorProto
    return _bytes(1, file)  # FileDescriptorSet.file


def varint(value: int) -> bytes:
    """Protobuf's base-128 varint of a non-negative int (also the scene's encoder's)."""
    out = bytearray()
    while value >= 0x80:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _key(number: int, wire_type: int) -> bytes:
    return varint(number << 3 | wire_type)


def _bytes(number: int, payload: bytes) -> bytes:
    return _key(number, 2) + varint(len(payload)) + payload


def _string(number: int, text: str) -> bytes:
    return _bytes(number, text.encode())


def fields_metadata(fields: list[dict[str, str]]) -> str:
    """Channel metadata `fivebar.fields`: what the JSON schema says of each field."""
    return json.dumps([{"name": s["name"], "field": pb, "unit": s["unit"],
                        "causality": s["causality"], "description": s["description"]}
                       for s, pb in zip(fields, field_names([s["name"] for s in fields]),
                                        strict=True)])


def _tag(number: int) -> bytes:
    return _key(number, 1)  # wire type 1: 64-bit


class ProtoRows:
    """Encodes rows of `width` float64 values into protobuf messages of fields 1..width."""

    def __init__(self, width: int, capacity: int) -> None:
        tags = [_tag(n) for n in range(1, width + 1)]
        self.size = sum(len(t) + 8 for t in tags)  # bytes per message
        self.capacity = max(1, capacity)
        self.buffer = np.zeros((self.capacity, self.size), dtype=np.uint8)
        # (first column, last column + 1, byte offset of the first value, bytes per field)
        self.groups: list[tuple[int, int, int, int]] = []
        offset = 0
        for col, tag in enumerate(tags):
            self.buffer[:, offset:offset + len(tag)] = np.frombuffer(tag, dtype=np.uint8)
            stride = len(tag) + 8
            if self.groups and self.groups[-1][3] == stride:
                lo, _, start, _ = self.groups[-1]
                self.groups[-1] = (lo, col + 1, start, stride)
            else:
                self.groups.append((col, col + 1, offset + len(tag), stride))
            offset += stride

    def encode(self, values: np.ndarray) -> bytes:
        """values: (count, width) float64 -> count messages back to back (`size` bytes each)."""
        count = values.shape[0]
        if count > self.capacity:
            raise ValueError(f"{count} rows in a batch of at most {self.capacity}")
        for lo, hi, start, stride in self.groups:
            view = np.ndarray((count, hi - lo), dtype="<f8", buffer=self.buffer,
                              offset=start, strides=(self.size, stride))
            view[...] = values[:, lo:hi]
        return self.buffer[:count].tobytes()


def described(description: str, unit: str) -> str:
    """A field's description with its unit, `... [rad]`: the FMUs' descriptions already end
    with their unit (`Angle of actuated joint 11 from the x axis [rad]`), which is then not
    said twice."""
    description = description.strip()
    if not unit or description.endswith(f"[{unit}]"):
        return description
    return f"{description} [{unit}]".strip()

