"""Printed figures show what decides them: spectral radii near 1 with their distance from 1,
and every step weight of an s-step design."""

import pytest

from optdisc.cli import main
from optdisc.numerics.lyapunov import STABILITY_MARGIN, format_radius


@pytest.mark.parametrize("rho,text", [
    (0.5, "0.500000"),
    (1.2, "1.200000"),
    (1 - 3e-7, "1.000000 (1 - 3e-07)"),
    (1 - 0.5 * STABILITY_MARGIN, "1.000000 (1 - 5e-10, within the stability margin 1e-09 of 1)"),
    (1.0, "1.000000 (exactly 1)"),
    (1 + 2e-12, "1.000000 (1 + 2e-12)"),
])
def test_format_radius_tells_a_radius_from_one(rho, text):
    assert format_radius(rho) == text


def test_evaluate_prints_the_distance_from_one(capsys):
    # the input model's pole -1e-3 rad/s at 30 Hz: a mode exp(-1e-3/30) = 1 - 3.3e-5
    code = main(["evaluate", "spring_mass", "--fs", "30", "--formula", "ab2", "--input-pole",
                 "-1e-3"])
    out = capsys.readouterr().out
    assert code == 0
    assert "spectral radius of Phi_bar: 0.999967 (1 - 3.3e-05) (stable)" in out


def test_design_prints_every_step_weight(capsys):
    code = main(["design", "spring_mass", "--fs", "30", "--steps", "3", "--starts", "0"])
    out = capsys.readouterr().out
    assert code == 0
    for j in range(3):
        assert f"  B{j} = [" in out, out
