"""The hand-written C oscillator FMU of ``tests/data/oscillator_fmu`` built and zipped for the
tests, its equations written again as a CasADi model, and FMU archives that are broken on
purpose.

The oscillator is ``x' = v``, ``v' = (F - k x - k3 x^3 - c v) / m`` with outputs ``y = x`` and
``a = v'``; its parameters are ``m = 2``, ``k = 8``, ``c = 1.2``, ``k3 = 0.5`` and its input
``F`` starts at 1.
"""

from __future__ import annotations

import shutil
import subprocess
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import casadi as ca

from optdisc import Parameter, Plant, TrimSpec

DATA = Path(__file__).resolve().parent / "data" / "oscillator_fmu"
CC = shutil.which("cc") or shutil.which("gcc")
DEFAULTS = {"m": 2.0, "k": 8.0, "c": 1.2, "k3": 0.5}
F_START = 1.0


def headers_dir() -> Path:
    """The FMI 2.0 headers shipped with FMPy (as the FMU exporter uses them)."""
    from optdisc.export.fmu import fmi_headers_dir

    return fmi_headers_dir()


def model_description(*, directional: bool = True) -> ET.ElementTree:
    """The modelDescription, with ``providesDirectionalDerivative`` as asked."""
    tree = ET.parse(DATA / "modelDescription.xml")
    me = tree.getroot().find("ModelExchange")
    me.set("providesDirectionalDerivative", "true" if directional else "false")
    return tree


def build(folder: Path, name: str, *, directional: bool = True, defines=(),
          tree: ET.ElementTree | None = None, platform: str = "linux64") -> Path:
    """Compile the oscillator with ``defines`` (``-D`` macros of oscillator.c) into
    ``folder/name.fmu`` with the binary under ``binaries/<platform>/``."""
    work = folder / f"{name}.d"
    binaries = work / "binaries" / platform
    binaries.mkdir(parents=True)
    (tree or model_description(directional=directional)).write(
        work / "modelDescription.xml", encoding="UTF-8", xml_declaration=True)
    subprocess.run([CC, "-shared", "-fPIC", "-O2", *(f"-D{d}" for d in defines),
                    f"-I{headers_dir()}", "-o", str(binaries / "oscillator.so"),
                    str(DATA / "oscillator.c"), "-lm"], check=True, capture_output=True)
    return pack(work, folder / f"{name}.fmu")


def pack(work: Path, path: Path) -> Path:
    """Zip the folder ``work`` as the FMU ``path``."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for file in sorted(work.rglob("*")):
            if file.is_file():
                zf.write(file, file.relative_to(work).as_posix())
    return path


def casadi_plant(**overrides) -> Plant:
    """The oscillator's equations as a CasADi plant (the same model as the FMU)."""
    p = {**DEFAULTS, **overrides}
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("F")
    acc = (u - p["k"] * x[0] - p["k3"] * x[0] ** 3 - p["c"] * x[1]) / p["m"]
    return Plant(x, u, ca.vertcat(x[1], acc), ca.vertcat(x[0], acc), name="oscillator",
                 state_names=("x", "v"), input_names=("F",), output_names=("y", "a"),
                 trim=TrimSpec(fixed={"F": F_START}),
                 parameters=[Parameter(k, float(v)) for k, v in p.items()])
