"""Envelope studies: classical formulas, the single-point design, envelope designs and a
schedule compared over the operating points of a grid, as tasks of a study.

A study file with an ``[envelope]`` table (:class:`optdisc.study.spec.EnvelopeSpec`) is an
envelope study. At every frame rate of ``design.rates`` it has one task per compared formula
(:func:`envelope_tasks`):

* ``envelope-evaluate``: a classical formula of ``design.compare`` (e.g. AB2);
* ``envelope-single``: the design at the model's own parameters (per family and solver);
* ``envelope-design``: one formula for every point, minimizing the sum or the worst J over
  them (:func:`optdisc.envelope.design_envelope`; per objective, family and solver);
* ``envelope-schedule``: designs at the knots of one parameter, interpolated linearly
  (:func:`optdisc.envelope.design_schedule`); each point runs the coefficients at its own
  value of the variable.

Each task evaluates its coefficients at every operating point (J and both spectral radii) and,
at the rates of ``[envelope.map]``, over the finer map grid with
:func:`optdisc.analysis.fidelity_map.fidelity_map` (the schedule map joins one map per value of the
scheduling variable). A task is plain data in and out, so the runner journals it, resumes it
and runs it on any executor like a design task (:mod:`optdisc.study.run`). The bundle's
``summary.md``, ``summary.csv`` and heatmaps (:func:`optdisc.analysis.plotting.plot_fidelity_map`)
come from :func:`write_envelope_files`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

__all__ = ["ENVELOPE_KINDS", "envelope_tasks", "check_envelope_model", "run_envelope_task",
           "scheduled_points",
           "write_envelope_files"]

#: Task kinds of an envelope study.
ENVELOPE_KINDS = ("envelope-evaluate", "envelope-single", "envelope-design",
                  "envelope-schedule")


def envelope_tasks(study, base: dict) -> list[dict]:
    """The plain-data specs of an envelope study's tasks (``base``: model, parameters and
    environment), in report order: per rate, the classical formulas, then per family and
    solver the single-point design, the envelope designs and the schedule."""
    from ..families.registry import FAMILIES, get_formula

    e = study.envelope
    d = study.design
    grid = {k: list(v) for k, v in e.grid.items()}
    map_grid = {k: list(v) for k, v in e.map_grid.items()}
    short = len(d.formulas) * len(d.solvers) == 1  # one family and solver: short labels
    tasks = []
    for fs in d.rates:
        common = {**base, "fs": fs, "grid": grid,
                  "map": map_grid if fs in e.map_rates else None}
        for name in d.compare:
            f = get_formula(name)
            tasks.append({**common, "id": f"fs{fs:g}-{name}", "kind": "envelope-evaluate",
                          "label": name, "steps": f.steps, "family": f.family,
                          "formula": name})
        for family in d.formulas:
            for solver in d.solvers:
                pre = "" if short else f"{family} {solver} "
                spec = {**common, "steps": FAMILIES[family].steps, "family": family,
                        "solver": solver, "options": dict(d.options.get(solver, {}))}
                tag = f"fs{fs:g}-{family}-{solver}"
                if e.single_point:
                    tasks.append({**spec, "id": f"{tag}-single", "kind": "envelope-single",
                                  "label": f"{pre}single-point"})
                for objective in e.objectives:
                    tasks.append({**spec, "id": f"{tag}-{objective}", "kind": "envelope-design",
                                  "label": f"{pre}envelope-{objective}",
                                  "objective": objective})
                for var, knots in e.schedule.items():
                    tasks.append({**spec, "id": f"{tag}-schedule-{var}",
                                  "kind": "envelope-schedule", "label": f"{pre}schedule-{var}",
                                  "schedule": {"variable": var, "knots": list(knots)}})
    return tasks


def check_envelope_model(study, plant) -> None:
    """Refuse, before any task runs, a grid, schedule or map parameter that is not a numeric
    parameter of the model (the closest name is suggested).

    Raises
    ------
    UnknownParameterError, ParameterValueError
        The message names the study file and the key.
    """
    from ..envelope import envelope_grid
    from ..errors import OptdiscError

    e = study.envelope
    where = f"{study.source}: " if study.source else ""
    for key, axes in (("envelope.grid", e.grid), ("envelope.schedule", e.schedule),
                      ("envelope.map.grid", {k: [v[0]] for k, v in e.map_grid.items()})):
        if axes:
            try:
                envelope_grid(plant, axes)
            except OptdiscError as exc:
                raise type(exc)(f"{where}{key}: {exc}") from None


def scheduled_points(ep, sched, own: float):
    """Each point evaluated with the schedule's coefficients at its own value of the
    variable (``own``, the model's, when the variable is not a grid axis)."""
    from ..envelope import PointFidelity, point_label
    from ..errors import NumericalAccuracyError
    from ..fidelity import evaluate

    out = []
    for p, prob in zip(ep.points, ep.problems):
        try:
            f = evaluate(prob, sched.beta_at(p.get(sched.variable, own)))
        except NumericalAccuracyError as exc:
            raise NumericalAccuracyError(f"operating point {point_label(p)}: {exc}") from exc
        out.append(PointFidelity.of(p, f))
    return tuple(out)


def _stitch(parts, i: int, values, marks):
    """One fidelity map from maps that each hold one value of axis ``i``."""
    first = parts[0]
    axes = list(first.axes)
    axes[i] = replace(axes[i], values=np.asarray(values, dtype=float))
    cat = {k: np.concatenate([getattr(p, k) for p in parts], axis=i)
           for k in ("J", "spectral_radius", "simulator_spectral_radius", "J_error_bound",
                     "status", "reasons")}
    return replace(first, axes=tuple(axes), beta=np.zeros(0), marks=tuple(marks), **cat)


def _map(spec, label, *, beta=None, sched=None, marks=()):
    """The fidelity map of the task's coefficients over ``spec["map"]`` (``as_dict``)."""
    from ..analysis.fidelity_map import GridSpec, fidelity_map
    from ..problem.environment import Environment

    grids = [GridSpec(k, float(v[0]), float(v[1]), int(v[2])) for k, v in spec["map"].items()]
    kw = {"env": Environment(**spec["environment"]), "overrides": dict(spec["parameters"])}
    if "formula" in spec:
        fmap = fidelity_map(spec["model"], spec["fs"], grids, formula=spec["formula"], **kw)
    elif sched is None or sched.variable not in spec["map"]:
        b = beta if sched is None else sched.beta_at(_defaults(spec)[sched.variable])
        fmap = fidelity_map(spec["model"], spec["fs"], grids, beta=b, steps=spec["steps"],
                            marks=marks, **kw)
    else:
        i = [g.name for g in grids].index(sched.variable)
        parts = []
        for v in grids[i].values:
            gs = list(grids)
            gs[i] = GridSpec(sched.variable, float(v), float(v), 1)
            parts.append(fidelity_map(spec["model"], spec["fs"], gs, beta=sched.beta_at(v),
                                      steps=spec["steps"], **kw))
        fmap = _stitch(parts, i, grids[i].values, marks)
    return replace(fmap, formula=label).as_dict()


def _defaults(spec) -> dict:
    """The model's own numeric parameter values (with the study's overrides)."""
    from ..model.loading import load_plant

    plant = load_plant(spec["model"], dict(spec["parameters"]))
    return {k: float(q.value) for k, q in plant.parameters.items() if q.choices is None}


def run_envelope_task(spec: dict) -> dict:
    """Run one envelope-study task from its plain-data ``spec`` (see :func:`envelope_tasks`).

    Returns
    -------
    dict
        ``label``, ``beta`` with the family and its ``coefficients`` (not for a schedule,
        which has ``schedule``: its
        :meth:`~optdisc.envelope.Schedule.as_dict`), ``points`` (each point's parameters, J,
        stability and spectral radii), ``stable_points``, ``n_points``, ``sum`` and ``max``
        of J (``None`` unless every point is stable), ``unstable_at``, the largest spectral
        radii, the names, the design's own numbers, and ``map`` (a
        :meth:`~optdisc.analysis.fidelity_map.FidelityMap.as_dict`, or ``None``).

    Raises
    ------
    OptdiscError
        A point's trim or plant fails, a design fails (the runner records the task as
        failed).
    """
    from ..design import design
    from ..envelope import (
        design_envelope,
        design_schedule,
        evaluate_envelope,
        family_fields,
        make_envelope,
    )
    from ..families.registry import get_formula
    from ..model.loading import load_plant
    from ..problem.augmented import make_problem
    from ..problem.environment import Environment

    env = Environment(**spec["environment"])
    params = dict(spec["parameters"])
    ep = make_envelope(spec["model"], spec["grid"], spec["fs"], spec["family"], env,
                       overrides=params)
    kind = spec["kind"]
    names = list(spec["map"] or ())
    marks, beta, sched, extra = (), None, None, {}
    if kind in ("envelope-single", "envelope-schedule") or spec["map"]:
        own = _defaults(spec)
    if kind == "envelope-evaluate":
        beta = get_formula(spec["formula"]).beta_vector(ep.problems[0].n)
        points = evaluate_envelope(ep, beta).points
    elif kind == "envelope-single":
        plant = load_plant(spec["model"], params)
        res = design(make_problem(plant, spec["fs"], spec["family"], env), spec["solver"],
                     **spec["options"])
        beta = res.beta
        points = evaluate_envelope(ep, beta).points
        at = {k: own[k] for k in spec["grid"]}
        extra = {"design_point": at, "design_J": res.J, "converged": res.converged,
                 "iterations": res.iterations}
        marks = ({k: own[k] for k in names},)
    elif kind == "envelope-design":
        opts = spec["options"]
        res = design_envelope(ep, spec["objective"], spec["solver"], **opts)
        beta, points = res.beta, res.points
        extra = {"objective": res.objective, "value": res.value, "converged": res.converged,
                 "iterations": res.iterations, "message": res.message}
        seen = []
        for p in ep.points:
            m = {k: float(p.get(k, own[k])) for k in names}
            if m not in seen:
                seen.append(m)
        marks = tuple(seen)
    elif kind == "envelope-schedule":
        var, knots = spec["schedule"]["variable"], spec["schedule"]["knots"]
        sched = design_schedule(spec["model"], var, knots, spec["fs"], spec["family"], env,
                                solver=spec["solver"], overrides=params, **spec["options"])
        points = scheduled_points(ep, sched, own[var])
        extra = {"schedule": sched.as_dict()}
        if var in names:
            marks = tuple({k: (float(v) if k == var else own[k]) for k in names}
                          for v in sched.knots)
    else:
        raise ValueError(f"not an envelope task kind: {kind!r}")
    stable = [p for p in points if p.stable]
    every = len(stable) == len(points)
    out = {
        "label": spec["label"],
        **({} if beta is None else {"beta": [float(b) for b in beta],
                                    **family_fields(ep.problems[0], beta)}),
        "points": [p.as_dict() for p in points],
        "n_points": len(points),
        "stable_points": len(stable),
        "sum": float(sum(p.J for p in points)) if every else None,
        "max": float(max(p.J for p in points)) if every else None,
        "unstable_at": [dict(p.parameters) for p in points if not p.stable],
        "max_spectral_radius": max(p.spectral_radius for p in points),
        "max_simulator_spectral_radius": max(p.simulator_spectral_radius for p in points),
        "state_names": list(ep.state_names),
        "parameter_names": list(ep.parameter_names),
        "steps": ep.steps,
        **extra,
        "map": None,
    }
    if spec["map"]:
        out["map"] = _map(spec, spec["label"], beta=beta, sched=sched, marks=marks)
    return out


# ---------------------------------------------------------------------------------- bundle

def _map_from_dict(d):
    """The :class:`~optdisc.analysis.fidelity_map.FidelityMap` of its ``as_dict`` (as journaled)."""
    from ..analysis.fidelity_map import FidelityMap, GridAxis
    from ..problem.environment import Environment

    axes = tuple(GridAxis(a["name"], np.asarray(a["values"], dtype=float), a["unit"],
                          a["description"]) for a in d["axes"])
    shape = tuple(a.values.size for a in axes)
    pts = d["points"]

    def arr(key):
        return np.array([np.nan if p[key] is None else p[key] for p in pts],
                        dtype=float).reshape(shape)

    def obj(key):
        return np.array([p[key] or "" for p in pts], dtype=object).reshape(shape)

    return FidelityMap(
        model=d["model"], fs=d["fs"], steps=d["steps"], formula=d["formula"],
        beta=np.array([np.nan if b is None else b for b in d["beta"]], dtype=float),
        state_names=tuple(d["state_names"]), axes=axes, J=arr("J"),
        spectral_radius=arr("spectral_radius"),
        simulator_spectral_radius=arr("simulator_spectral_radius"),
        J_error_bound=arr("J_error_bound"), status=obj("status"), reasons=obj("reason"),
        environment=Environment(**d["environment"]), output_units=tuple(d["output_units"]),
        fixed=dict(d["fixed_parameters"]), marks=tuple(d["design_points"]))


def _map_file(rec) -> str:
    label = rec.result["label"].replace(" ", "_")
    return f"map_fs{rec.settings['fs']:g}_{label}.png"


def _fmt(v, spec=".6e") -> str:
    return "inf" if v is None else format(v, spec)


def _label(p) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in p.items())


def _where_unstable(points, total) -> str:
    """``"-"``, ``"every point"`` or the unstable points, grouped by the first parameter."""
    if not points:
        return "-"
    if len(points) == total:
        return "every point"
    first = next(iter(points[0]))
    groups = {}
    for p in points:
        rest = {k: v for k, v in p.items() if k != first}
        groups.setdefault(p[first], []).append(_label(rest))
    return "; ".join(f"{first}={v:g}" + (": " + ", ".join(r for r in rest if r)
                                          if any(rest) else "")
                     for v, rest in groups.items())


def _summary_md(study, records, units, maps) -> str:
    e = study.envelope
    total = e.points
    grid = " x ".join(f"{k} = {', '.join(f'{v:g}' for v in vals)}"
                      + (f" {units[k]}" if units.get(k) else "") for k, vals in e.grid.items())
    lines = [f"# Envelope study {study.name}", ""]
    if study.description:
        lines += [study.description, ""]
    s = study.settings()
    lines += [
        f"- model: `{s['model']['ref']}` with parameters `{s['model']['parameters']}`; "
        f"environment: `{s['environment'] or 'defaults (the paper Section IV set-up)'}`",
        f"- operating points: {grid} ({total} points)",
        f"- tasks: {len(records)}, failed: {sum(not r.ok for r in records)}, reused from an "
        f"earlier run: {sum(r.reused for r in records)}; written by `optdisc run "
        f"{Path(study.source).name or study.name}`",
        "",
        "J is the fidelity measure of the linearized design at each point; sum and max are "
        "over the points and infinite (inf) when the formula is unstable at any point. The "
        "simulator radius is the spectral radius of the simulator block of the augmented "
        "transition matrix (stable below 1).",
        "",
    ]
    for fs in study.design.rates:
        recs = [r for r in records if r.settings["fs"] == fs]
        lines += [f"## fs = {fs:g} Hz", "",
                  "| formula | stable points | sum J | max J | max simulator radius | "
                  "unstable at | converged | wall s |", "|---" * 8 + "|"]
        for r in recs:
            if not r.ok:
                lines.append(f"| {r.settings['label']} | FAILED | | | | {r.error} | | "
                             f"{r.wall_s:.2f} |")
                continue
            f = r.result
            conv = f.get("converged")
            lines.append(
                f"| {f['label']} | {f['stable_points']}/{f['n_points']} | {_fmt(f['sum'])} | "
                f"{_fmt(f['max'])} | {f['max_simulator_spectral_radius']:.6f} | "
                f"{_where_unstable(f['unstable_at'], f['n_points'])} | "
                f"{'-' if conv is None else ('yes' if conv else 'NO')} | {r.wall_s:.2f} |")
        ok = [r for r in recs if r.ok]
        if ok:
            lines += ["", "J per point, in brackets the spectral radius of Phi_bar / of its "
                      "simulator block (inf: unstable)", ""]
            heads = [f"{k} ({units[k]})" if units.get(k) else k for k in e.grid]
            lines += ["| " + " | ".join(heads + [r.result["label"] for r in ok]) + " |",
                      "|---" * (len(heads) + len(ok)) + "|"]
            for i, p in enumerate(ok[0].result["points"]):
                cells = []
                for r in ok:
                    q = r.result["points"][i]
                    cells.append(f"{_fmt(q['J'], '.5e')} ({q['spectral_radius']:.4f} / "
                                 f"{q['simulator_spectral_radius']:.4f})")
                lines.append("| " + " | ".join([f"{v:g}" for v in p["parameters"].values()]
                                               + cells) + " |")
        sched = [r for r in ok if "schedule" in r.result]
        for r in sched:
            sc = r.result["schedule"]
            lines += ["", f"Schedule `{r.id}` in {sc['variable']}: knots "
                      f"{', '.join(f'{k:g}' for k in sc['knots'])}; at the midpoints J "
                      + ", ".join(f"{m['value']:g}: "
                                  + (_fmt(m['J'], '.4e') if m["stable"] else "inf (UNSTABLE)")
                                  for m in sc["midpoints"])]
        here = [(r, m) for r, m in maps if r.settings["fs"] == fs]
        if here:
            first = here[0][1]
            n = math.prod(a.values.size for a in first.axes)
            lines += ["", "Heatmaps over "
                      + " x ".join(f"{a.label} {a.values[0]:g}..{a.values[-1]:g} "
                                   f"({a.values.size})" for a in first.axes)
                      + f" ({n} points; J log scale, simulator spectral radius, stability "
                      "boundary, design points as stars):", "",
                      f"| map | stable points (of {n}) | J from | J to |", "|---|---|---|---|"]
            for r, m in here:
                good = m.J[np.isfinite(m.J)]
                lines.append(f"| [{_map_file(r)}]({_map_file(r)}) | {m.counts()['ok']} | "
                             + (f"{good.min():.4g} | {good.max():.4g} |" if good.size
                                else "- | - |"))
        lines.append("")
    return "\n".join(lines) + "\n"


def _summary_csv(path: Path, study, records) -> Path:
    names = list(study.envelope.grid)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["id", "kind", "fs", "formula", *names, "stable", "J", "spectral_radius",
                    "simulator_spectral_radius", "status", "error"])
        for r in records:
            if not r.ok:
                w.writerow([r.id, r.kind, repr(r.settings["fs"]), r.settings["label"],
                            *([""] * len(names)), "", "", "", "", r.status, r.error or ""])
                continue
            for p in r.result["points"]:
                w.writerow([r.id, r.kind, repr(r.settings["fs"]), r.result["label"],
                            *(repr(p["parameters"][k]) for k in names), p["stable"],
                            "inf" if p["J"] is None else repr(p["J"]),
                            repr(p["spectral_radius"]), repr(p["simulator_spectral_radius"]),
                            r.status, ""])
    return path


def write_envelope_files(out: Path, study, records, plots: bool) -> list:
    """``summary.md``, ``summary.csv`` (one row per task and point) and, with ``plots``, one
    heatmap per task with a map (``map_fs<F>_<formula>.png``) into ``out``; returns the
    paths."""
    from ..model.loading import load_plant

    plant = load_plant(study.model.ref, dict(study.model.parameters))
    units = {k: plant.parameters[k].unit for k in study.envelope.grid}
    maps = [(r, _map_from_dict(r.result["map"])) for r in records
            if r.ok and r.result.get("map")]
    files = []
    p = out / "summary.md"
    p.write_text(_summary_md(study, records, units, maps), encoding="utf-8")
    files.append(p)
    files.append(_summary_csv(out / "summary.csv", study, records))
    if plots and maps:
        from ..analysis.plotting import plot_fidelity_map

        for r, m in maps:
            title = (f"{study.name}: {m.formula} at fs = {m.fs:g} Hz "
                     f"({m.counts()['ok']} of {m.J.size} points stable)")
            files.append(plot_fidelity_map(m, out / _map_file(r), title=title))
    return files
