"""What the FMU tests share: optdisc's own stepping of a CasADi plant with a family's frame
function (what the frame and real-time FMUs' runs are compared with), and FMPy's build of a
source FMU's binary."""

from __future__ import annotations

import zipfile

import numpy as np

from optdisc.families.registry import get_family


def family_frames(plant, fs, family, beta, U):
    """The frames of ``family`` (a family or its number of steps) with coefficients ``beta``
    at ``fs`` from the trim, the derivative memory started at the trim's derivative (as the
    FMUs' initialization), on the sampled inputs ``U[k]``: rows ``x_k`` for k = 0..len(U)."""
    op = plant.trim()
    fam = get_family(family)
    step = fam.frame_function(plant.n)
    lags = fam.derivative_memory
    x = op.x0.copy()
    hist = np.tile(plant.rhs(op.x0, op.u0), lags)
    X = [x]
    for u in U:
        xdot = plant.rhs_function(x, u).full().ravel()
        x = step(x, xdot, hist, beta, 1.0 / fs).full().ravel()
        hist = np.concatenate([xdot, hist[:-plant.n]]) if lags > 1 else xdot
        X.append(x)
    return np.array(X)


def build_with_fmpy(src_fmu, tmp_path):
    """The source FMU ``src_fmu`` (no binaries/) unzipped in ``tmp_path / "unzipped"`` with
    its binary built by FMPy's CMake step; the folder."""
    from fmpy.build import build_platform_binary

    unz = tmp_path / "unzipped"
    with zipfile.ZipFile(src_fmu) as zf:
        assert not [n for n in zf.namelist() if n.startswith("binaries/")]
        zf.extractall(unz)
    (tmp_path / "build").mkdir()
    build_platform_binary(unz, build_dir=tmp_path / "build")
    return unz
