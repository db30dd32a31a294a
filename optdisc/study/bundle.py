"""The result bundle of a study: results.json, summary.md, summary.csv and PNG plots.

``results.json`` holds the study's settings, the software versions, and every task (design or
evaluation) with its settings, settings key, status, result or error; it is what
``optdisc codegen --design results.json#ID`` reads. The bundle is derived from the folder's
journal (:mod:`optdisc.study.journal`), which is what a re-run reuses, and written as a whole: every
file goes to a staging folder inside the bundle folder, is fsynced, and only when all of them
are written are they renamed into place (``results.json`` last). A failure while writing (a
full disk, a folder made read-only) leaves the previous bundle whole.
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import BundleError, ConfigError
from ..families.registry import get_formula
from ..serialize import read_json, software_versions
from .journal import fsync_folder

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "read_previous",
    "read_results",
    "find_design",
    "write_bundle",
    "remove_leftovers",
    "SCHEMA_VERSION",
    "StoredDesign",
    "document",
    "environment_record",
    "plant_parameters",
    "read_design",
    "stamp",
]

#: Prefix of the staging folder a bundle is written into before it is renamed into place.
STAGING_PREFIX = ".staging-"

FORMAT = "optdisc-study-results"
FORMAT_VERSION = 1


def read_results(path) -> dict:
    """Read a ``results.json`` (a file or a bundle folder) and check its format."""
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    if not p.is_file():
        raise ConfigError(f"no results file {str(p)!r}")
    data = read_json(p, "results file")
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ConfigError(f"{str(p)!r} is not an optdisc study results file (format "
                          f"{data.get('format') if isinstance(data, dict) else None!r})")
    return data


def find_design(ref: str) -> tuple[dict, dict]:
    """``"path/results.json#ID"`` -> ``(task entry, whole results)``; the error lists the ids."""
    path, sep, task_id = str(ref).partition("#")
    if not sep or not task_id:
        raise ConfigError(f"--design expects RESULTS.json#ID, got {ref!r}")
    data = read_results(path)
    for entry in data.get("tasks", []):
        if entry.get("id") == task_id:
            if entry.get("status") != "ok":
                raise ConfigError(f"{ref}: that task failed: {entry.get('error')}")
            _check_design_entry(entry, data, ref)
            return entry, data
    ids = [e.get("id") for e in data.get("tasks", []) if e.get("status") == "ok"]
    raise ConfigError(f"{ref}: no task {task_id!r}; ok tasks: {', '.join(ids) or '(none)'}")


def _check_design_entry(entry: dict, data: dict, ref: str) -> None:
    """The fields a design entry must have to be used (``settings.fs``, ``settings.steps``,
    ``result.beta`` or, for a schedule, ``result.schedule``, ``kind``, the study's model); the
    error names the first one missing."""

    def bad(field, why="is missing"):
        raise ConfigError(f"{ref}: malformed design entry: field {field!r} {why}")

    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    for key in ("settings", "result"):
        if key not in entry:
            bad(key)
        if not isinstance(entry[key], dict):
            bad(key, f"is not a table (got {type(entry[key]).__name__})")
    settings, result = entry["settings"], entry["result"]
    for key in ("fs", "steps"):
        if key not in settings:
            bad(f"settings.{key}")
        if not number(settings[key]):
            bad(f"settings.{key}", f"is not a number (got {settings[key]!r})")
    if "schedule" in result and "beta" not in result:  # a coefficient schedule
        if not isinstance(result["schedule"], dict):
            bad("result.schedule", "is not a table")
        beta = [0.0]
    else:
        beta = result.get("beta")
    if beta is None:
        bad("result.beta")
    if not isinstance(beta, list) or not beta or not all(number(b) for b in beta):
        bad("result.beta", f"is not a list of numbers (got {beta!r})")
    if not isinstance(entry.get("kind"), str):
        bad("kind")
    study = data.get("study")
    settings = study.get("settings") if isinstance(study, dict) else None
    if not isinstance(settings, dict) or not isinstance(settings.get("model"), dict):
        bad("study.settings.model")


def read_previous(out_dir: Path, study, *, force: bool) -> dict:
    """Finished tasks of an earlier run of ``study`` in ``out_dir``, keyed by settings key.

    Raises
    ------
    ConfigError
        ``out_dir`` holds results of a different study (another name or model), or a
        ``results.json`` that is not a bundle, and ``force`` is not set.
    """
    path = Path(out_dir) / "results.json"
    if not path.exists():
        return {}
    try:
        data = read_results(path)
    except ConfigError as exc:
        if force:
            return {}
        raise ConfigError(f"output folder {str(out_dir)!r}: {exc}; choose another --out or "
                          "pass --force to overwrite") from None
    other = data.get("study", {})
    if other.get("identity") != study.identity:
        if force:
            return {}
        raise ConfigError(
            f"output folder {str(out_dir)!r} holds results of a different study "
            f"({other.get('name')!r}, model {other.get('settings', {}).get('model')!r}); this "
            f"is study {study.name!r} (model {study.settings()['model']!r}). Choose another "
            "--out or pass --force to overwrite"
        )
    return {e["key"]: e for e in data.get("tasks", []) if "key" in e}


def _fmt(v, spec=".6g") -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return format(v, spec) if math.isfinite(v) else str(v)
    return str(v)


def _label(rec) -> str:
    s = rec.settings
    return f"{s['family']} {s['solver']}" if rec.kind == "design" else s["formula"]


def remove_leftovers(out_dir) -> None:
    """Remove the staging folders and temporary files a killed run left in ``out_dir`` (call
    it holding the folder's lock)."""
    out = Path(out_dir)
    if not out.is_dir():
        return
    for p in out.iterdir():
        if p.name.startswith(STAGING_PREFIX) and p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        elif p.name.startswith(".") and p.name.endswith(".tmp") and p.is_file():
            try:
                p.unlink()
            except OSError:
                pass


def _fsync_file(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


def write_bundle(study, out_dir, records, *, responses=None, plots=True, wall_s=0.0) -> list:
    """Write results.json, summary.md, summary.csv and the plots; return the file paths.

    The files are written into a staging folder in ``out_dir`` and fsynced, then renamed into
    place, ``results.json`` last: on a failure no file of the previous bundle has changed.

    Raises
    ------
    BundleError
        A file cannot be written (disk full, folder not writable); the message names the
        folder and the system error, and the previous bundle is unchanged.
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BundleError(f"cannot create the output folder {str(out)!r}: {exc}") from None
    stage = out / f"{STAGING_PREFIX}{os.getpid()}"
    try:
        shutil.rmtree(stage, ignore_errors=True)
        stage.mkdir()
        staged = _write_files(stage, study, records, responses or {}, plots, wall_s)
        for p in staged:
            _fsync_file(p)
        fsync_folder(stage)
    except OSError as exc:
        shutil.rmtree(stage, ignore_errors=True)
        raise BundleError(
            f"cannot write the bundle in {str(out)!r}: {exc}; the previous bundle there (if "
            "any) is unchanged") from None
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    try:
        last = [p for p in staged if p.name == "results.json"]
        for p in [p for p in staged if p.name != "results.json"] + last:
            os.replace(p, out / p.name)
        fsync_folder(out)
    except OSError as exc:  # a rename needs no space: seen only when the folder vanishes
        raise BundleError(f"cannot move the bundle into {str(out)!r}: {exc}") from None
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return [out / p.name for p in staged]


def _write_files(out: Path, study, records, responses, plots, wall_s) -> list:
    files = []
    data = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "schema_version": SCHEMA_VERSION,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "study": {"name": study.name, "description": study.description, "source": study.source,
                  "identity": study.identity, "settings": study.settings()},
        "software": software_versions(),
        "wall_s": wall_s,
        "failed": [r.id for r in records if not r.ok],
        "tasks": [r.as_dict() for r in records],
        "responses": {
            f"{fs:g}": {k: {kk: vv for kk, vv in v.items() if kk not in ("t", "y", "y_hat")}
                        for k, v in by.items()}
            for fs, by in responses.items()
        },
    }
    p = out / "results.json"
    p.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    files.append(p)
    if getattr(study, "envelope", None) is not None:
        from .envelope_study import write_envelope_files

        return files + write_envelope_files(out, study, records, plots)
    files.append(_write_csv(out / "summary.csv", records))
    pngs = _plots(out, study, records, responses) if plots else []
    files.append(_write_md(out / "summary.md", study, records, data["software"], responses,
                           [p.name for p in pngs]))
    return files + pngs


def _state_names(records) -> list[str]:
    for r in records:
        if r.ok:
            return list(r.result["state_names"])
    return []


def _write_csv(path: Path, records) -> Path:
    names = _state_names(records)
    cols = ["id", "kind", "fs", "steps", "family", "solver", "formula", "status", "J", "e_ss2",
            "e_t2", "stable", "spectral_radius", "simulator_spectral_radius", "converged",
            "iterations", "wall_s"]
    cols += [f"beta_{n}" for n in names] + ["reused", "error"]
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in records:
            res = r.result or {}
            s = r.settings
            beta = res.get("beta") or [None] * len(names)
            w.writerow([r.id, r.kind, s["fs"], s["steps"], s.get("family", ""),
                        s.get("solver", ""), s.get("formula", ""), r.status,
                        *(repr(res.get(k)) if isinstance(res.get(k), float) else res.get(k, "")
                          for k in ("J", "e_ss2", "e_t2", "stable", "spectral_radius",
                                    "simulator_spectral_radius", "converged", "iterations")),
                        f"{r.wall_s:.3f}", *(repr(b) if b is not None else "" for b in beta),
                        r.reused, r.error or ""])
    return path


def _step_plot(fs: float) -> str:
    """File name of the step-response plot at ``fs``."""
    return f"step_fs{fs:g}.png"


def _response_text(v: dict) -> str:
    """A step response in summary.md: its error integral, or where it diverged, or why it
    failed."""
    if v["status"] != "ok":
        return "failed: " + v["error"]
    if v["diverged"]:
        return (f"diverged at t = {_fmt(v.get('diverged_at'), '.4g')} s (integral "
                f"{_fmt(v.get('error_integral_until_stop'), '.3e')} until then)")
    return f"{v['error_integral']:.3e}"


def _write_md(path: Path, study, records, software, responses, plot_names) -> Path:
    names = _state_names(records)
    lines = [f"# Study {study.name}", ""]
    if study.description:
        lines += [study.description, ""]
    s = study.settings()
    lines += [
        f"- model: `{s['model']['ref']}` with parameters `{s['model']['parameters']}`",
        f"- frame rates (Hz): {', '.join(f'{f:g}' for f in study.design.rates)}",
        f"- optimized families: {', '.join(study.design.formulas) or '(none)'}; solvers: "
        f"{', '.join(study.design.solvers) or '(none)'}; classical formulas: "
        f"{', '.join(study.design.compare) or '(none)'}",
        f"- environment: `{s['environment'] or 'defaults (the paper Section IV set-up)'}`",
        "- software: " + ", ".join(f"{k} {v}" for k, v in software.items() if k != "platform"),
        f"- tasks: {len(records)}, failed: {sum(not r.ok for r in records)}, reused from an "
        f"earlier run: {sum(r.reused for r in records)}",
        "",
        "J is the fidelity measure of the linearized design (infinite when the formula is "
        "unstable: rho >= 1). rho is the spectral radius of the whole augmented transition "
        "matrix (it decides stability; below 1 it is the slowest continuous mode's "
        "exp(lambda dt)); rho_sim that of its simulator block alone: the formula's own margin.",
        "",
        "| id | fs (Hz) | formula | J | rho | rho_sim | converged | iterations | "
        + " | ".join(f"beta[{n}]" for n in names) + " |",
        "|---" * (8 + len(names)) + "|",
    ]
    for r in records:
        res = r.result or {}
        if not r.ok:
            lines.append(f"| {r.id} | {r.settings['fs']:g} | {_label(r)} | FAILED | | | | | "
                         + " | ".join("" for _ in names) + " |")
            continue
        J = res.get("J")
        lines.append(
            f"| {r.id} | {r.settings['fs']:g} | {_label(r)} | "
            f"{_fmt(J) if J is not None else 'inf (unstable)'} | "
            f"{_fmt(res.get('spectral_radius'), '.6f')} | "
            f"{_fmt(res.get('simulator_spectral_radius'), '.6f')} | {_fmt(res.get('converged'))} | "
            f"{_fmt(res.get('iterations'))} | "
            + " | ".join(_fmt(b, ".6g") for b in res.get("beta", [])) + " |"
        )
    failed = [r for r in records if not r.ok]
    if failed:
        lines += ["", "## Failed tasks", ""]
        lines += [f"- `{r.id}`: {r.error}" for r in failed]
    if responses:
        lines += ["", "## Step responses", "",
                  "Integral of the squared output error of the real-time simulation of the "
                  "nonlinear plant (`optdisc.analysis.simulate`), per frame rate:", ""]
        for fs, by in sorted(responses.items()):
            plotted = _step_plot(fs) in plot_names
            lines.append(f"- {fs:g} Hz" + (f" (`{_step_plot(fs)}`)" if plotted else "") + ": "
                         + "; ".join(f"{v.get('label', k)} (`{k}`): {_response_text(v)}"
                                     for k, v in by.items()))
    if plot_names:
        lines += ["", "Plots: " + ", ".join(f"`{name}`" for name in plot_names) + "."]
    lines.append("")
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _at_least_a_decade(ax) -> None:
    """Widen a log J axis to one decade around its data when the data span less (one rate, or
    formulas of nearly equal J), so its tick labels are distinct."""
    lo, hi = ax.get_ylim()
    if 0 < lo < hi and hi / lo < 10:
        mid = math.sqrt(lo * hi)
        ax.set_ylim(mid / math.sqrt(10), mid * math.sqrt(10))


def _readable_span(ax) -> None:
    """Coefficients that agree to many digits (solvers at one rate) would be drawn on an axis
    of an offset plus 1e-7 steps: span at least 10 % of their size, without an offset."""
    lo, hi = ax.get_ylim()
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    need = 0.05 * abs(mid) if mid else 0.05
    if half < need:
        ax.set_ylim(mid - need, mid + need)
    ax.ticklabel_format(axis="y", useOffset=False)


def _plots(out: Path, study, records, responses) -> list:
    import matplotlib.pyplot as plt

    from ..analysis.plotting import (
        UNSTABLE_NOTE,
        draw_beta_vs_rate,
        draw_cost_vs_rate,
        plot_step_responses,
    )

    files = []
    families = list(study.design.formulas)
    panels = families or ["classical"]
    # one colour per solver and per classical formula, the same in every panel and plot
    names = list(study.design.solvers) + list(study.design.compare)
    colors = {k: f"C{i % 10}" for i, k in enumerate(names)}
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4.2), squeeze=False)
    for ax, fam in zip(axes[0], panels):
        series = {}
        for r in records:
            if not r.ok:
                continue
            if r.kind == "design" and r.settings["family"] != fam:
                continue
            if r.kind == "evaluate" and fam != "classical" and \
                    get_formula(r.settings["formula"]).family != fam:
                continue
            series.setdefault((r.kind, _label(r)), []).append(
                (r.settings["fs"], r.result.get("J")))
        ordered = sorted(series.items(), key=lambda kv: kv[0][0] != "design")
        for slot, ((kind, label), pts) in enumerate(ordered):
            pts.sort()
            style = dict(marker="o", ls="-") if kind == "design" else dict(marker="s", ls="--")
            draw_cost_vs_rate(ax, [p[0] for p in pts], [p[1] for p in pts], label=label,
                              color=colors[label.split()[-1]], slot=slot, ms=6, **style)
        _at_least_a_decade(ax)
        ax.set_title(f"{fam} formulas" if fam != "classical" else "classical formulas")
        ax.set_xlabel("frame rate fs (Hz)")
        ax.set_ylabel("fidelity J (lower is better)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{study.name}: J against frame rate ({UNSTABLE_NOTE})")
    fig.tight_layout()
    p = out / "J_vs_fs.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    files.append(p)

    names = _state_names(records)
    if families and names:
        fig, axes = plt.subplots(len(families), len(names),
                                 figsize=(3.4 * len(names), 3.0 * len(families)),
                                 squeeze=False, sharex=True)
        for i, fam in enumerate(families):
            for j, name in enumerate(names):
                ax = axes[i][j]
                for solver in study.design.solvers:
                    pts = sorted((r.settings["fs"], r.result["beta"][j]) for r in records
                                 if r.ok and r.kind == "design" and r.settings["family"] == fam
                                 and r.settings["solver"] == solver)
                    if pts:
                        draw_beta_vs_rate(ax, [p[0] for p in pts], [p[1] for p in pts],
                                          label=solver, alpha=0.8, color=colors[solver], ms=6)
                _readable_span(ax)
                ax.set_title(f"{fam}: beta[{name}]", fontsize=9)
                ax.grid(True, alpha=0.3)
                if i == len(families) - 1:
                    ax.set_xlabel("fs (Hz)")
                if j == 0:
                    ax.legend(fontsize=7)
        fig.suptitle(f"{study.name}: optimized coefficients against frame rate")
        fig.tight_layout()
        p = out / "beta_vs_fs.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(p)

    hold = dict(study.environment).get("hold", "zoh")
    for fs, by in sorted(responses.items()):
        ok = {k: v for k, v in by.items() if v["status"] == "ok"}
        if ok:
            files.append(plot_step_responses(
                ok, out / _step_plot(fs),
                title=f"{study.name}: step response at {fs:g} Hz ({hold} hold)"))
    return files


# -- the documents of the command line ---------------------------------------------------

#: The version of the schema of every JSON document optdisc writes (the ``--json`` output of
#: the commands, a result bundle's ``results.json``; docs/cli.md): raised when a key changes
#: meaning or goes away.
SCHEMA_VERSION = 1

#: The environment fields a document records (those the command line sets).
_ENVIRONMENT_FIELDS = ("alpha", "prefilter_order", "prefilter_cutoff_hz", "input_pole",
                       "input_noise", "prefilter_noise", "discretization_noise",
                       "initial_covariance", "hold")


def environment_record(env) -> dict:
    """The fields of an :class:`~optdisc.problem.environment.Environment` a document carries (a
    custom prefilter or input model has no plain form and is left out)."""
    return {k: getattr(env, k) for k in _ENVIRONMENT_FIELDS}


def document(kind: str, body: dict, *, model: str, parameters, environment=None,
             family=None) -> dict:
    """A JSON document of ``kind`` (``"design"``, ``"envelope-design"``, ``"schedule"``,
    ``"evaluation"``, ``"envelope-evaluation"``, ``"comparison"``): ``schema_version``,
    ``kind``, the ``model`` and its ``parameters``, the ``environment`` and the family
    (``family``, ``steps``, ``order``, ``structure``) ahead of ``body``."""
    head = {"schema_version": SCHEMA_VERSION, "kind": kind, "model": str(model),
            "parameters": dict(parameters)}
    if environment is not None:
        head["environment"] = environment_record(environment)
    if family is not None:
        head.update(family=str(family.name), steps=int(family.steps), order=int(family.order),
                    structure=str(family.structure))
    return {**head, **body}


def stamp(kind: str, body: dict) -> dict:
    """``body`` as a document of ``kind`` that is not a result of one model and family (a
    study run's summary, a reproduction, a fidelity map): ``schema_version`` and ``kind``
    ahead of it."""
    return {"schema_version": SCHEMA_VERSION, "kind": kind, **body}


def plant_parameters(plant) -> dict:
    """A plant's parameter values by name (a document's ``parameters``)."""
    return {k: q.value for k, q in plant.parameters.items()}


@dataclass(frozen=True)
class StoredDesign:
    """A design read back from any document optdisc writes (:func:`read_design`).

    Attributes
    ----------
    label : str
        Where it came from, for messages and provenance.
    model : str or None
        The model the design was made for.
    parameters : dict
        The model parameters it was made with.
    environment : Environment or None
    fs : float or None
    family : FormulaFamily or None
        ``None`` for a schedule (its family is the schedule's).
    beta : numpy.ndarray
        The family's free coefficients (empty for a schedule).
    J : float or None
        J as the document recorded it (of a schedule: ``None``).
    schedule : Schedule or None
        A coefficient schedule (``optdisc design --schedule``, a schedule task).
    points : tuple of dict
        The operating points of an envelope design (empty otherwise).
    """

    label: str
    model: str | None
    parameters: dict
    environment: object
    fs: float | None
    family: object
    beta: np.ndarray
    J: float | None
    schedule: object = None
    points: tuple = ()


def _family_of(rec: dict, where: str):
    """The formula family a record names: its registered ``family``, else its ``steps``,
    ``order`` and ``structure``."""
    from ..families.registry import FAMILIES, family_for

    name = rec.get("family")
    if isinstance(name, str) and name in FAMILIES:
        return FAMILIES[name]
    if "steps" not in rec:
        raise ConfigError(f"{where}: the design names no family (fields 'family' or 'steps')")
    return family_for(rec["steps"], rec.get("order"), rec.get("structure") or "diagonal")


def _beta_of(rec: dict, family, where: str) -> np.ndarray:
    """The free coefficients of a record: ``beta``, else its ``coefficients`` mapped back
    by the family."""
    if isinstance(rec.get("beta"), list) and rec["beta"]:
        return np.asarray(rec["beta"], dtype=float)
    B = rec.get("coefficients")
    if not isinstance(B, list) or not B:
        raise ConfigError(f"{where}: the design has neither 'beta' nor 'coefficients'")
    try:
        B = np.asarray(B, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: field 'coefficients' is not a table of numbers") from None
    if B.ndim not in (2, 3) or B.shape[0] != family.steps:
        raise ConfigError(f"{where}: 'coefficients' must be {family.steps} step weight lists, "
                          f"got shape {list(B.shape)}")
    return np.asarray(family.parameters_from_coefficients(B, B.shape[1]), dtype=float)


def _environment_of(doc: dict, where: str):
    from ..problem.environment import Environment

    env = doc.get("environment")
    if env is None:
        return None
    if not isinstance(env, dict):
        raise ConfigError(f"{where}: field 'environment' is not a table")
    return Environment(**env)


def _from_task(entry: dict, data: dict | None, ref: str) -> StoredDesign:
    """A study task (an entry of ``results.json``, or one saved on its own)."""
    from ..envelope import Schedule

    s, result = entry["settings"], entry["result"]
    model_spec = ((data or {}).get("study") or {}).get("settings", {}).get("model") or {}
    model = s.get("model", model_spec.get("ref"))
    params = dict(s.get("parameters", model_spec.get("parameters", {})) or {})
    env = _environment_of(s, ref)
    label = f"{str(ref).rpartition('/')[2]} ({entry.get('kind')})"
    if "schedule" in result and "beta" not in result:
        sched = Schedule.from_dict(result["schedule"], f"{ref}: result.schedule")
        return StoredDesign(f"{str(ref).rpartition('/')[2]} (schedule in {sched.variable})",
                            model, params, env, sched.fs, None, np.zeros(0), None, sched)
    rec = {**s, **{k: v for k, v in result.items() if k in ("family", "steps", "order",
                                                            "structure")}}
    if "family" not in result and s.get("family") is None:
        rec.pop("family", None)
    family = _family_of(rec, ref)
    return StoredDesign(label, model, params, env, float(s["fs"]), family,
                        _beta_of(result, family, ref), result.get("J"))


def _rows_key(row: dict) -> str:
    return f"{row.get('solver')}@{row.get('fs'):g}"


def _from_document(doc: dict, key: str, ref: str) -> StoredDesign:
    """A design in a document of ``optdisc design``, ``design --envelope``, ``design
    --schedule``, ``evaluate`` or ``compare`` (``key``: a row of a comparison)."""
    from ..envelope import Schedule

    where = f"--design {ref}"
    model, params = doc.get("model"), dict(doc.get("parameters") or {})
    env = _environment_of(doc, where)
    label = Path(str(ref).partition("#")[0]).name
    if "knots" in doc and "variable" in doc:
        sched = Schedule.from_dict(doc, where)
        return StoredDesign(f"{label} (schedule in {sched.variable})", model, params, env,
                            sched.fs, None, np.zeros(0), None, sched)
    rec = doc
    if isinstance(doc.get("rows"), list):
        rows = [r for r in doc["rows"] if isinstance(r, dict) and r.get("status") != "error"]
        keys = [_rows_key(r) for r in rows]
        solvers = [r.get("solver") for r in rows]
        if key in keys:
            rec = rows[keys.index(key)]
        elif key and solvers.count(key) == 1:
            rec = rows[solvers.index(key)]
        elif not key and len(rows) == 1:
            rec = rows[0]
        else:
            raise ConfigError(f"{where}: name one row of the comparison as FILE#SOLVER or "
                              f"FILE#SOLVER@FS: {', '.join(keys) or '(no row)'}")
        rec = {**{k: doc[k] for k in ("family", "steps", "order", "structure") if k in doc},
               **rec}
        label = f"{label}#{_rows_key(rec)}"
    elif key:
        raise ConfigError(f"{where}: #{key} names a row, but the file is not a comparison")
    if not (any(k in rec for k in ("beta", "coefficients"))
            and any(k in rec for k in ("family", "steps"))):
        raise ConfigError(
            f"--design {str(ref)!r} is neither RESULTS.json#ID (a task of a study bundle) nor "
            "a design saved by an optdisc command with --json (design, design --envelope, "
            "design --schedule, evaluate, compare)")
    family = _family_of(rec, where)
    if rec.get("fs") is None and doc.get("fs") is None:
        raise ConfigError(f"{where}: the design names no frame rate (field 'fs')")
    fs = float(rec.get("fs", doc.get("fs")))
    points = tuple(dict(p.get("parameters") or {}) for p in rec.get("points") or ()
                   if isinstance(p, dict))
    return StoredDesign(label, model, params, env, fs, family, _beta_of(rec, family, where),
                        rec.get("J"), None, points)


def read_design(ref) -> StoredDesign:
    """The design ``ref`` names: ``RESULTS.json#ID`` (a task of a study bundle), or a file of
    JSON that any command wrote (``optdisc design``, ``design --envelope``, ``design
    --schedule``, ``evaluate`` and ``compare`` with ``--json``, as ``FILE#SOLVER`` or
    ``FILE#SOLVER@FS`` for a row; a study task saved on its own).

    Raises
    ------
    ConfigError
        The file is missing or unreadable, holds no design, or ``#ID`` names none.
    """
    path, _, key = str(ref).partition("#")
    p = Path(path)
    doc = read_json(p / "results.json" if p.is_dir() else p, "--design file")
    if isinstance(doc, dict) and doc.get("format") == FORMAT:
        entry, data = find_design(ref)
        return _from_task(entry, data, ref)
    if not isinstance(doc, dict):
        raise ConfigError(f"--design {ref}: not a JSON object")
    if isinstance(doc.get("settings"), dict) and isinstance(doc.get("result"), dict):
        return _from_task(doc, None, ref)
    return _from_document(doc, key, ref)
