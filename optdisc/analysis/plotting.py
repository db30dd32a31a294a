"""PNG figures (matplotlib, Agg backend): time histories of a simulation, J and the designed
beta against the frame rate.

The J-against-rate and beta-against-rate drawings (:func:`draw_cost_vs_rate`,
:func:`draw_beta_vs_rate`) are used by the reproduction's figures and by a study bundle's
plots alike: a rate where a formula is unstable (J infinite) is a gap in its line and an
``x`` on the top edge of the axes, labelled "unstable"."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..errors import ConfigError  # noqa: E402
from ..outputs import check_output_file  # noqa: E402

__all__ = [
    "plot_time_history",
    "time_history_figure",
    "plot_step_responses",
    "step_responses_figure",
    "squared_unit",
    "plot_cost_vs_rate",
    "cost_vs_rate_figure",
    "plot_beta_vs_rate",
    "draw_cost_vs_rate",
    "draw_beta_vs_rate",
    "plot_fidelity_map",
    "fidelity_map_figure",
    "radius_norm",
    "MARGIN_LEVELS",
    "UNSTABLE_NOTE",
    "check_writable",
]

#: Legend/title wording of the unstable markers, the same in every figure.
UNSTABLE_NOTE = "x on the top edge: unstable, J infinite"
_UNSTABLE_Y = 0.97  # axes fraction of the first series' unstable markers
_UNSTABLE_DY = 0.03  # offset per further series, so markers of several series stay apart


def check_writable(path) -> Path:
    """Check the file ``path`` can be written (:func:`optdisc.outputs.check_output_file`) and
    create its folder."""
    p = check_output_file(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot write to {str(p.parent)!r}: {exc.strerror or exc}") from None
    return p


def _display_unit(unit: str, degrees: bool) -> tuple[float, str]:
    """The factor and the label unit a signal in ``unit`` is drawn with: angles (``rad``,
    ``rad/s``, ...) in degrees when ``degrees``; an undeclared unit is "model units"."""
    if degrees and (unit == "rad" or unit.startswith("rad/")):
        return 180.0 / math.pi, "deg" + unit[3:]
    return 1.0, unit or "model units"


def squared_unit(units, *, tex=True) -> str:
    """The unit of a squared-output integral (J, the error integral) for outputs declared in
    ``units``: ``"rad² s"`` when they share one declared unit, ``"output units² s"`` else."""
    units = set(units)
    base = units.pop() if len(units) == 1 and "" not in units else "output units"
    return f"{base}$^2$ s" if tex else f"{base}² s"


def _output_units(units, names) -> list[str]:
    units = dict(units or {})
    return [units.get(n, "") for n in names]


def _mark_exit(ax, t, yh, lo, hi):
    """Mark where a simulated trace leaves the axes ``[lo, hi]``: a triangle on the edge and
    the time in the panel's left title (outside the data). Returns the exit time or None."""
    with np.errstate(invalid="ignore"):
        out = np.isfinite(yh) & ((yh > hi) | (yh < lo))
    if not np.any(out):
        return None
    k = int(np.argmax(out))
    up = yh[k] > hi
    ax.plot([t[k]], [hi if up else lo], "^" if up else "v", color="C3", ms=9, clip_on=False,
            zorder=6)
    ax.set_title(f"simulation leaves the axes at t = {t[k]:.2f} s "
                 f"({'upward' if up else 'downward'} triangle)", loc="left", fontsize=9,
                 color="C3")
    return float(t[k])


def time_history_figure(result, *, units=None, title=None, degrees=True, ylims=None,
                        note=None):
    """The figure of :func:`plot_time_history` (a ``matplotlib.figure.Figure``, not saved).

    Text is kept off the data: the legend sits below the time axis with the note as its
    title, a divergence and a trace leaving the axes are named in the panel titles (the
    diverged stretch is shaded)."""
    from matplotlib.figure import Figure

    out_units = _output_units(units, result.output_names)
    in_units = _output_units(units, result.input_names)
    p = result.y.shape[1]
    fig = Figure(figsize=(7.5, 2.6 * p + (1.6 if note else 1.2)))
    axes = np.atleast_1d(fig.subplots(p, 1, sharex=True))
    t = result.t
    for i, ax in enumerate(axes):
        scale, shown = _display_unit(out_units[i], degrees)
        ax.plot(t, result.y[:, i] * scale, "k-", lw=1.6, label="accurate (nonlinear plant)")
        ax.plot(t, result.y_hat[:, i] * scale, "C3--", lw=1.3, drawstyle="steps-post"
                if result.hold == "zoh" else "default",
                label=f"simulation ({result.hold} output)")
        ax.set_ylabel(f"{result.output_names[i]} [{shown}]")
        ax.axvline(result.input.t0, color="0.6", lw=0.8, ls=":")
        ax.grid(alpha=0.3)
        if ylims is not None:
            lo, hi = ylims[i]
            ax.set_ylim(lo, hi)
            _mark_exit(ax, t, result.y_hat[:, i] * scale, lo, hi)
        if result.diverged:
            ax.axvspan(result.diverged_at, result.t_end, color="C3", alpha=0.15)
            ax.set_title(f"DIVERGED at t = {result.diverged_at:.3g} s (shaded: stopped)",
                         loc="right", fontsize=9, color="C3", weight="bold")
    axes[-1].set_xlabel("time [s]")
    axes[-1].set_xlim(0.0, result.t_end)
    leg = axes[-1].legend(loc="upper center", bbox_to_anchor=(0.5, -0.32 if p > 1 else -0.25),
                          ncol=2, fontsize=8, frameon=False, title=note, title_fontsize=9)
    if note:
        leg.get_title().set_color("C3")
    head = title or f"{result.model}: {result.fs:g} Hz, {result.steps}-step formula"
    J = ("diverged" if result.diverged
         else f"$\\int e^Te\\,dt$ = {result.error_integral:.3g} {squared_unit(out_units)}")
    sig = result.input
    what = "step" if sig.kind == "step" else "exponential input"
    amps = []
    for a, u in zip(sig.amplitude, in_units):
        scale, shown = _display_unit(u, degrees)
        amps.append(f"{a * scale:.3g} {shown}")
    fig.suptitle(f"{head}\n{what} of {', '.join(amps)} in {', '.join(result.input_names)} at "
                 f"t = {sig.t0:g} s (dotted line); {J}", fontsize=10)
    fig.tight_layout()
    return fig


def plot_time_history(result, path, *, units=None, title=None, degrees=True, ylims=None,
                      note=None):
    """Accurate (solid) and simulated (dashed, as held) outputs against time, one panel per
    output, written as a PNG.

    Parameters
    ----------
    result : optdisc.analysis.simulate.SimulationResult
    path : str or Path
        PNG file to write.
    units : mapping signal name -> unit, optional
        The model's declared units (:attr:`optdisc.model.plant.Plant.units`); they label the axes,
        the input step and the error integral. Undeclared signals are in "model units".
    title : str, optional
    degrees : bool
        Draw angles (signals declared in rad, rad/s, ...) in degrees.
    ylims : sequence of (lo, hi), optional
        Axis limits per output in the drawn units (to give several figures the same axes). A
        simulated trace leaving them is clipped and its exit marked and named.
    note : str, optional
        Extra text in a box (e.g. the linearized spectral radius of an unstable run).
    """
    path = check_writable(path)
    fig = time_history_figure(result, units=units, title=title, degrees=degrees, ylims=ylims,
                              note=note)
    fig.savefig(path, dpi=110)
    return path


def step_responses_figure(responses, *, title, units=None):
    """The figure of :func:`plot_step_responses` (not saved)."""
    from matplotlib.figure import Figure

    first = next(iter(responses.values()))
    outs = first["output_names"]
    units = units if units is not None else first.get("units")
    out_units = _output_units(units, outs)
    fig = Figure(figsize=(8, 2.8 * len(outs) + 1.1))
    axes = np.atleast_1d(fig.subplots(len(outs), 1, sharex=True))
    for k, (name, ax) in enumerate(zip(outs, axes)):
        yk = np.array([row[k] for row in first["y"]], dtype=float)
        ax.plot(first["t"], yk, color="k", lw=1.8, label="accurate (nonlinear)")
        for slot, (task_id, v) in enumerate(responses.items()):
            label = v.get("label", task_id)
            at = v.get("diverged_at") if v.get("diverged") else None
            if v.get("diverged"):
                label += " (diverged" + (f" at t = {at:.3g} s)" if at is not None else ")")
            color = f"C{slot % 10}"
            ax.plot(v["t"], [np.nan if row[k] is None else row[k] for row in v["y_hat"]],
                    ls="--", lw=1.0, color=color, label=label)
            if at is not None:  # where the simulation left the bounds
                ax.axvline(at, color=color, ls=":", lw=1.2)
        _, shown = _display_unit(out_units[k], False)
        ax.set_ylabel(f"{name} [{shown}]")
        ax.grid(True, alpha=0.3)
        # keep the axes on the accurate response (a diverging run would swamp it)
        lo, hi = float(np.nanmin(yk)), float(np.nanmax(yk))
        pad = 0.5 * (hi - lo) + 1e-12 * max(1.0, abs(hi))
        ax.set_ylim(lo - pad, hi + pad)
    axes[-1].set_xlabel("time [s]")
    axes[-1].legend(fontsize=7, ncol=2, loc="upper center", frameon=False,
                    bbox_to_anchor=(0.5, -0.3 if len(outs) > 1 else -0.22))
    step = first.get("step")
    names = first.get("input_names")
    what = ""
    if step is not None and names:
        in_units = _output_units(units, names)
        what = "; step of " + ", ".join(
            f"{a:.3g} {_display_unit(u, False)[1]} in {n}"
            for a, u, n in zip(step, in_units, names))
        if first.get("step_time") is not None:
            what += f" at t = {first['step_time']:g} s"
    dotted = ("; dotted: where a simulation diverged"
              if any(v.get("diverged") and v.get("diverged_at") is not None
                     for v in responses.values()) else "")
    fig.suptitle(f"{title}{what}\n(dashed: the real-time simulations{dotted})", fontsize=10)
    fig.tight_layout()
    return fig


def plot_step_responses(responses, path, *, title, units=None):
    """The accurate step response (solid) and the real-time simulations of several formulas
    (dashed) at one frame rate, one panel per output, written as a PNG.

    Parameters
    ----------
    responses : dict task id -> dict
        Responses as :func:`optdisc.study.run.run_response_task` returns them (``t``, ``y``,
        ``y_hat``, ``output_names``, ``label``, ``diverged``; optionally ``diverged_at``,
        ``units``, ``input_names``, ``step``, ``step_time``); the first gives the accurate
        trajectory. Non-finite simulated values (``None``) leave gaps.
    path : str or Path
    title : str
    units : mapping signal name -> unit, optional
        The model's declared units (default: the first response's ``units``).
    """
    path = check_writable(path)
    fig = step_responses_figure(responses, title=title, units=units)
    fig.savefig(path, dpi=110)
    return path


def draw_cost_vs_rate(ax, fs, J, *, label, color=None, slot=0, gap="unstable", **style):
    """Draw one formula's J against fs on ``ax`` (log axis); ``None`` or infinite entries
    (unstable) leave a gap and are marked by an ``x`` on the top edge of the axes.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    fs : sequence of float
    J : sequence of float or None
    label : str
        Legend label; the unstable markers get ``"<label>: unstable"`` (``"<label>: <gap>"``).
    color : str, optional
    slot : int
        Index of the series on these axes: its unstable markers sit ``slot`` steps below
        the top edge, so those of several series do not cover each other.
    gap : str
        What a gap means (``"unstable"``; ``"no design"`` for a designed family whose starts
        gave no converged design there).
    **style
        Passed to ``Axes.semilogy`` (default ``"o-"``, marker size 3.5).

    Returns
    -------
    matplotlib.lines.Line2D
        The J line.
    """
    fs = np.asarray(fs, dtype=float)
    y = np.array([np.nan if v is None else float(v) for v in J], dtype=float)
    y[~np.isfinite(y)] = np.nan
    kw = {"marker": "o", "ls": "-", "ms": 3.5, **style}
    line, = ax.semilogy(fs, y, color=color, label=label, **kw)
    ax.margins(y=0.15)  # headroom: the data stays below the unstable markers
    bad = np.isnan(y)
    if np.any(bad):
        ax.plot(fs[bad], np.full(int(bad.sum()), _UNSTABLE_Y - _UNSTABLE_DY * slot), ls="none",
                marker="x", ms=8, mew=2, color=line.get_color(), clip_on=False,
                transform=ax.get_xaxis_transform(), label=f"{label}: {gap}")
    return line


def draw_beta_vs_rate(ax, fs, beta, *, label, color=None, **style):
    """Draw one coefficient against fs on ``ax``; ``None`` entries (no design) are gaps.

    Returns
    -------
    matplotlib.lines.Line2D
    """
    y = np.array([np.nan if v is None else float(v) for v in beta], dtype=float)
    kw = {"marker": "o", "ls": "-", "ms": 3.5, **style}
    line, = ax.plot(np.asarray(fs, dtype=float), y, color=color, label=label, **kw)
    return line


def plot_cost_vs_rate(fs, series, path, *, marks=None, title=None, no_design=(),
                      output_units=()):
    """J against fs on a log axis, one line per formula; unstable rates are gaps marked with
    an x on the top edge (:func:`draw_cost_vs_rate`).

    Parameters
    ----------
    fs : sequence of float
    series : dict label -> sequence of float or None
    path : str or Path
    marks : sequence of (fs, text), optional
        Vertical reference lines.
    no_design : collection of str
        Labels of designed families: their gaps are rates without a converged design
        (marked "no design"), not instability.
    output_units : sequence of str
        The model's units of the outputs J integrates (:func:`squared_unit`).
    """
    path = check_writable(path)
    fig = cost_vs_rate_figure(fs, series, marks=marks, title=title, no_design=no_design,
                              output_units=output_units)
    fig.savefig(path, dpi=110)
    return path


def cost_vs_rate_figure(fs, series, *, marks=None, title=None, no_design=(), output_units=()):
    """The figure of :func:`plot_cost_vs_rate` (not saved)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.5, 4.8))
    ax = fig.subplots()
    many = len(series) > 10  # beyond ten lines the default cycle repeats its colours
    for i, (label, vals) in enumerate(series.items()):
        color = matplotlib.colormaps["tab20"](i % 20) if many else f"C{i}"
        draw_cost_vs_rate(ax, fs, vals, label=label, color=color, slot=i,
                          gap="no design" if label in no_design else "unstable")
    for x, text in marks or ():
        ax.axvline(x, color="0.5", lw=0.8, ls=":")
        ax.text(x, 0.9, text, rotation=90, va="top", ha="right", fontsize=8,
                transform=ax.get_xaxis_transform())
    ax.set_xlabel("frame rate fs [Hz]")
    ax.set_ylabel(f"fidelity J [{squared_unit(output_units)}] (log)")
    note = UNSTABLE_NOTE + (" or no design" if no_design else "")
    ax.set_title(f"{title or 'J against the frame rate'}; {note}", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7 if many else 8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return fig


def plot_beta_vs_rate(fs, betas, state_names, path, *, paper=None, title=None, label="two-step",
                      reference=(1.5, "AB2")):
    """Designed beta per state against fs (``None`` rows: no design), with reference points.

    Parameters
    ----------
    paper : dict fs -> sequence, optional
        Published coefficients in our state order, drawn as large markers.
    reference : (float, str)
        A horizontal reference line and its label (the classical member).
    """
    path = check_writable(path)
    fs = np.asarray(fs, dtype=float)
    B = np.array([[np.nan] * len(state_names) if b is None else b for b in betas], float)
    fig, ax = plt.subplots(figsize=(10.0, 4.6))
    markers = "osD^v"
    for i, name in enumerate(state_names):
        draw_beta_vs_rate(ax, fs, B[:, i], marker=markers[i % 5], color=f"C{i}",
                          label=f"{label} optimum: beta[{name}]")
        if paper:
            xs = sorted(paper)
            ax.plot(xs, [paper[x][i] for x in xs], markers[i % 5], ms=11, mfc="none",
                    mew=2, color=f"C{i}")
    if paper:
        ax.plot([], [], "o", ms=11, mfc="none", mew=2, color="0.3",
                label="paper (30, 25 Hz; order [beta_dot, beta, zeta_dot, zeta])")
    ax.axhline(reference[0], color="0.5", lw=0.8, ls="--",
               label=f"{reference[1]} (beta = {reference[0]:g})")
    ax.set_xlabel("frame rate fs [Hz]")
    ax.set_ylabel("coefficient beta [-]")
    ax.set_title(title or "designed coefficients against the frame rate", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the data
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: Above this many cells of one status a fidelity map hatches them as regions, not cell by cell.
_HATCHED_CELLS = 2000


#: Radius levels drawn as thin labelled contours on a map's radius panel (where the stable
#: points reach them): how much margin the stable points keep.
MARGIN_LEVELS = (0.9, 0.95, 0.99)


def radius_norm(radii):
    """The colour scale of simulator spectral radii: white at 1, blue below, red above.

    The stable half spans the smallest radius up to 1, the unstable half as far above 1
    (without stable points: up to the largest radius), at least 1e-3 each side; larger radii
    saturate. A few strongly unstable points so leave the whole blue half to the margin of
    the stable ones.

    Returns
    -------
    (matplotlib.colors.TwoSlopeNorm, str)
        The norm and the colour bar's ``extend`` (``"max"`` when radii saturate).
    """
    from matplotlib.colors import TwoSlopeNorm

    r = np.asarray(radii, dtype=float)
    r = r[np.isfinite(r)]
    lo, hi = (float(r.min()), float(r.max())) if r.size else (1.0, 1.0)
    span = 1.0 - lo if lo < 1.0 else hi - 1.0
    span = min(max(span, 1e-3), 1.0)
    return TwoSlopeNorm(1.0, 1.0 - span, 1.0 + span), ("max" if hi > 1.0 + span else "neither")


def plot_fidelity_map(fmap, path, *, title=None):
    """Write :func:`fidelity_map_figure` as a PNG.

    Parameters
    ----------
    fmap : optdisc.analysis.fidelity_map.FidelityMap
    path : str or Path
        PNG file to write.
    title : str, optional
    """
    path = check_writable(path)
    fig = fidelity_map_figure(fmap, title=title)
    fig.savefig(path, dpi=110)
    return path


def fidelity_map_figure(fmap, *, title=None):
    """Heatmaps (2-D grid) or line plots (1-D grid) of a fidelity map.

    Two panels: J on a log colour scale (a log axis in 1-D), and the simulator's spectral
    radius. On both the stability boundary is the contour ``simulator spectral radius = 1``
    (in 1-D: the interpolated crossings, dashed); points where the formula is unstable are
    grey and hatched, points that could not be evaluated (trim failed, unstable plant, model
    error, J inaccurate) carry their own colour and hatch, each named in the legend with its
    count; design points (``fmap.marks``) are white stars. Axes carry the parameters' units. The
    radius colour scale is :func:`radius_norm`, with the margin levels ``MARGIN_LEVELS``
    the stable points reach drawn as thin labelled contours; legends sit outside the axes.

    Parameters
    ----------
    fmap : optdisc.analysis.fidelity_map.FidelityMap
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.colors import ListedColormap, LogNorm
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    # statuses drawn as hatched cells: face colour, hatch, legend text
    special = {
        "unstable": ("0.80", "//", "formula unstable (J infinite)"),
        "inaccurate": ("#e8c07d", "xx", "J not accurate: not shown"),
        "trim_failed": ("#d98080", "\\\\", "trim failed"),
        "plant_unstable": ("#b48fd0", "..", "plant unstable"),
        "model_error": ("#8fb8d0", "++", "model refused the values"),
    }
    J = np.asarray(fmap.J, dtype=float)
    rs = np.asarray(fmap.simulator_spectral_radius, dtype=float)
    status = np.asarray(fmap.status)
    axes = list(fmap.axes)
    keep = [i for i, a in enumerate(axes) if len(a.values) > 1] or [0]
    fixed_note = ", ".join(f"{a.name} = {a.values[0]:g}{(' ' + a.unit) if a.unit else ''}"
                           for i, a in enumerate(axes) if i not in keep)
    squeeze = tuple(slice(None) if i in keep else 0 for i in range(len(axes)))
    J, rs, status = J[squeeze], rs[squeeze], status[squeeze]
    axes = [axes[i] for i in keep]
    units = sorted(set(getattr(fmap, "output_units", ()) or ()))
    j_unit = (f"[{units[0]}$^2$ s]" if len(units) == 1 and units[0]
              else "[output units$^2$ s]")
    good = J[np.isfinite(J) & (J > 0)]
    counts = {s: int(np.sum(status == s)) for s in special}
    head = title or (f"{fmap.model}: {fmap.formula} ({fmap.steps}-step) at fs = {fmap.fs:g} Hz"
                     + (f", {fixed_note}" if fixed_note else ""))
    handles = [Patch(facecolor=c, hatch=h, edgecolor="0.35", label=f"{t} ({counts[s]})")
               for s, (c, h, t) in special.items() if counts[s]]

    if len(axes) == 2:
        ax1v, ax2v = axes[0].values, axes[1].values
        X, Y = np.meshgrid(ax1v, ax2v, indexing="ij")
        fig = Figure(figsize=(12.5, 5.2))
        pj, pr = fig.subplots(1, 2)
        for ax in (pj, pr):
            ax.set_facecolor("white")
        if good.size:
            lo, hi = float(good.min()), float(good.max())
            norm = LogNorm(lo, hi if hi > lo else lo * 10.0)
            mj = pj.pcolormesh(X, Y, np.ma.masked_invalid(J), norm=norm, cmap="viridis",
                               shading="nearest")
            cb = fig.colorbar(mj, ax=pj, label=f"J {j_unit} (log scale)")
            if norm.vmax / norm.vmin < 10.0:  # under a decade: label every minor tick
                from matplotlib.ticker import LogFormatterSciNotation

                cb.ax.yaxis.set_minor_formatter(
                    LogFormatterSciNotation(labelOnlyBase=False, minor_thresholds=(2, 2)))
        else:
            pj.text(0.5, 0.5, "no stable point: J infinite everywhere", ha="center",
                    va="center", transform=pj.transAxes, fontsize=10,
                    bbox={"fc": "white", "ec": "0.5"})
        finite_r = rs[np.isfinite(rs)]
        if finite_r.size:
            rnorm, extend = radius_norm(finite_r)
            mr = pr.pcolormesh(X, Y, np.ma.masked_invalid(rs), cmap="coolwarm", norm=rnorm,
                               shading="nearest")
            fig.colorbar(mr, ax=pr, extend=extend,
                         label="simulator spectral radius [-] (white at 1)")
            levels = [v for v in MARGIN_LEVELS if float(finite_r.min()) < v]
            if levels and min(X.shape) >= 2:
                cm = pr.contour(X, Y, np.ma.masked_invalid(rs), levels=levels, colors="0.25",
                                linewidths=0.8, linestyles="--")
                pr.clabel(cm, fmt="%g", fontsize=7)
        for s, (c, h, _t) in special.items():
            mask = status == s
            if not np.any(mask):
                continue
            cells = np.ma.masked_where(~mask, np.ones_like(X))
            for ax, fill in ((pj, True), (pr, s not in ("unstable", "inaccurate"))):
                if mask.sum() <= _HATCHED_CELLS:  # one hatched polygon per cell
                    ax.pcolor(X, Y, cells, cmap=ListedColormap([c if fill else (0, 0, 0, 0)]),
                              hatch=h, edgecolor="0.35", linewidth=0.0, shading="nearest")
                    continue
                # many cells: one colour mesh, hatched as regions (a per-cell hatch is slow)
                if fill:
                    ax.pcolormesh(X, Y, cells, cmap=ListedColormap([c]), shading="nearest")
                if min(X.shape) >= 2:
                    ax.contourf(X, Y, mask.astype(float), levels=[0.5, 1.5], colors="none",
                                hatches=[h])
        boundary = np.isfinite(rs).sum() >= 4 and np.nanmin(rs) < 1.0 < np.nanmax(rs)
        for ax in (pj, pr):
            if boundary:
                cs = ax.contour(X, Y, np.ma.masked_invalid(rs), levels=[1.0], colors="k",
                                linewidths=1.6)
                ax.clabel(cs, fmt={1.0: "stability boundary"}, fontsize=7)
            for m in fmap.marks:
                ax.plot(m[axes[0].name], m[axes[1].name], "*", ms=15, mfc="white", mec="k",
                        mew=1.2, zorder=5)
            ax.set_xlabel(axes[0].label)
            ax.set_ylabel(axes[1].label)
        pj.set_title("fidelity J", fontsize=10)
        pr.set_title("simulator spectral radius (stable below 1)", fontsize=10)
        if boundary:
            handles.append(Line2D([], [], color="k", lw=1.6,
                                  label="stability boundary: simulator spectral radius = 1"))
        if fmap.marks:
            handles.append(Line2D([], [], ls="", marker="*", ms=12, mfc="white", mec="k",
                                  label="design point"))
        fig.suptitle(head, fontsize=11)
        if handles:
            fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 3),
                       fontsize=8, frameon=False)
            fig.tight_layout(rect=(0.0, 0.07 + 0.03 * ((len(handles) - 1) // 3), 1.0, 1.0))
        else:
            fig.tight_layout()
    else:
        ax0 = axes[0]
        x = np.asarray(ax0.values, dtype=float)
        fig = Figure(figsize=(8.5, 6.8))
        pj, pr = fig.subplots(2, 1, sharex=True)
        half = 0.5 * (np.min(np.diff(x)) if x.size > 1 else 1.0)
        pj.semilogy(x, np.where(np.isfinite(J) & (J > 0), J, np.nan), "o-", ms=4, color="C0",
                    label="J")
        pr.plot(x, np.where(np.isfinite(rs), rs, np.nan), "o-", ms=4, color="C3",
                label="simulator spectral radius")
        pr.axhline(1.0, color="k", lw=0.9, ls="-")
        finite_r = rs[np.isfinite(rs)]
        if finite_r.size:  # the axis spans the radii near 1 (radius_norm's range)
            rnorm, _ = radius_norm(finite_r)
            pad = 0.05 * (rnorm.vmax - rnorm.vmin)
            top = min(float(finite_r.max()), rnorm.vmax) + pad
            pr.set_ylim(max(float(finite_r.min()), rnorm.vmin) - pad, top)
            over = np.isfinite(rs) & (rs > top)
            if np.any(over):  # radii above the axis: a triangle on its top edge
                pr.plot(x[over], np.full(int(over.sum()), top), "^", color="C3", ms=7,
                        clip_on=False, label="radius above the axis")
                handles.append(Line2D([], [], ls="", marker="^", color="C3", ms=7,
                                      label="radius above the axis"))
        if not good.size:
            pj.text(0.5, 0.5, "no stable point: J infinite everywhere", ha="center",
                    va="center", transform=pj.transAxes, fontsize=10)
        for s, (c, h, _t) in special.items():
            idx = np.flatnonzero(status == s)
            # one band per run of consecutive points of this status
            for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if idx.size else ():
                for ax in (pj, pr):
                    ax.axvspan(x[run[0]] - half, x[run[-1]] + half, facecolor=c, hatch=h,
                               edgecolor="0.35", linewidth=0.0, alpha=0.8, zorder=0)
        ok = np.isfinite(rs)
        crossings = []
        for i in range(x.size - 1):
            a, b = rs[i], rs[i + 1]
            if ok[i] and ok[i + 1] and (a - 1.0) * (b - 1.0) < 0:
                crossings.append(x[i] + (1.0 - a) / (b - a) * (x[i + 1] - x[i]))
        for xc in crossings:
            for ax in (pj, pr):
                ax.axvline(xc, color="k", ls="--", lw=1.2)
        if crossings:
            handles.append(Line2D([], [], color="k", ls="--", lw=1.2,
                                  label="stability boundary: simulator spectral radius = 1"))
        for m in fmap.marks:
            for ax in (pj, pr):
                ax.axvline(m[ax0.name], color="0.3", ls=":", lw=1.0)
            for ax, vals in ((pj, J), (pr, rs)):
                v = np.interp(m[ax0.name], x, vals)
                if np.isfinite(v) and (ax is pr or v > 0):
                    ax.plot(m[ax0.name], v, "*", ms=15, mfc="white", mec="k", zorder=5)
        if fmap.marks:
            handles.append(Line2D([], [], ls=":", color="0.3", marker="*", ms=12,
                                  mfc="white", mec="k", label="design point"))
        pj.set_ylabel(f"J {j_unit} (log)")
        pr.set_ylabel("simulator spectral radius [-]")
        pr.set_xlabel(ax0.label)
        for ax in (pj, pr):
            ax.grid(alpha=0.3, which="both")
        pj.set_title(head, fontsize=10)
        if handles:  # below the axes, off the data
            pr.legend(handles=[Line2D([], [], color="C0", marker="o", ms=4, label="J")]
                      + handles, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.18),
                      ncol=2, frameon=False)
        fig.tight_layout()
    return fig
