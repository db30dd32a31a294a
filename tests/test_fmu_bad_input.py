"""Bad FMUs: each gets an OptdiscError naming the file (and the variable where there is one);
the CLI exits 2 with one ``optdisc: error:`` line and writes nothing. The files are real: a
zip of garbage, archives without or with a broken modelDescription, the hand-written C FMU
built for another platform, as co-simulation only, or compiled to return fmi2Error or NaN or
with its equations rounded (a table too coarse for the central differences' J)."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

fmpy = pytest.importorskip("fmpy")

from _oscillator_fmu import CC, build, model_description, pack  # noqa: E402

from optdisc import load_plant  # noqa: E402
from optdisc.errors import (  # noqa: E402
    FmuError,
    ModelNotFoundError,
    TrimError,
    UnknownParameterError,
)
from optdisc.model.fmi import FmuSelection, load_fmu_plant, read_fmu  # noqa: E402

pytestmark = pytest.mark.skipif(CC is None or fmpy.platform != "linux64",
                                reason="needs a C compiler and linux64 FMU binaries")

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def bad(tmp_path_factory):
    """name -> path of each broken FMU."""
    d = tmp_path_factory.mktemp("bad_fmus")
    out = {"good": build(d, "good"),
           "error": build(d, "error", defines=("OSC_FAIL_ERROR",)),
           "nan": build(d, "nan", defines=("OSC_FAIL_NAN",)),
           "rough": build(d, "rough", directional=False, defines=("OSC_ROUGH=1e-12",)),
           "win64": build(d, "win64", platform="win64")}
    garbage = d / "garbage.fmu"
    garbage.write_bytes(b"this is not a zip archive\n" * 20)
    out["garbage"] = garbage
    empty = d / "empty.d"
    (empty / "binaries" / "linux64").mkdir(parents=True)
    (empty / "binaries" / "linux64" / "oscillator.so").write_bytes(b"\0")
    out["no_description"] = pack(empty, d / "no_description.fmu")
    tree = model_description()  # a ScalarVariable without its valueReference
    del tree.getroot().find("ModelVariables")[4].attrib["valueReference"]
    out["missing_attribute"] = build(d, "missing_attribute", tree=tree)
    cut = d / "cut.d"
    cut.mkdir()
    text = ET.tostring(model_description().getroot(), encoding="unicode")
    (cut / "modelDescription.xml").write_text(text[:900])  # cut off inside an element
    out["malformed"] = pack(cut, d / "malformed.fmu")
    tree = model_description()  # Co-Simulation only
    root = tree.getroot()
    me = root.find("ModelExchange")
    me.tag = "CoSimulation"
    out["cs_only"] = build(d, "cs_only", tree=tree)
    return out


@pytest.mark.parametrize("name, needles", [
    ("garbage", ["garbage.fmu", "not a readable zip archive"]),
    ("no_description", ["no_description.fmu", "no modelDescription.xml"]),
    ("missing_attribute", ["missing_attribute.fmu", "malformed", "valueReference"]),
    ("malformed", ["malformed.fmu", "malformed"]),
    ("cs_only", ["cs_only.fmu", "co-simulation-only", "Model Exchange"]),
    ("win64", ["win64.fmu", "binaries/linux64/oscillator.so", "win64"]),
])
def test_unreadable_fmus_are_refused(bad, name, needles):
    with pytest.raises(FmuError) as info:
        read_fmu(bad[name])
    for n in needles:
        assert n in str(info.value), (n, str(info.value))


def test_missing_file():
    with pytest.raises(ModelNotFoundError, match="nowhere.fmu.*does not exist"):
        load_plant("nowhere.fmu")


def test_fmi2error_and_nan_at_the_trim(bad):
    with pytest.raises(FmuError, match=r"error\.fmu.*fmi2Error.*x=0, v=0, F=1"):
        load_plant(str(bad["error"])).trim()
    with pytest.raises(FmuError, match=r"nan\.fmu.*derivative der\(v\) is nan"):
        load_plant(str(bad["nan"])).trim()


def test_trim_without_equilibrium(bad):
    """Without springs and with a force there is no equilibrium: the trim fails, naming the
    FMU."""
    with pytest.raises(TrimError, match=r"good\.fmu.*trim did not converge"):
        load_plant(str(bad["good"]), {"k": 0.0, "k3": 0.0}).trim()


def test_unknown_names(bad):
    path = bad["good"]
    for selection, needle in ((FmuSelection(outputs=("z",)), "no real output 'z'"),
                              (FmuSelection(trim_free=("x",)), "--trim-free names 'x'"),
                              (FmuSelection(trim_fix=(("q", 1.0),)), "--trim-fix names 'q'")):
        with pytest.raises(UnknownParameterError, match=needle) as info:
            load_fmu_plant(path, None, selection)
        assert "good.fmu" in str(info.value)


def run_cli(*argv, cwd):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "optdisc", *map(str, argv)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=300)


MAP = ("map", "--fs", "20", "--grid", "k=6:10:2", "--formula", "AB2")


@pytest.mark.parametrize("name, argv, needles", [
    ("garbage", MAP, ["garbage.fmu", "zip"]),
    ("good", MAP + ("--inputs", "G"), ["good.fmu", "'G'", "F"]),
    ("nan", ("design", "--fs", "20"), ["nan.fmu", "der(v)"]),
    ("error", ("evaluate", "--fs", "20", "--formula", "AB2"), ["error.fmu", "fmi2Error"]),
    ("rough", ("evaluate", "--fs", "20", "--formula", "AB2"),
     ["rough.fmu", "from its linearization by central differences", "limit 1e-06"]),
])
def test_cli_exit_2_without_traceback_and_writes_nothing(bad, tmp_path, name, argv, needles):
    """A map whose model cannot be loaded writes no map (a map of a loadable model records
    failed points instead)."""
    out = tmp_path / "out"
    res = run_cli(argv[0], bad[name], *argv[1:],
                  *(("--out", out) if argv[0] in ("map", "codegen") else ()), cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert res.stderr.startswith("optdisc: error: ") and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    for n in needles:
        assert n in res.stderr, (n, res.stderr)
    assert not out.exists() or not any(out.iterdir())
    assert res.stdout == ""


def test_fmi3_refused(tmp_path):
    """CasADi's own FMU export writes FMI 3.0, which is refused by name."""
    import casadi as ca

    dae = ca.DaeBuilder("lag")
    x = dae.add("x", "local", "continuous", {"start": 0.0})
    u = dae.add("u", "input", {"start": 1.0})
    y = dae.add("y", "output")
    dae.eq(dae.der(x), -x + u)
    dae.eq(y, x)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        files = dae.export_fmu({"no_warning": True})
        path = dae.pack_fmu(files, {})
    finally:
        os.chdir(cwd)
    with pytest.raises(FmuError, match="FMI 3.0 FMU; optdisc loads FMI 2.0"):
        read_fmu(tmp_path / path)


def test_fmi2error_in_a_simulation(bad):
    """A simulation from a given operating point of an FMU that fails names the FMU."""
    import optdisc

    op = optdisc.OperatingPoint(x0=[0.1, 0.0], u0=[1.0], y0=[0.1, 0.0], residual=0.0,
                                residuals={}, free=())
    with pytest.raises(optdisc.ModelError, match=r"error\.fmu.*failed during the simulation"):
        optdisc.simulate(load_plant(str(bad["error"])), 20.0, [1.5, 1.5], 2,
                         operating_point=op, t_end=0.5)
