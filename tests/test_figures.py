"""Figures: units come from the model, and no legend or text box covers the data.

The figures are read back from the ``matplotlib.figure.Figure`` objects the plotting functions
build (titles, axis labels, the positions of drawn artists in display coordinates)."""

import casadi as ca
import numpy as np
import pytest
from _maps import synthetic_map
from matplotlib.backends.backend_agg import FigureCanvasAgg

from optdisc import Plant, SignalInfo
from optdisc.analysis.plotting import (
    plot_step_responses,
    squared_unit,
    step_responses_figure,
    time_history_figure,
)
from optdisc.analysis.simulate import simulate
from optdisc.model.loading import load_plant


@pytest.fixture(scope="module")
def rotor():
    return load_plant("rotor", {})


def _cart(units: bool) -> Plant:
    """A damped mass on a spring, position [m] out, force [N] in (or no units declared)."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("F")
    signals = ({"pos": SignalInfo("m"), "vel": SignalInfo("m/s"), "F": SignalInfo("N")}
               if units else {})
    return Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -4.0 * x[0] - 0.8 * x[1] + u),
                 outputs=x[0], name="cart", state_names=("pos", "vel"), input_names=("F",),
                 output_names=("pos",), signals=signals)


def _draw(fig):
    FigureCanvasAgg(fig)
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def _texts(fig):
    """Every legend and free text (title text included) of the figure, as strings."""
    out = [t.get_text() for t in fig.texts]
    if fig._suptitle is not None:
        out.append(fig._suptitle.get_text())
    for ax in fig.axes:
        out += [ax.get_title(loc) for loc in ("left", "center", "right")]
        out += [t.get_text() for t in ax.texts]
    return "\n".join(out)


def _covering(fig):
    """(box text, line label) pairs where a legend or a text box of the figure covers a
    visible point of a data line (lines densified to 20 points per segment, so a segment
    crossing a box is caught too)."""
    renderer = _draw(fig)
    boxes = []
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is not None:
            boxes.append(("legend", leg.get_window_extent(renderer)))
        boxes += [(t.get_text(), t.get_window_extent(renderer)) for t in ax.texts]
    boxes += [("figure legend", leg.get_window_extent(renderer)) for leg in fig.legends]
    boxes += [(t.get_text(), t.get_window_extent(renderer)) for t in fig.texts]
    hits = []
    for ax in fig.axes:
        frame = ax.get_window_extent(renderer)
        for line in ax.lines:
            xy = np.asarray(line.get_xydata(), dtype=float)
            if len(xy) < 3:
                continue  # reference lines and markers
            s = np.linspace(0.0, 1.0, 20, endpoint=False)
            dense = (xy[:-1, None, :] * (1 - s[None, :, None])
                     + xy[1:, None, :] * s[None, :, None]).reshape(-1, 2)
            dense = dense[np.all(np.isfinite(dense), axis=1)]
            pts = line.get_transform().transform(dense)
            inside = ((pts[:, 0] >= frame.x0) & (pts[:, 0] <= frame.x1)
                      & (pts[:, 1] >= frame.y0) & (pts[:, 1] <= frame.y1))
            pts = pts[inside]
            for text, box in boxes:
                if np.any((pts[:, 0] > box.x0) & (pts[:, 0] < box.x1)
                          & (pts[:, 1] > box.y0) & (pts[:, 1] < box.y1)):
                    hits.append((text, line.get_label()))
    return hits


def test_time_history_units_come_from_the_model(rotor):
    res = simulate(rotor, 30.0, 1.5, 2, None, "step:3deg@0.05", 0.5)
    fig = time_history_figure(res, units=rotor.units, degrees=False)
    assert [ax.get_ylabel() for ax in fig.axes] == ["beta [rad]", "zeta [rad]"]
    head = _texts(fig)
    assert "step of 0.0524 rad in theta" in head and "rad$^2$ s" in head
    assert "model units" not in head
    fig = time_history_figure(res, units=rotor.units, degrees=True)
    assert [ax.get_ylabel() for ax in fig.axes] == ["beta [deg]", "zeta [deg]"]
    head = _texts(fig)
    # the error integral stays in the model's units: J is computed in rad
    assert "step of 3 deg in theta" in head and "rad$^2$ s" in head


@pytest.mark.parametrize("declared", [True, False])
def test_time_history_of_a_model_in_metres_says_metres(declared):
    plant = _cart(declared)
    res = simulate(plant, 20.0, 1.5, 2, None, "step:0.5@0.05", 1.0)
    # degrees=True converts angles only: nothing here is declared in rad
    fig = time_history_figure(res, units=plant.units, degrees=True)
    head = _texts(fig)
    assert "rad" not in head and "deg" not in head
    if declared:
        assert fig.axes[0].get_ylabel() == "pos [m]"
        assert "step of 0.5 N in F" in head and "m$^2$ s" in head
    else:
        assert fig.axes[0].get_ylabel() == "pos [model units]"
        assert "step of 0.5 model units in F" in head and "output units$^2$ s" in head


def test_squared_unit():
    assert squared_unit(["rad", "rad"], tex=False) == "rad² s"
    assert squared_unit(["m", "rad"], tex=False) == "output units² s"
    assert squared_unit(["m", ""], tex=False) == "output units² s"


def test_time_history_text_does_not_cover_the_data(rotor):
    # AB2 at 30 Hz diverges within 10 s: the shaded stretch, its label, the legend and a
    # note; on fixed axes the simulation also leaves them (the reproduction's Fig. 3)
    long = simulate(rotor, 30.0, 1.5, 2, None, "step:3deg@0.05", 10.0)
    assert long.diverged
    fig = time_history_figure(long, units=rotor.units, note="UNSTABLE: a note\nsecond line")
    assert _covering(fig) == []
    assert "DIVERGED at t = " in _texts(fig)
    short = simulate(rotor, 30.0, 1.5, 2, None, "step:3deg@0.05", 1.0)
    fig = time_history_figure(short, units=rotor.units, ylims=[(4.2, 9.2), (-13.5, -5.2)],
                              note="UNSTABLE: spectral radius 1.0243 > 1")
    assert _covering(fig) == []
    assert "simulation leaves the axes at t = " in _texts(fig)


def _responses(diverged_second: bool):
    t = np.linspace(0.0, 4.0, 201)
    y = 1.0 - np.exp(-t) * np.cos(3.0 * t)
    wobble = y + 0.2 * np.sin(7.0 * t)
    bad = [None if tk > 2.0 else v for tk, v in zip(t, 5.0 * wobble)]
    return {
        "fs10-ab2": {"status": "ok", "label": "ab2", "t": t.tolist(),
                     "y": [[v] for v in y], "y_hat": [[v] for v in wobble],
                     "output_names": ["pos"], "diverged": False,
                     "units": {"pos": "m", "F": "N"}, "input_names": ["F"], "step": [0.5],
                     "step_time": 0.1},
        "fs10-euler": {"status": "ok", "label": "euler", "t": t.tolist(),
                       "y": [[v] for v in y],
                       "y_hat": [[v] for v in (bad if diverged_second else y)],
                       "output_names": ["pos"], "diverged": diverged_second,
                       "diverged_at": 2.0 if diverged_second else None},
    }


def test_study_step_plot_has_units_and_an_uncovered_legend(tmp_path):
    fig = step_responses_figure(_responses(True), title="s: step response at 10 Hz")
    assert fig.axes[0].get_ylabel() == "pos [m]"
    assert fig.axes[0].get_xlabel() == "time [s]"
    head = _texts(fig)
    assert "step of 0.5 N in F at t = 0.1 s" in head
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "euler (diverged at t = 2 s)" in labels
    assert _covering(fig) == []
    png = plot_step_responses(_responses(False), tmp_path / "step.png", title="s")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_study_responses_carry_the_models_units(tmp_path):
    # a study of a model that declares units: its journaled responses name them, so the step
    # plot labels the axes and the step in rad
    from optdisc.study.run import run_study
    from optdisc.study.spec import parse_study

    text = ('name = "rotor-units"\n[model]\nref = "rotor"\nparameters = { inflow = "frozen" }\n'
            '[design]\nrates = [35]\nformulas = []\ncompare = ["ab2"]\n'
            '[scenario]\nrates = [35]\nstep = { theta = 0.0524 }\nduration = 0.3\n')
    res = run_study(parse_study(text, source="s.toml"), tmp_path / "b", progress="none",
                    plots=True)
    assert (tmp_path / "b" / "step_fs35.png").stat().st_size > 0
    by = res.responses[35.0]
    fig = step_responses_figure(by, title="rotor-units: step response at 35 Hz")
    assert [ax.get_ylabel() for ax in fig.axes] == ["beta [rad]", "zeta [rad]"]
    assert "step of 0.0524 rad in theta at t = " in _texts(fig)


def test_map_radius_scale_shows_the_margin():
    # stable radii 0.95..1 beside a few strongly unstable points (2.3): the colour scale is
    # centred at 1 and spans the stable points' margin, so 0.97 and 0.99 get clearly
    # different blues; larger radii saturate (extend arrow)

    from optdisc.analysis.plotting import fidelity_map_figure, radius_norm

    fmap = synthetic_map(12, 9)
    rs = fmap.simulator_spectral_radius
    rs[-1, :] = 2.3
    norm, extend = radius_norm(rs)
    assert norm.vcenter == 1.0 and extend == "max"
    assert norm.vmin == pytest.approx(np.nanmin(rs)) and norm.vmax <= 1.2
    assert norm(0.99) - norm(float(np.nanmin(rs))) > 0.3
    fig = fidelity_map_figure(fmap)
    mesh = [c for c in fig.axes[1].collections if getattr(c, "norm", None) is not None
            and c.get_cmap().name == "coolwarm"]
    assert mesh and mesh[0].norm.vmax <= 1.2 and mesh[0].norm.vmin >= 0.8
    labels = {t.get_text() for t in fig.axes[1].texts}
    assert {"0.95", "0.99", "stability boundary"} <= labels  # margin and boundary contours


def test_map_line_plot_legend_is_off_the_data():

    from optdisc.analysis.plotting import fidelity_map_figure

    fig = fidelity_map_figure(synthetic_map(40, 1))
    assert _covering(fig) == []


def test_cost_vs_rate_axis_takes_the_models_units():
    from optdisc.analysis.plotting import cost_vs_rate_figure

    fig = cost_vs_rate_figure([20, 30, 40], {"AB2": [None, 0.1, 0.01]}, output_units=["m", "m"])
    assert fig.axes[0].get_ylabel() == "fidelity J [m$^2$ s] (log)"
    fig = cost_vs_rate_figure([20, 30], {"AB2": [0.2, 0.1]}, output_units=["rad", "rad/s"])
    assert fig.axes[0].get_ylabel() == "fidelity J [output units$^2$ s] (log)"
    assert _covering(fig) == []
