"""Beyond the paper: the rotor's fidelity J against the frame rate for every open s-step
family (s = 1..4, each order level, diagonal and full coefficients), AB1-AB4 and the exactly
discretized linearized plant, with the lowest stable rates, the rates matching AB2's
fidelity at 35 Hz and the best family at each rate."""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass

import numpy as np

from ..design import DEFAULT_SOLVER
from ..design.search import MINIMA_RTOL, StartRunner, embed, polish_on_margin, screened
from ..design.start import exact_candidates
from ..families.exact import ExactZOH
from ..families.registry import family_for, get_family, get_formula
from ..fidelity import evaluate, is_stable, spectral_radius
from ..model.loading import load_plant
from ..problem.augmented import make_problem

__all__ = ["BeyondThePaper", "compute_beyond", "BEYOND_GRID", "BEYOND_FAMILIES",
           "CLASSICAL"]

#: Frame rates of the sweep, Hz.
BEYOND_GRID = tuple(float(f) for f in np.arange(15.0, 60.01, 5.0))
#: (steps, order, structure) of the designed families, smallest first (each one's nested
#: and diagonal families come before it, so their optima are its starts). The free
#: families of two or more steps reach the design margin on the rotor (see
#: docs/multistep.md); the free full families of three and four steps (48 and 64
#: coefficients) are left out of the default sweep for its run time.
BEYOND_FAMILIES = (
    (1, 0, "diagonal"), (2, 1, "diagonal"), (2, 0, "diagonal"), (3, 1, "diagonal"),
    (3, 2, "diagonal"), (3, 0, "diagonal"), (4, 1, "diagonal"), (4, 2, "diagonal"),
    (4, 3, "diagonal"), (4, 0, "diagonal"),
    (1, 0, "full"), (2, 1, "full"), (2, 0, "full"),
)
#: The classical members evaluated.
CLASSICAL = ("ab1", "ab2", "ab3", "ab4")


@dataclass(frozen=True)
class Curve:
    """One line of the figure: J per rate (``None``: unstable or no design), the distinct
    minima the starts reached, the coefficients of the best design, the lowest stable rate
    on the grid and the rate at which J falls to AB2's J at 35 Hz (log-linear interpolation
    between grid rates; ``None`` when never)."""

    label: str
    kind: str
    J: list
    minima: list
    failed: list
    coefficients: list
    lowest_stable: float | None
    matching_rate: float | None
    rate_reduction: float | None


@dataclass(frozen=True)
class BeyondThePaper:
    """The section's numbers: the grid, AB2's J at 35 Hz, every curve, the best designed
    family per rate."""

    fs: list
    J_ab2_35: float
    curves: list
    best: list

    def as_dict(self) -> dict:
        return asdict(self)


def _matching(fs, J, target):
    for i, (f, j) in enumerate(zip(fs, J)):
        if j is not None and j <= target:
            if i == 0 or J[i - 1] is None:
                return f
            a, b = np.log(J[i - 1]), np.log(j)
            t = (np.log(target) - a) / (b - a) if b != a else 1.0
            return float(fs[i - 1] + t * (f - fs[i - 1]))
    return None


def _curve(label, kind, fs, J, minima, failed, coefs, target):
    low = next((f for f, j in zip(fs, J) if j is not None), None)
    rate = _matching(fs, J, target)
    return Curve(label, kind, J, minima, failed, coefs, low, rate,
                 None if rate is None else 1.0 - rate / 35.0)


def _design_best(pr, starts, rng, random_starts):
    """Best converged stable design over ``starts`` (label, beta) and ``random_starts``
    seeded perturbations of the best answer (5 % of ``1 + |beta|``), polished on the design
    margin where it lies there and the solver did not end with Newton steps there
    (:func:`~optdisc.design.search.polish_on_margin`; the reduced-space IPOPT's margin phase
    does); the solver's answer before any polish (the start this design gives the next rate
    and the larger families, whose runs are sensitive to a change of the start by J's
    rounding), the number of distinct minima and the number of runs that failed (accuracy
    guard, no convergence). The starts run lowest J first, each after the
    first a probe stopped when it cannot win (:class:`~optdisc.design.search.StartRunner`)."""
    runner = StartRunner(pr, DEFAULT_SOLVER, max_iter=300)
    points = screened(pr, [(lbl, b) for lbl, b in starts if b is not None])
    if not points:
        runner.run("automatic", None)
    for point in points:
        runner.run(point.source, point)
    if runner.incumbent is not None:
        for _ in range(random_starts):
            best = runner.incumbent.beta
            b = best + 0.05 * (1 + np.abs(best)) * rng.normal(size=best.size)
            if is_stable(spectral_radius(pr.phibar(b))):
                runner.run("random", b)
    results = sorted((r for r in runner.results if r.converged and r.stable),
                     key=lambda r: r.J)
    failed = runner.failed + sum(not (r.converged and r.stable) for r in runner.results)
    if not results:
        return None, None, 0, failed
    minima = []
    for r in results:
        if not minima or abs(r.J - minima[-1]) > MINIMA_RTOL * r.J:
            minima.append(r.J)
    return polish_on_margin(pr, results[0]), results[0].beta, len(minima), failed


def compute_beyond(fs_grid=BEYOND_GRID, families=BEYOND_FAMILIES, progress=None,
                   random_starts: int = 1, seed: int = 0) -> BeyondThePaper:
    """Sweep every family of ``families`` over ``fs_grid`` (see the module docstring).

    Starts of each design: the family's stable classical members (and the ZOH equivalent for
    a free full family, :func:`optdisc.design.start.exact_candidates`), the optimum of its
    nested family (one step fewer) and of its diagonal counterpart at the same rate, embedded,
    the optimum at the previous rate (continuation), run in ascending order of J at them, and
    ``random_starts`` seeded perturbations of the best answer (5 % of ``1 + |beta|``); every
    start after the first answer is a probe, stopped when it cannot win, and a best answer on
    the design margin is polished there (:mod:`optdisc.design.search`). Budget: at most
    ``s + 3 + random_starts`` reduced-space IPOPT runs of at most 300 iterations per family
    and rate.
    """
    say = progress or (lambda msg: None)
    lin = load_plant("rotor").linearize()
    n = lin.A.shape[0]
    fs = [float(f) for f in fs_grid]
    rng = np.random.default_rng(seed)
    ab2 = get_formula("ab2")
    target = evaluate(make_problem(lin, 35.0, 2), ab2.beta_vector(n)).J
    curves = []
    for name in CLASSICAL:
        f = get_formula(name)
        fam = get_family(f.family)
        J = []
        for r in fs:
            fid = evaluate(make_problem(lin, r, fam), f.beta_vector(n))
            J.append(fid.J if fid.stable else None)
        curves.append(_curve(name.upper(), "classical", fs, J, [], [], [], target))
    J = [evaluate(make_problem(lin, r, ExactZOH()), np.zeros(0)).J for r in fs]
    curves.append(_curve("exact ZOH (linear)", "reference", fs, J, [], [], [], target))
    found = {}  # (family name, fs) -> beta
    for s, p, st in families:
        fam = family_for(s, p, st)
        say(f"beyond the paper: {fam.name}")
        Js, minima, failed, coefs = [], [], [], []
        prev = None
        for r in fs:
            pr = make_problem(lin, r, fam)
            starts = [(lbl, b) for lbl, b in fam.start_candidates(n) + exact_candidates(pr)
                      if is_stable(spectral_radius(pr.phibar(b)))]
            for other in (fam.nested_family(), fam.diagonal_family()):
                if other is not None and other is not fam and (other.name, r) in found:
                    starts.append(("embedded", embed(other, found[other.name, r], fam, n)))
            if prev is not None:
                starts.append(("previous rate", prev))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                best, unpolished, count, bad = _design_best(pr, starts, rng, random_starts)
            if best is None:
                Js.append(None)
                minima.append(0)
                coefs.append(None)
                prev = None
            else:
                found[fam.name, r] = unpolished
                prev = unpolished
                Js.append(float(best.J))
                minima.append(int(count))
                coefs.append(np.asarray(fam.coefficients(best.beta, n)).tolist())
            failed.append(int(bad))
        curves.append(_curve(fam.name, st, fs, Js, minima, failed, coefs, target))
    best = []
    designed = [c for c in curves if c.kind in ("diagonal", "full")]
    for i, _ in enumerate(fs):
        vals = [(c.J[i], c.label) for c in designed if c.J[i] is not None]
        best.append(min(vals)[1] if vals else None)
    return BeyondThePaper(fs, float(target), curves, best)
