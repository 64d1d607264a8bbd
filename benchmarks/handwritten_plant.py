"""The retired hand-written native FiveBarPlant, built from benchmarks/c/handwritten_plant/.

Until the native FiveBarPlant became the generic plant of fmu_src/robots/fivebar.xml (behind
today's variables, fmu_src/native/plant_contract.py), `fivebar build --native` compiled
plant_model.c on c/five_bar.c. That model is kept here, out of the product, as the baseline
of the benchmarks and the oracle of tests/test_native_plant_file.py (today's trajectories):
`build_handwritten_plant(out_dir)` writes the FMU it made, with the same model description
(its GUID from these sources), from the pythonfmu description and the shared C files of
fmu_src/native/c/ (five_bar.c, the glue) that the controller and trajectory still use.
Its passive friction acts on the relative rates, as the file's hinge damping (the
hand-written model's semantics since it changed to the file's).
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
import zipfile
from pathlib import Path

from fmu_src import build as python_build
from fmu_src.native import build as native_build
from fmu_src.native import description

HERE = Path(__file__).resolve().parent / "c" / "handwritten_plant"
SOURCES = ("text_format.c", "five_bar.c", "fmi2_glue.c", "step_check.c",
           "five_bar_dynamics.c", "plant_model.c", "model_variables.c")
HEADERS = ("portable.h", "text_format.h", "five_bar.h", "fmi2_glue.h", "messages.h",
           "step_check.h")


def build_handwritten_plant(out_dir: Path) -> Path:
    """FiveBarPlant.fmu of the hand-written model into out_dir (not validated by fmpy:
    a baseline, not a product); returns its path."""
    from fmpy import platform, sharedLibraryExtension

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / "FiveBarPlant.fmu"
    with tempfile.TemporaryDirectory(prefix="handwritten_plant_") as tmp:
        stage = Path(tmp)
        python_fmu = python_build.build_fmu(python_build.PLANT, stage / "python", guard=False)
        with zipfile.ZipFile(python_fmu) as z:
            python_xml = z.read(python_build.MODEL_DESCRIPTION)
        sources = stage / "sources"
        sources.mkdir()
        for name in (*SOURCES[:4], *HEADERS):
            shutil.copy2(native_build.C_DIR / name, sources / name)
        for name in ("five_bar_dynamics.c", "five_bar_dynamics.h", "plant_model.c",
                     "plant_model.h"):
            shutil.copy2(HERE / name, sources / name)
        for name in native_build.FMI_HEADERS:
            shutil.copy2(native_build.fmi_headers_dir() / name, sources / name)
        digest = hashlib.sha256(b"".join((sources / n).read_bytes()
                                         for n in sorted(p.name for p in sources.iterdir())))
        xml = description.native_model_description(python_xml, list(SOURCES),
                                                   digest.hexdigest())
        (sources / "five_bar_parameters.h").write_text(description.parameters_header())
        (sources / "model_config.h").write_text(description.config_header(xml,
                                                                          "plant_model.h"))
        (sources / "model_variables.c").write_text(description.variables_source(xml))
        binary = f"binaries/{platform}/FiveBarPlant{sharedLibraryExtension}"
        native_build.compile_binary(sources, stage / binary, list(SOURCES))
        with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr(python_build.MODEL_DESCRIPTION, xml)
            z.write(stage / binary, binary)
    return target
