"""The behaviour corpus: numbers a redesign of the package must keep.

Record the corpus with the installed optdisc, then check a later optdisc against it::

    python scripts/behaviour_corpus.py record --out tests/data/behaviour_corpus.json
    python scripts/behaviour_corpus.py compare tests/data/behaviour_corpus.json
    python scripts/behaviour_corpus.py compare CORPUS.json --only "point/rotor/*"
    python scripts/behaviour_corpus.py list

``compare`` recomputes every case of the file (or those matching ``--only`` globs, repeatable)
from the case's recorded ``spec``, prints the worst relative difference per case and quantity
group, and exits 0 when everything agrees, 1 otherwise (each failing case is named with its
worst quantity). ``tests/test_behaviour_corpus.py`` runs a fast subset; the full compare
(about 30 s on two cores; recording takes as long) is run by hand before and after a
redesign.

Cases (``list`` prints them):

* ``point/MODEL/FSHz/FORMULA``: AB1-AB4 (the classical members, each in its own family) on the
  five bundled models (rotor, spring_mass, pendulum, two_mass, aerosonde as ``load_plant``
  gives them, trimmed and linearized by ``make_problem``) at two frame rates each: J, e_ss2,
  e_t2, stability and both spectral radii (of all of Phi_bar and of its simulator block).
* ``point/MODEL/FSHz/FAMILY/SOLVER``: designs of the paper's two families (``one-step``,
  ``two-step``) by ``ipopt-reduced`` and ``paper`` (named explicitly: the default solver is
  not part of the corpus): coefficients and the same fidelity numbers. The paper's algorithm
  on two_mass is capped at 300 iterations (it does not converge within them there; the
  bundled two_mass study notes minutes per design): the cap is in the spec, and the capped
  answer is as deterministic as a converged one.
* ``free/...`` and ``full/...``: the free two-step family (order 0) and the full-structure
  one-step family (an n x n coefficient matrix) by ``ipopt-reduced``: on the rotor at 30 and
  35 Hz respectively, on the aerosonde at both its rates.
* ``environment/rotor/30Hz/NAME``: three environments (the default; the first-order hold
  ``foh``; alpha 0.5 with input noise, a faster input pole and a 4th-order 10 Hz prefilter):
  AB2 at 30 Hz (unstable: J null, radii kept) and 35 Hz, and the two-step design.
* ``envelope/...``: the rotor over W = 12000, 16400, 22000 at 30 Hz by ipopt-reduced, the sum
  of J and the worst J (epigraph): coefficients, the objective's value and per-point J, e_ss2,
  e_t2 and radii.
* ``schedule/...``: a schedule over W = 12000, 17000, 22000 at 30 Hz: each knot's
  coefficients and J, and the midpoints' interpolated coefficients, J and radii.
* ``codegen/...`` and ``fmu/...``: the rotor's two-step 30 Hz ipopt-reduced design as
  generated C (compiled with the system C compiler and ``-ffp-contract=off``, run by a small
  driver) and as an FMI 2.0 FMU (built by optdisc, stepped by FMPy's ``FMU2Slave``), both fed
  the same 200 piecewise-constant inputs: the frames (states and outputs). Their coefficients
  are the recorded design's (in the spec), so the frames check the code, not the design again.

Relative difference (``reldiff``):

* a scalar: ``|a - b| / max(|a|, |b|, floor)``; the floor is ``TINY = 1e-300`` except for the
  parts of J, ``e_ss2`` and ``e_t2``, whose floor is the same group's ``|J|`` (``e_ss2`` is
  exactly 0 with alpha = 1 and no noise, and a part is only as accurate as J's scale);
* a vector (coefficients): the max norm relative to the vector's scale,
  ``max_i |a_i - b_i| / max(max_i |a_i|, max_i |b_i|, TINY)`` (an entry near 0 is measured
  against the vector, as rounding of a solver's answer is);
* a table of frames (rows = frames, columns = signals): per column, relative to the column's
  largest magnitude (as in tests/test_codegen.py), the worst column reported;
* booleans, ``None`` (an unstable J) and shapes must match exactly (else the difference is inf).

Tolerances: ``--rtol`` (default 1e-12) for every quantity but the frames, ``--frames-rtol``
(default 1e-14) for the frames. ``TOLERANCES`` below holds per-quantity exceptions with their
reasons; it is empty: record twice and compare, every quantity agrees to the bit on one
machine.

Only ``optdisc_api`` below names optdisc: a redesign that moves names edits that function.
The file is plain JSON written with optdisc's serializer (non-finite values are null).
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np

FORMAT = "optdisc-behaviour-corpus"
FORMAT_VERSION = 1
TINY = 1e-300
#: Quantity suffix -> (rtol, reason): exceptions to ``--rtol``/``--frames-rtol`` (none needed).
TOLERANCES: dict[str, tuple[float, str]] = {}


# -- the only function that names optdisc's layout ----------------------------------------------
def optdisc_api() -> SimpleNamespace:
    """Every optdisc callable the corpus uses, all top-level names of ``import optdisc``."""
    import optdisc

    return SimpleNamespace(
        version=optdisc.__version__,
        load_plant=optdisc.load_plant,
        Environment=optdisc.Environment,
        make_problem=optdisc.make_problem,           # (plant, fs, family, env)
        get_formula=optdisc.get_formula,             # .beta_vector(n), .family (its family name)
        evaluate=optdisc.evaluate,                   # -> J, e_ss2, e_t2, stable, both radii
        design=optdisc.design,                       # (problem, solver, **options)
        make_envelope=optdisc.make_envelope,         # (model, {name: values}, fs, family, env)
        design_envelope=optdisc.design_envelope,     # (ep, objective, solver)
        design_schedule=optdisc.design_schedule,     # (model, name, knots, fs, family, env)
        generate_c=optdisc.generate_c,               # (plant, fs, beta, family, out_dir) -> .source
        build_fmu=optdisc.build_fmu,                 # (plant, fs, beta, family, path)
        jsonable=optdisc.jsonable,
        software_versions=optdisc.software_versions,
    )


# -- the cases ------------------------------------------------------------------------------------
#: Two frame rates per model: the rotor's paper rates, and rates of the bundled studies and tests
#: where the paper's designs exist and are quick.
RATES = {"rotor": (30.0, 35.0), "spring_mass": (20.0, 50.0), "pendulum": (10.0, 20.0),
         "two_mass": (2000.0, 3000.0), "aerosonde": (5.0, 10.0)}
CLASSICAL = ("ab1", "ab2", "ab3", "ab4")
PAPER_FAMILIES = ("one-step", "two-step")
SOLVERS = ("ipopt-reduced", "paper")
#: Solver options by (model, solver): the paper's algorithm needs minutes on two_mass.
OPTIONS = {("two_mass", "paper"): {"max_iter": 300}}
#: The free two-step family (order 0) and the full-structure one-step family, by IPOPT.
FREE_FULL = (("free", "rotor", 30.0, "2-step-order0"),
             ("full", "rotor", 35.0, "1-step-order0-full"),
             *((k, "aerosonde", fs, fam) for fs in RATES["aerosonde"]
               for k, fam in (("free", "2-step-order0"), ("full", "1-step-order0-full"))))
ENVIRONMENTS = {
    "default": {},
    "foh": {"hold": "foh"},
    "noisy-prefilter4": {"alpha": 0.5, "input_noise": 1.0, "input_pole": -1.0,
                         "prefilter_order": 4, "prefilter_cutoff_hz": 10.0},
}
FRAMES = 200
#: The rotor's pitch input around trim: +3 deg from frame 20, -2 deg from 80, +1 deg from 140.
INPUT_STEPS = ((20, np.deg2rad(3.0)), (80, np.deg2rad(-2.0)), (140, np.deg2rad(1.0)))
CODE_DESIGN = "point/rotor/30Hz/two-step/ipopt-reduced"


def case_specs() -> list[dict]:
    """Every case's spec, in recording order (the codegen and FMU cases last: they take their
    coefficients from ``CODE_DESIGN``)."""
    out = []
    for model, rates in RATES.items():
        for fs in rates:
            for f in CLASSICAL:
                out.append({"id": f"point/{model}/{fs:g}Hz/{f}", "kind": "classical",
                            "model": model, "fs": fs, "formula": f})
            for fam in PAPER_FAMILIES:
                for solver in SOLVERS:
                    out.append({"id": f"point/{model}/{fs:g}Hz/{fam}/{solver}", "kind": "design",
                                "model": model, "fs": fs, "family": fam, "solver": solver,
                                "options": OPTIONS.get((model, solver), {})})
    for prefix, model, fs, fam in FREE_FULL:
        out.append({"id": f"{prefix}/{model}/{fs:g}Hz/{fam}/ipopt-reduced", "kind": "design",
                    "model": model, "fs": fs, "family": fam, "solver": "ipopt-reduced",
                    "options": {}})
    for name, kw in ENVIRONMENTS.items():
        out.append({"id": f"environment/rotor/30Hz/{name}", "kind": "environment",
                    "model": "rotor", "fs": 30.0, "family": "two-step", "env": kw,
                    "formula": "ab2", "formula_rates": [30.0, 35.0], "solver": "ipopt-reduced"})
    for objective in ("sum", "max"):
        out.append({"id": f"envelope/rotor/30Hz/W/{objective}/ipopt-reduced",
                    "kind": "envelope", "model": "rotor", "fs": 30.0, "family": "two-step",
                    "envelope": {"W": [12000.0, 16400.0, 22000.0]}, "objective": objective,
                    "solver": "ipopt-reduced"})
    out.append({"id": "schedule/rotor/30Hz/W/ipopt-reduced", "kind": "schedule",
                "model": "rotor", "fs": 30.0, "family": "two-step", "variable": "W",
                "knots": [12000.0, 17000.0, 22000.0], "solver": "ipopt-reduced"})
    for kind in ("codegen", "fmu"):
        out.append({"id": f"{kind}/rotor/30Hz/two-step", "kind": kind, "model": "rotor",
                    "fs": 30.0, "family": "two-step", "beta_from": CODE_DESIGN, "beta": None,
                    "frames": FRAMES, "input_steps": [[k, float(d)] for k, d in INPUT_STEPS]})
    return out


class Runner:
    """Computes cases with one optdisc (plants loaded once)."""

    def __init__(self):
        self.od = optdisc_api()
        self._plants = {}

    def plant(self, model):
        if model not in self._plants:
            self._plants[model] = self.od.load_plant(model)
        return self._plants[model]

    def env(self, kw=None):
        return self.od.Environment(**(kw or {}))

    def run(self, spec: dict) -> tuple[dict, dict]:
        """``(values, info)``: the compared quantities and uncompared context."""
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            values, info = getattr(self, "case_" + spec["kind"])(spec)
        info["warnings"] = sorted({w.category.__name__ for w in caught})
        return values, info

    # fidelity of a coefficient vector, as quantities under a prefix
    @staticmethod
    def _fid(f, prefix="") -> dict:
        return {prefix + "J": f.J, prefix + "e_ss2": f.e_ss2, prefix + "e_t2": f.e_t2,
                prefix + "stable": bool(f.stable),
                prefix + "spectral_radius": float(f.spectral_radius),
                prefix + "simulator_spectral_radius": float(f.simulator_spectral_radius)}

    def _classical(self, model, fs, formula, env=None, prefix=""):
        plant = self.plant(model)
        f = self.od.get_formula(formula)
        problem = self.od.make_problem(plant, fs, f.family, env if env is not None else self.env())
        return self._fid(self.od.evaluate(problem, f.beta_vector(plant.n)), prefix)

    def _design(self, model, fs, family, solver, options, env=None, prefix=""):
        problem = self.od.make_problem(self.plant(model), fs, family,
                                       env if env is not None else self.env())
        r = self.od.design(problem, solver, **options)
        values = {prefix + "beta": np.asarray(r.beta, dtype=float), **self._fid(r, prefix)}
        info = {"converged": bool(r.converged), "iterations": int(r.iterations),
                "parameter_names": list(r.parameter_names or r.state_names),
                "message": str(r.message)}
        return values, info

    def case_classical(self, s):
        return self._classical(s["model"], s["fs"], s["formula"]), {}

    def case_design(self, s):
        return self._design(s["model"], s["fs"], s["family"], s["solver"], s["options"])

    def case_environment(self, s):
        env = self.env(s["env"])
        values = {}
        for fs in s["formula_rates"]:
            values.update(self._classical(s["model"], fs, s["formula"], env,
                                          f"{s['formula']}@{fs:g}Hz."))
        v, info = self._design(s["model"], s["fs"], s["family"], s["solver"], {}, env,
                               "design.")
        values.update(v)
        return values, info

    def case_envelope(self, s):
        ep = self.od.make_envelope(s["model"], s["envelope"], s["fs"], s["family"], self.env())
        d = self.od.design_envelope(ep, s["objective"], s["solver"])
        values = {"beta": np.asarray(d.beta, dtype=float), "value": float(d.value)}
        for p in d.points:
            values.update(self._fid(p, f"{_label(p.parameters)}."))
        return values, {"converged": bool(d.converged), "iterations": int(d.iterations),
                        "parameter_names": list(d.parameter_names)}

    def case_schedule(self, s):
        sc = self.od.design_schedule(s["model"], s["variable"], s["knots"], s["fs"], s["family"],
                                     self.env(), solver=s["solver"])
        values = {}
        for k, b, J in zip(sc.knots, sc.betas, sc.knot_J):
            values[f"knot {s['variable']}={k:g}.beta"] = np.asarray(b, dtype=float)
            values[f"knot {s['variable']}={k:g}.J"] = float(J)
        for c in sc.midpoints:
            pre = f"midpoint {s['variable']}={c.value:g}."
            values[pre + "beta"] = np.asarray(c.beta, dtype=float)
            values.update({pre + "J": c.J, pre + "stable": bool(c.stable),
                           pre + "spectral_radius": float(c.spectral_radius),
                           pre + "simulator_spectral_radius": float(c.simulator_spectral_radius)})
        return values, {"parameter_names": list(sc.parameter_names)}

    def _inputs(self, plant, s):
        op = plant.trim()
        U = np.tile(np.asarray(op.u0, dtype=float), (s["frames"], 1))
        for k, d in s["input_steps"]:
            U[int(k):] = np.asarray(op.u0, dtype=float) + float(d)
        return U

    def case_codegen(self, s):
        cc = shutil.which("cc") or shutil.which("gcc")
        if cc is None:
            raise RuntimeError("no C compiler (cc/gcc) on PATH")
        plant = self.plant(s["model"])
        U = self._inputs(plant, s)
        with tempfile.TemporaryDirectory(prefix="corpus-c-") as tmp:
            tmp = Path(tmp)
            gen = self.od.generate_c(plant, s["fs"], s["beta"], s["family"], tmp / "gen",
                                     formula="behaviour corpus")
            pre = gen.prefix
            P = pre.upper()
            table = ",\n".join("{" + ", ".join(repr(float(v)) for v in row) + "}" for row in U)
            (tmp / "driver.c").write_text(f"""
#include <stdio.h>
#include "{pre}_frame.h"
static const double U[{len(U)}][{P}_FRAME_NU] = {{
{table}
}};
int main(void) {{
    {pre}_frame_state s;
    double y[{P}_FRAME_NY];
    int k, i;
    if ({pre}_frame_init(&s)) return 1;
    for (k = 0; k < {len(U)}; ++k) {{
        if ({pre}_frame_step(&s, U[k], y)) return 2;
        for (i = 0; i < {P}_FRAME_NX; ++i) printf("%.17g ", s.x[i]);
        for (i = 0; i < {P}_FRAME_NY; ++i) printf("%.17g ", y[i]);
        printf("\\n");
    }}
    return 0;
}}
""")
            exe = tmp / "driver"
            flags = ["-std=c99", "-O2", "-ffp-contract=off"]
            subprocess.run([cc, *flags, "-I", str(gen.source.parent), str(tmp / "driver.c"),
                            str(gen.source), "-lm", "-o", str(exe)], check=True,
                           capture_output=True, text=True)
            out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
        rows = np.array([[float(v) for v in line.split()] for line in out.splitlines()])
        n = plant.n
        return ({"frames.x": rows[:, :n], "frames.y": rows[:, n:]},
                {"columns.x": list(plant.state_names), "columns.y": list(plant.output_names),
                 "compiler_flags": flags})

    def case_fmu(self, s):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        plant = self.plant(s["model"])
        U = self._inputs(plant, s)
        dt = 1.0 / s["fs"]
        with tempfile.TemporaryDirectory(prefix="corpus-fmu-") as tmp:
            path = Path(tmp) / f"{plant.name}.fmu"
            self.od.build_fmu(plant, s["fs"], s["beta"], s["family"], path,
                              formula="behaviour corpus")
            md = read_model_description(str(path))
            vr = {v.name: v.valueReference for v in md.modelVariables}
            states = [f"state.{nm}" for nm in plant.state_names]
            unzipped = extract(str(path), unzipdir=str(Path(tmp) / "unzipped"))
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                            modelIdentifier=md.coSimulation.modelIdentifier,
                            instanceName="corpus")
            fmu.instantiate()
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            X, Y = [], []
            vin = [vr[nm] for nm in plant.input_names]
            vx, vy = [vr[nm] for nm in states], [vr[nm] for nm in plant.output_names]
            for k, u in enumerate(U):
                fmu.setReal(vin, [float(v) for v in u])
                fmu.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
                X.append(fmu.getReal(vx))
                Y.append(fmu.getReal(vy))
            fmu.terminate()
            fmu.freeInstance()
        return ({"frames.x": np.array(X), "frames.y": np.array(Y)},
                {"columns.x": states, "columns.y": list(plant.output_names),
                 "semantics": "row k: after the step from t_k with input U[k]: x_{k+1} and "
                              "the output the FMU then reports"})


def _label(params: dict) -> str:
    return ",".join(f"{k}={float(v):g}" for k, v in params.items())


# -- relative differences -------------------------------------------------------------------------
PART_FLOOR = {"e_ss2": "J", "e_t2": "J"}
GROUPS = (("J", ("J", "value")), ("e_ss2", ("e_ss2",)), ("e_t2", ("e_t2",)),
          ("rho", ("spectral_radius",)), ("rho_sim", ("simulator_spectral_radius",)),
          ("beta", ("beta",)), ("frames", ("x", "y")), ("flags", ("stable",)))


def _suffix(q: str) -> str:
    return q.rsplit(".", 1)[-1]


def group_of(q: str) -> str:
    s = _suffix(q)
    return next((g for g, sfx in GROUPS if s in sfx), "other")


def reldiff(a, b, floor: float = TINY) -> float:
    """The relative difference of two recorded values (module docstring)."""
    if a is None or b is None:
        return 0.0 if a is None and b is None else math.inf
    if isinstance(a, bool) or isinstance(b, bool):
        return 0.0 if isinstance(a, bool) and isinstance(b, bool) and a == b else math.inf
    A = np.asarray(a, dtype=float)
    B = np.asarray(b, dtype=float)
    if A.shape != B.shape:
        return math.inf
    if A.size == 0:
        return 0.0
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        return 0.0 if np.array_equal(A, B, equal_nan=True) else math.inf
    if A.ndim == 0:
        return float(abs(A - B) / max(abs(A), abs(B), floor, TINY))
    if A.ndim == 1:
        return float(np.max(np.abs(A - B)) / max(np.max(np.abs(A)), np.max(np.abs(B)), TINY))
    scale = np.maximum(np.max(np.abs(A), axis=0), np.max(np.abs(B), axis=0))
    return float(np.max(np.max(np.abs(A - B), axis=0) / np.maximum(scale, TINY)))


def _floor(q: str, mine: dict, theirs: dict) -> float:
    s = _suffix(q)
    if s not in PART_FLOOR:
        return TINY
    ref = q[: len(q) - len(s)] + PART_FLOOR[s]
    vals = [abs(v) for v in (mine.get(ref), theirs.get(ref)) if isinstance(v, (int, float))]
    return max(vals + [TINY])


def tolerance(q: str, rtol: float, frames_rtol: float) -> float:
    s = _suffix(q)
    if s in TOLERANCES:
        return TOLERANCES[s][0]
    return frames_rtol if group_of(q) == "frames" else rtol


# -- record and compare ---------------------------------------------------------------------------
def _select(ids, patterns):
    if not patterns:
        return list(ids)
    return [i for i in ids if any(fnmatch.fnmatchcase(i, p) for p in patterns)]


def record(out: Path, patterns=()) -> int:
    od = optdisc_api()
    runner = Runner()
    specs = case_specs()
    chosen = set(_select([s["id"] for s in specs], patterns))
    cases, results, t_all = {}, {}, time.perf_counter()
    for spec in specs:
        if spec["id"] not in chosen:
            continue
        spec = dict(spec)
        if "beta_from" in spec:
            src = results.get(spec["beta_from"])
            if src is None:  # recorded alone: design it first
                base = next(s for s in specs if s["id"] == spec["beta_from"])
                src = runner.run(base)[0]
                results[spec["beta_from"]] = src
            spec["beta"] = [float(b) for b in src["beta"]]
        t = time.perf_counter()
        values, info = runner.run(spec)
        results[spec["id"]] = values
        cases[spec["id"]] = {"spec": spec, "values": values, "info": info}
        print(f"{time.perf_counter() - t:7.2f} s  {spec['id']}", file=sys.stderr, flush=True)
    doc = {"format": FORMAT, "format_version": FORMAT_VERSION,
           "recorded_with": od.software_versions(),
           "reldiff": "see scripts/behaviour_corpus.py", "cases": cases}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(od.jsonable(doc), indent=1, allow_nan=False) + "\n",
                   encoding="utf-8")
    print(f"recorded {len(cases)} cases to {out} in {time.perf_counter() - t_all:.1f} s",
          file=sys.stderr)
    return 0


def compare(path: Path, rtol: float, frames_rtol: float, patterns=()) -> int:
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    if doc.get("format") != FORMAT:
        print(f"{path}: not a behaviour corpus (format {doc.get('format')!r})", file=sys.stderr)
        return 1
    od = optdisc_api()
    runner = Runner()
    ids = _select(doc["cases"], patterns)
    if not ids:
        print(f"no case of {path} matches {list(patterns)}", file=sys.stderr)
        return 1
    known = {s["id"] for s in case_specs()}
    for i in sorted(set(doc["cases"]) - known):
        print(f"note: corpus case {i} is no longer defined by this script (still compared)",
              file=sys.stderr)
    if not patterns:
        for i in sorted(known - set(doc["cases"])):
            print(f"note: case {i} is not in the corpus (not compared)", file=sys.stderr)
    cols = [g for g, _ in GROUPS] + ["other"]
    width = max(len(i) for i in ids)
    print(f"optdisc {od.version} against {path} (recorded with optdisc "
          f"{doc['recorded_with'].get('optdisc')}); rtol {rtol:g}, frames {frames_rtol:g}")
    print(f"{'case':<{width}}  " + "  ".join(f"{c:>8}" for c in cols) + "  status")
    failures, t0 = [], time.perf_counter()
    for cid in ids:
        case = doc["cases"][cid]
        want = case["values"]
        try:
            got_raw, _ = runner.run(case["spec"])
            got = od.jsonable(got_raw)
        except Exception as exc:  # a case that no longer runs is a failure, named
            failures.append((cid, f"raised {type(exc).__name__}: {str(exc)[:200]}"))
            print(f"{cid:<{width}}  " + "  ".join(f"{'-':>8}" for _ in cols) + "  ERROR")
            continue
        worst = dict.fromkeys(cols, None)
        bad = []
        for q in sorted(set(want) | set(got)):
            if q not in want or q not in got:
                d = math.inf
            else:
                d = reldiff(want[q], got[q], _floor(q, want, got))
            g = group_of(q)
            worst[g] = d if worst[g] is None else max(worst[g], d)
            tol = tolerance(q, rtol, frames_rtol)
            if not d <= tol:
                bad.append((d, q, tol))
        cells = "  ".join(f"{'':>8}" if worst[c] is None else f"{worst[c]:8.1e}" for c in cols)
        print(f"{cid:<{width}}  {cells}  {'FAIL' if bad else 'ok'}")
        if bad:
            d, q, tol = max(bad)
            more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
            failures.append((cid, f"{q}: relative difference {d:.3g} > {tol:g}{more}"))
    print(f"{len(ids)} cases compared in {time.perf_counter() - t0:.1f} s; "
          f"{len(failures)} failed")
    for cid, why in failures:
        print(f"FAIL {cid}: {why}")
    return 1 if failures else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="compute every case and write the corpus")
    r.add_argument("--out", required=True, type=Path)
    r.add_argument("--only", action="append", default=[], metavar="GLOB")
    c = sub.add_parser("compare", help="recompute the corpus's cases and compare")
    c.add_argument("file", type=Path)
    c.add_argument("--rtol", type=float, default=1e-12)
    c.add_argument("--frames-rtol", type=float, default=1e-14)
    c.add_argument("--only", action="append", default=[], metavar="GLOB")
    sub.add_parser("list", help="print the case ids")
    a = ap.parse_args(argv)
    if a.cmd == "record":
        return record(a.out, a.only)
    if a.cmd == "compare":
        return compare(a.file, a.rtol, a.frames_rtol, a.only)
    for s in case_specs():
        print(s["id"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
