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

from .errors import ConfigError  # noqa: E402
from .outputs import check_output_file  # noqa: E402

__all__ = [
    "plot_time_history",
    "plot_cost_vs_rate",
    "plot_beta_vs_rate",
    "draw_cost_vs_rate",
    "draw_beta_vs_rate",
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


def plot_time_history(result, path, *, title=None, degrees=True, ylims=None, note=None):
    """Accurate (solid) and simulated (dashed, as held) outputs against time, one panel per
    output.

    Parameters
    ----------
    result : optdisc.simulate.SimulationResult
    path : str or Path
        PNG file to write.
    title : str, optional
    degrees : bool
        Plot angles in degrees (outputs in rad).
    ylims : sequence of (lo, hi), optional
        Axis limits per output (to give several figures the same axes). A simulated trace
        leaving them is clipped and marked with an arrow and a note.
    note : str, optional
        Extra text in a box (e.g. the linearized spectral radius of an unstable run).
    """
    path = check_writable(path)
    scale = 180.0 / math.pi if degrees else 1.0
    unit = "deg" if degrees else "(model units)"
    p = result.y.shape[1]
    fig, axes = plt.subplots(p, 1, figsize=(7.5, 2.6 * p + (1.1 if note else 0.6)),
                             sharex=True)
    axes = np.atleast_1d(axes)
    t = result.t
    for i, ax in enumerate(axes):
        name = result.output_names[i]
        ax.plot(t, result.y[:, i] * scale, "k-", lw=1.6, label="accurate (nonlinear plant)")
        ax.plot(t, result.y_hat[:, i] * scale, "C3--", lw=1.3, drawstyle="steps-post"
                if result.hold == "zoh" else "default",
                label=f"simulation ({result.hold} output)")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.axvline(result.input.t0, color="0.6", lw=0.8, ls=":")
        ax.grid(alpha=0.3)
        if ylims is not None:
            lo, hi = ylims[i]
            ax.set_ylim(lo, hi)
            yh = result.y_hat[:, i] * scale
            with np.errstate(invalid="ignore"):
                out = np.isfinite(yh) & ((yh > hi) | (yh < lo))
            if np.any(out):
                t_out = float(t[np.argmax(out)])
                ax.annotate(f"simulation leaves the axes at t = {t_out:.2f} s",
                            xy=(t_out, hi if yh[np.argmax(out)] > hi else lo),
                            xytext=(0.5, 0.9), textcoords="axes fraction",
                            arrowprops={"arrowstyle": "->", "color": "C3"}, color="C3",
                            fontsize=9, bbox={"fc": "white", "ec": "none", "alpha": 0.85})
        if result.diverged:
            ax.axvspan(result.diverged_at, result.t_end, color="C3", alpha=0.15)
            wide = (result.t_end - result.diverged_at) > 0.4 * result.t_end
            ax.text(0.5 * (result.diverged_at + result.t_end) if wide else 0.5, 0.5,
                    f"DIVERGED at\nt = {result.diverged_at:.3g} s\n(simulation stopped)",
                    transform=ax.get_xaxis_transform() if wide else ax.transAxes,
                    ha="center", va="center", color="C3", fontsize=12, weight="bold",
                    bbox={"fc": "white", "ec": "C3", "alpha": 0.85})
    axes[0].legend(loc="lower right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    axes[-1].set_xlim(0.0, result.t_end)
    head = title or f"{result.model}: {result.fs:g} Hz, {result.steps}-step formula"
    J = ("diverged" if result.diverged
         else f"$\\int e^Te\\,dt$ = {result.error_integral:.3g} rad$^2$s")
    sig = result.input
    what = "step" if sig.kind == "step" else "exponential input"
    amp = ", ".join(f"{a * scale:.3g} {unit}" if degrees else f"{a:.3g}" for a in sig.amplitude)
    axes[0].set_title(f"{head}\n{what} of {amp} in {', '.join(result.input_names)} at "
                      f"t = {sig.t0:g} s (dotted line); {J}", fontsize=10)
    if note:
        fig.text(0.5, 0.01, note, ha="center", va="bottom", fontsize=9, color="C3",
                 bbox={"boxstyle": "round", "fc": "white", "ec": "C3"})
        fig.tight_layout(rect=(0.0, 0.09, 1.0, 1.0))
    else:
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw_cost_vs_rate(ax, fs, J, *, label, color=None, slot=0, **style):
    """Draw one formula's J against fs on ``ax`` (log axis); ``None`` or infinite entries
    (unstable) leave a gap and are marked by an ``x`` on the top edge of the axes.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    fs : sequence of float
    J : sequence of float or None
    label : str
        Legend label; the unstable markers get ``"<label>: unstable"``.
    color : str, optional
    slot : int
        Index of the series on these axes: its unstable markers sit ``slot`` steps below
        the top edge, so those of several series do not cover each other.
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
                transform=ax.get_xaxis_transform(), label=f"{label}: unstable")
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


def plot_cost_vs_rate(fs, series, path, *, marks=None, title=None):
    """J against fs on a log axis, one line per formula; unstable rates are gaps marked with
    an x on the top edge (:func:`draw_cost_vs_rate`).

    Parameters
    ----------
    fs : sequence of float
    series : dict label -> sequence of float or None
    path : str or Path
    marks : sequence of (fs, text), optional
        Vertical reference lines.
    """
    path = check_writable(path)
    fig, ax = plt.subplots(figsize=(10.5, 4.8))
    for i, (label, vals) in enumerate(series.items()):
        draw_cost_vs_rate(ax, fs, vals, label=label, color=f"C{i}", slot=i)
    for x, text in marks or ():
        ax.axvline(x, color="0.5", lw=0.8, ls=":")
        ax.text(x, 0.9, text, rotation=90, va="top", ha="right", fontsize=8,
                transform=ax.get_xaxis_transform())
    ax.set_xlabel("frame rate fs [Hz]")
    ax.set_ylabel("fidelity J [rad$^2$ s] (log)")
    ax.set_title(f"{title or 'J against the frame rate'}; {UNSTABLE_NOTE}", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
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
    ax.axhline(reference[0], color="0.5", lw=0.8, ls="--")
    ax.text(fs.max(), reference[0], " " + reference[1], va="center", fontsize=8, color="0.4")
    ax.set_xlabel("frame rate fs [Hz]")
    ax.set_ylabel("coefficient beta [-]")
    ax.set_title(title or "designed coefficients against the frame rate", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
