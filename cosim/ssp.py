"""What the SSP exporter and importer share: SSP 1.0 namespaces, file names, the XSDs.

SSP 1.0 (System Structure and Parameterization, Modelica Association, 2019) packs a system of
FMUs into a zip: `SystemStructure.ssd` (components, connectors, connections, parameter
bindings, default experiment) and anything it references, here `resources/*.fmu` and one
`.ssv` parameter set. FMPy ships the SSP 1.0 XML schemas; they are used to check both ways.
"""

from __future__ import annotations

from pathlib import Path

SSD_NAME = "SystemStructure.ssd"
NS = {
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping",
    "ssb": "http://ssp-standard.org/SSP1/SystemStructureSignalDictionary",
}
FMU_TYPE = "application/x-fmu-sharedlibrary"
SSV_TYPE = "application/x-ssp-parameter-set"
# SSP 1.0's DefaultExperiment has start and stop, no step: the step goes in an annotation
# (other tools ignore annotations they do not know; SSP 1.0, "Annotations")
ANNOTATION_TYPE = "org.fivebar-cosim"
FIVEBAR_NS = "urn:fivebar-cosim:ssp:1"
# FMI types -> SSP 1.0 type elements (ssc: on connectors, ssv: in parameter sets)
SSP_TYPES = ("Real", "Integer", "Boolean", "String")


def schema_dir() -> Path:
    """FMPy's copy of the SSP 1.0 XSDs."""
    import fmpy.ssp

    return Path(fmpy.ssp.__file__).parent / "schema"


def schema_errors(xml: bytes, schema_file: str) -> list[str]:
    """Errors of an SSD/SSV document against an SSP 1.0 schema ([] when valid)."""
    from lxml import etree

    schema = etree.XMLSchema(etree.parse(str(schema_dir() / schema_file)))
    doc = etree.fromstring(xml)
    if schema.validate(doc):
        return []
    return [f"line {e.line}: {e.message}" for e in schema.error_log]
