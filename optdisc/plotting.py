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
    "plot_fidelity_map",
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


def plot_cost_vs_rate(fs, series, path, *, marks=None, title=None, no_design=()):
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
    """
    path = check_writable(path)
    fig, ax = plt.subplots(figsize=(10.5, 4.8))
    many = len(series) > 10  # beyond ten lines the default cycle repeats its colours
    for i, (label, vals) in enumerate(series.items()):
        color = plt.get_cmap("tab20")(i % 20) if many else f"C{i}"
        draw_cost_vs_rate(ax, fs, vals, label=label, color=color, slot=i,
                          gap="no design" if label in no_design else "unstable")
    for x, text in marks or ():
        ax.axvline(x, color="0.5", lw=0.8, ls=":")
        ax.text(x, 0.9, text, rotation=90, va="top", ha="right", fontsize=8,
                transform=ax.get_xaxis_transform())
    ax.set_xlabel("frame rate fs [Hz]")
    ax.set_ylabel("fidelity J [rad$^2$ s] (log)")
    note = UNSTABLE_NOTE + (" or no design" if no_design else "")
    ax.set_title(f"{title or 'J against the frame rate'}; {note}", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7 if many else 8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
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


#: Above this many cells of one status a fidelity map hatches them as regions, not cell by cell.
_HATCHED_CELLS = 2000


def plot_fidelity_map(fmap, path, *, title=None):
    """Heatmaps (2-D grid) or line plots (1-D grid) of a fidelity map.

    Two panels: J on a log colour scale (a log axis in 1-D), and the simulator's spectral
    radius. On both the stability boundary is the contour ``simulator spectral radius = 1``
    (in 1-D: the interpolated crossings, dashed); points where the formula is unstable are
    grey and hatched, points that could not be evaluated (trim failed, unstable plant, model
    error, J inaccurate) carry their own colour and hatch, each named in the legend with its
    count; design points (``fmap.marks``) are white stars. Axes carry the parameters' units.

    Parameters
    ----------
    fmap : optdisc.fidelity_map.FidelityMap
    path : str or Path
        PNG file to write.
    title : str, optional
    """
    from matplotlib.colors import ListedColormap, LogNorm, TwoSlopeNorm
    from matplotlib.patches import Patch

    path = check_writable(path)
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
        fig, (pj, pr) = plt.subplots(1, 2, figsize=(12.5, 5.2))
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
            rlo, rhi = float(finite_r.min()), float(finite_r.max())
            span = max(1.0 - rlo, rhi - 1.0, 1e-3)  # symmetric about 1: blue stable, red not
            mr = pr.pcolormesh(X, Y, np.ma.masked_invalid(rs), cmap="coolwarm",
                               norm=TwoSlopeNorm(1.0, 1.0 - span, 1.0 + span),
                               shading="nearest")
            fig.colorbar(mr, ax=pr, label="simulator spectral radius [-] (white at 1)")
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
        from matplotlib.lines import Line2D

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
        fig, (pj, pr) = plt.subplots(2, 1, figsize=(8.5, 6.8), sharex=True)
        half = 0.5 * (np.min(np.diff(x)) if x.size > 1 else 1.0)
        pj.semilogy(x, np.where(np.isfinite(J) & (J > 0), J, np.nan), "o-", ms=4, color="C0",
                    label="J")
        pr.plot(x, np.where(np.isfinite(rs), rs, np.nan), "o-", ms=4, color="C3",
                label="simulator spectral radius")
        pr.axhline(1.0, color="k", lw=0.9, ls="-")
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
        from matplotlib.lines import Line2D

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
        if handles:
            pj.legend(handles=[Line2D([], [], color="C0", marker="o", ms=4, label="J")]
                      + handles, fontsize=8, loc="best")
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
