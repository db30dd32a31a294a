"""Reproduction of the paper's Section IV (rotor designs, stability rates, the 29% claim,
readings of the open modelling choices, Figs. 2-5) as numbers for the report."""

from __future__ import annotations

import contextlib
import io
import itertools
import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from ..design import DEFAULT_SOLVER, PAPER_SOLVER, SOLVERS, design, get_solver
from ..errors import (
    ConfigError,
    NoStableStartError,
    OptdiscError,
    SolverError,
    UnstableDesignError,
)
from ..families.registry import get_formula
from ..fidelity import cost, is_stable, simulator_spectral_radius, spectral_radius
from ..model.loading import load_plant
from ..problem.augmented import make_problem
from ..problem.environment import Environment
from ..serialize import software_versions

__all__ = [
    "PAPER_BETA",
    "PAPER_ORDER_GUESS",
    "Reading",
    "READINGS",
    "reading_environment",
    "ordering_table",
    "min_spectral_radius",
    "bisect_rate",
    "AB2Stability",
    "RateSweep",
    "ReproductionData",
    "Reproduction",
    "compute_reproduction",
    "reproduce",
    "FIGURE_RUNS",
]

#: The coefficient vectors printed in Section IV, in the paper's (unstated) order.
PAPER_BETA = {
    30.0: (1.78325, 1.00791, 1.65778, 1.41291),
    25.0: (1.75576, 0.91654, 1.66885, 1.42628),
}
#: The state order we find for the printed vectors (reading 14 of docs/paper.md); checked in the
#: report by evaluating all 24 orderings.
PAPER_ORDER_GUESS = ("beta_dot", "beta", "zeta_dot", "zeta")
#: Options per solver: the paper's algorithm converges linearly here (about 1000-3000
#: iterations to its own rtol 1e-13 on the rotor); 6000 iterations bound the reproduction's
#: run time with room to spare.
SOLVER_OPTIONS = {PAPER_SOLVER: {"max_iter": 6000}, DEFAULT_SOLVER: {"max_iter": 300}}
#: Lower end of the search for the lowest rate with a stable optimized design, Hz.
LOWEST_RATE_SEARCHED = 2.0
#: Bisection tolerance on frame rates, Hz.
RATE_TOL = 0.01


@dataclass(frozen=True)
class Reading:
    """One reading of the open modelling choices of Section IV (readings 10-13 of docs/paper.md)."""

    name: str
    item: str
    description: str
    inflow: str = "coupled"
    input_pole: float = -0.01
    cutoff: str = "hz"  # "hz": cutoff = fs Hz; "rad": cutoff = fs rad/s = fs/(2 pi) Hz
    initial_covariance: str = "input"


#: The default reading (what :class:`Environment` and the rotor model default to) and one
#: alternative per open item, each changing one choice.
READINGS = (
    Reading("default", "-", "inflow coupled (lam(theta) from Eq. 71), input pole -0.01 rad/s, "
            "cutoff = fs in Hz, X0 on the input state"),
    Reading("inflow-frozen", "10", "induced inflow frozen at its trim value lam0 when "
            "linearized", inflow="frozen"),
    Reading("input-pole-100", "11", "input lag read as time constant 0.01 s (pole -100 rad/s)",
            input_pole=-100.0),
    Reading("cutoff-rad", "12", "prefilter cutoff = fs read in rad/s (fs/(2 pi) Hz)",
            cutoff="rad"),
    Reading("x0-sphere", "13", "X0 = I/N: uniform on the unit sphere of the augmented state",
            initial_covariance="sphere"),
)


def reading_environment(reading: Reading, fs: float, base: Environment | None = None):
    """The :class:`Environment` of ``reading`` at frame rate ``fs``."""
    env = base if base is not None else Environment()
    cutoff = None if reading.cutoff == "hz" else fs / (2.0 * math.pi)
    return replace(env, input_pole=reading.input_pole, prefilter_cutoff_hz=cutoff,
                   initial_covariance=reading.initial_covariance)


def _perm_label(perm, names):
    return "[" + ", ".join(names[i] for i in perm) + "]"


def ordering_table(problem, paper_beta) -> list[dict]:
    """J of the paper's vector under each of the ``n!`` assignments of its entries to states.

    Entry ``j`` of the printed vector is given to state ``perm[j]``; rows sorted by J
    (unstable last).
    """
    paper = np.asarray(paper_beta, dtype=float)
    names = problem.state_names
    rows = []
    for perm in itertools.permutations(range(paper.size)):
        b = np.empty_like(paper)
        b[list(perm)] = paper
        F = problem.phibar(b)
        rho = spectral_radius(F)
        J = cost(problem, b)
        rows.append({"order": _perm_label(perm, names), "perm": list(perm),
                     "beta": b.tolist(), "J": J if math.isfinite(J) else None,
                     "stable": is_stable(rho), "spectral_radius": rho})
    rows.sort(key=lambda r: (r["J"] is None, r["J"] if r["J"] is not None else 0.0))
    return rows


def min_spectral_radius(problem, starts) -> tuple[float, np.ndarray]:
    """Smallest spectral radius of ``Phi_bar(beta)`` found by Nelder-Mead from each start
    (a local search on a non-smooth function: an upper bound on the true minimum)."""
    best = (np.inf, None)
    for b0 in starts:
        import scipy.optimize as sopt  # here, not at the top: 0.16 s of start-up
        r = sopt.minimize(lambda b: spectral_radius(problem.phibar(b)), np.asarray(b0, float),
                          method="Nelder-Mead",
                          options={"xatol": 1e-6, "fatol": 1e-9, "maxfev": 3000})
        if r.fun < best[0]:
            best = (float(r.fun), np.asarray(r.x))
    return best


def bisect_rate(stable_at, lo: float, hi: float, tol: float = RATE_TOL) -> float:
    """Lowest rate in ``[lo, hi]`` at which ``stable_at`` holds, assuming it is unstable at
    ``lo`` and stable at ``hi`` with one switch between (bisection to ``tol`` Hz)."""
    if not stable_at(hi):
        raise OptdiscError(f"bisection: not stable at the upper rate {hi:g} Hz")
    if stable_at(lo):
        return lo
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if stable_at(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _check_solver_name(name, what: str) -> None:
    """Refuse a solver name that is not registered (a registered solver whose optional
    dependency is missing is only skipped, as a cross-check)."""
    if not isinstance(name, str) or name not in SOLVERS:
        raise ConfigError(f"{what}: unknown solver {name!r}; known solvers: "
                          f"{', '.join(SOLVERS)}")


def _solver_available(name) -> bool:
    if name not in SOLVERS:
        return False
    try:
        get_solver(name)
    except (ImportError, AttributeError):
        return False
    return True


class _RotorCases:
    """Holds the plant(s) and caches; every number of the report is computed here."""

    def __init__(self, solver, check_solver, progress, fast_solver=DEFAULT_SOLVER):
        _check_solver_name(solver, "solver")
        _check_solver_name(check_solver, "check_solver")
        self.solver = solver
        self.fast_solver = fast_solver if _solver_available(fast_solver) else solver
        self.check_solver = check_solver if _solver_available(check_solver) else None
        self.say = progress or (lambda msg: None)
        self.plants = {}
        self.lin = {}
        self.designs = 0

    def linearization(self, inflow):
        if inflow not in self.lin:
            plant = load_plant("rotor", {"inflow": inflow})
            self.plants[inflow] = plant
            self.lin[inflow] = plant.linearize()
        return self.lin[inflow]

    def problem(self, fs, steps=2, reading=READINGS[0]):
        return make_problem(self.linearization(reading.inflow), fs, steps,
                            reading_environment(reading, fs))

    def design(self, problem, beta0=None, solver=None, options=None):
        """One design; ``None`` when no stable design is found. Solver chatter on stderr
        (IPOPT's rejected unstable trial points) is swallowed: the result records the outcome."""
        self.designs += 1
        name = solver or self.solver
        opts = dict(options if options is not None else SOLVER_OPTIONS.get(name, {}))
        with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
            warnings.simplefilter("ignore")  # LemmaWarning: reported via the result's fields
            for b0 in ((beta0, None) if beta0 is not None else (None,)):
                try:
                    return design(problem, name, beta0=b0, **opts)
                except (NoStableStartError, UnstableDesignError, SolverError):
                    continue
        return None

    def design_fast(self, problem, beta0=None):
        """The sweep's design: ``fast_solver``; when it does not converge, the primary solver
        continues from its answer. Returns ``(result or None, solver used)``."""
        res = self.design(problem, beta0, solver=self.fast_solver)
        if res is not None and res.converged and res.stable:
            return res, self.fast_solver
        start = res.beta if (res is not None and res.stable) else beta0
        res2 = self.design(problem, start, solver=self.solver)
        if res2 is None:
            return (res, self.fast_solver) if res is not None and res.stable else (None, None)
        return res2, f"{self.fast_solver}+{self.solver}"


def _rel(a, b):
    return (np.asarray(a) - np.asarray(b)) / np.abs(np.asarray(b))


@dataclass(frozen=True)
class AB2Stability:
    """AB2 on the rotor: spectral radii at 35 and 30 Hz (all of Phi_bar, and its simulator
    block alone), its lowest stable rate (bisection, :data:`RATE_TOL`) and its J at 35 Hz (the
    equal-fidelity target)."""

    rho_35: float
    rho_30: float
    rho_sim_35: float
    rho_sim_30: float
    stable_35: bool
    stable_30: bool
    lowest_stable_rate: float
    J_35: float


@dataclass(frozen=True)
class RateSweep:
    """J against fs for Euler, AB2 and the optimized one-step (``1``) and two-step (``2``)
    formulas; ``None`` where a formula is unstable or no stable design was found."""

    fs: list
    euler: list
    ab2: list
    opt1: list
    opt2: list
    beta1: list
    beta2: list
    converged1: list
    converged2: list
    solver1: list
    solver2: list


@dataclass(frozen=True)
class ReproductionData:
    """Every number of the reproduction report (:func:`compute_reproduction`).

    ``ab2`` and ``sweep`` are read by the figures; the other sections are JSON documents
    (their keys are the ones of ``report.json``, see :mod:`optdisc.paper.report`).
    """

    solver: str
    check_solver: str | None
    paper_beta: Mapping
    designs: Mapping
    order_guess: str
    order_guess_is_best: bool
    ab2: AB2Stability
    lowest_stable_optimized: Mapping
    sweep: RateSweep
    equal_fidelity: Mapping
    decrease: Mapping
    readings: list
    closest_reading: str
    designs_run: int
    wall_s_study: float

    def design_beta(self, fs: str):
        """The optimized two-step beta at ``fs`` (``"30"`` or ``"25"``), ``None`` if none."""
        d = self.designs[fs]["design"]
        return None if d is None else np.asarray(d["beta"])

    def as_dict(self) -> dict:
        """The sections as the JSON document of ``report.json``."""
        return {f.name: (asdict(v) if f.name in ("ab2", "sweep") else v)
                for f in fields(self) for v in (getattr(self, f.name),)}


def compute_reproduction(*, solver: str = PAPER_SOLVER, check_solver: str = DEFAULT_SOLVER,
                         fs_grid=None, progress=None) -> ReproductionData:
    """Compute every number of the reproduction report (no files written).

    Parameters
    ----------
    solver : str
        Design solver for every optimized formula.
    check_solver : str
        Second solver for the 30 and 25 Hz designs (skipped if not installed).
    fs_grid : sequence of float, optional
        Frame rates of the J-vs-fs sweep (default 18, 20, ..., 60 Hz).
    progress : callable, optional
        Receives one-line progress messages.

    Returns
    -------
    ReproductionData
    """
    t_start = time.perf_counter()
    st = _RotorCases(solver, check_solver, progress)
    say = st.say
    fs_grid = np.arange(18.0, 60.001, 2.0) if fs_grid is None else np.asarray(fs_grid, float)
    ab2 = get_formula("ab2")
    out = {"solver": solver, "check_solver": st.check_solver,
           "paper_beta": {str(int(k)): list(v) for k, v in PAPER_BETA.items()}}

    # 1. designs at 30 and 25 Hz with the default reading, the orderings of the paper's vectors
    say("designs at 30 and 25 Hz (default reading)")
    designs = {}
    for fs in (30.0, 25.0):
        pr = st.problem(fs)
        res = st.design(pr)
        entry = {"design": res.as_dict() if res else None}
        if st.check_solver:
            chk = st.design(pr, solver=st.check_solver)
            entry["check"] = chk.as_dict() if chk else None
            if res and chk:
                entry["check_beta_max_rel_diff"] = float(np.max(np.abs(_rel(chk.beta, res.beta))))
                entry["check_J_rel_diff"] = float((chk.J - res.J) / res.J)
        table = ordering_table(pr, PAPER_BETA[fs])
        entry["orderings"] = table
        best = table[0]
        entry["best_order"] = best["order"]
        paper_ours = np.asarray(best["beta"])
        entry["paper_beta_in_our_order"] = paper_ours.tolist()
        entry["J_paper"] = best["J"]
        if res:
            entry["rel_diff"] = _rel(res.beta, paper_ours).tolist()
            entry["distance"] = float(np.linalg.norm(res.beta - paper_ours)
                                      / np.linalg.norm(paper_ours))
            entry["J_ours"] = res.J
            entry["J_paper_over_ours"] = best["J"] / res.J if best["J"] else None
        designs[str(int(fs))] = entry
    out["designs"] = designs
    guess = "[" + ", ".join(PAPER_ORDER_GUESS) + "]"
    out["order_guess"] = guess
    out["order_guess_is_best"] = all(designs[k]["best_order"] == guess for k in designs)

    # 2. AB2's lowest stable rate
    say("lowest stable rate of AB2 (bisection)")
    lin = st.linearization(READINGS[0].inflow)

    def ab2_stable(fs):
        pr = make_problem(lin, fs, 2)
        return is_stable(spectral_radius(pr.phibar(ab2.beta_vector(4))))

    rho, rho_sim = {}, {}
    for f in (35.0, 30.0):
        pr = make_problem(lin, f, 2)
        F = pr.phibar(ab2.beta_vector(4))
        rho[f], rho_sim[f] = spectral_radius(F), simulator_spectral_radius(pr, F)
    f_ab2 = bisect_rate(ab2_stable, 20.0, 40.0)
    out["ab2"] = {"rho_35": rho[35.0], "rho_30": rho[30.0], "rho_sim_35": rho_sim[35.0],
                  "rho_sim_30": rho_sim[30.0], "stable_35": is_stable(rho[35.0]),
                  "stable_30": is_stable(rho[30.0]), "lowest_stable_rate": f_ab2,
                  "J_35": cost(make_problem(lin, 35.0, 2), ab2.beta_vector(4))}

    # 3. lowest rate with a stable optimized design (min spectral radius < 1), per formula
    say("lowest rate with a stable optimized design (bisection on the min spectral radius)")
    lowest = {}
    starts = [np.full(4, 1.5)]
    if designs["25"]["design"]:
        starts.append(np.asarray(designs["25"]["design"]["beta"]))

    def opt_stable(fs):
        r, _ = min_spectral_radius(make_problem(lin, fs, 2), starts)
        return is_stable(r)

    lowest[2] = bisect_rate(opt_stable, LOWEST_RATE_SEARCHED, 40.0, tol=0.05)
    # one-step: x_hat block I + dt diag(beta) A; with beta = c for every state its eigenvalues
    # are 1 + c dt lam(A), inside the unit circle for c < min(-2 Re lam / (|lam|^2 dt)) as A
    # is Hurwitz, so a stable one-step design exists at every rate. Checked at the lowest
    # rate searched:
    lam = np.linalg.eigvals(lin.A)
    dt_lo = 1.0 / LOWEST_RATE_SEARCHED
    c = 0.5 * float(np.min(-2.0 * lam.real / (np.abs(lam) ** 2 * dt_lo)))
    rho1 = spectral_radius(make_problem(lin, LOWEST_RATE_SEARCHED, 1).phibar(np.full(4, c)))
    lowest[1] = None
    out["lowest_stable_optimized"] = {
        "two_step": lowest[2], "two_step_method": "bisection on the smallest spectral radius "
        "found by Nelder-Mead (an upper bound on the true lowest rate)",
        "one_step": None, "one_step_check": {"fs": LOWEST_RATE_SEARCHED, "beta": c,
                                             "spectral_radius": rho1},
        "one_step_note": "a one-step formula with a small enough common beta is stable at every "
        "rate (eigenvalues 1 + beta dt lam(A)); there is no lowest stable rate"}

    # 4. J against fs for Euler, AB2 and the optimized one- and two-step formulas
    say(f"J against fs on {fs_grid.size} rates")
    sweep = {"fs": fs_grid.tolist(), "euler": [], "ab2": [], "opt1": [], "opt2": [],
             "beta1": [], "beta2": [], "converged1": [], "converged2": [], "solver1": [],
             "solver2": []}
    warm = {1: None, 2: None}
    for fs in fs_grid:
        p1, p2 = make_problem(lin, fs, 1), make_problem(lin, fs, 2)
        for key, pr, b in (("euler", p1, np.ones(4)), ("ab2", p2, ab2.beta_vector(4))):
            J = cost(pr, b)
            sweep[key].append(J if math.isfinite(J) else None)
        for steps, pr in ((1, p1), (2, p2)):
            res, used = st.design_fast(pr, beta0=warm[steps])
            sweep[f"solver{steps}"].append(used)
            if res is None or not res.stable:
                sweep[f"opt{steps}"].append(None)
                sweep[f"beta{steps}"].append(None)
                sweep[f"converged{steps}"].append(False)
                warm[steps] = None
            else:
                sweep[f"opt{steps}"].append(res.J)
                sweep[f"beta{steps}"].append(res.beta.tolist())
                sweep[f"converged{steps}"].append(bool(res.converged))
                warm[steps] = res.beta
        j1, j2 = sweep["opt1"][-1], sweep["opt2"][-1]
        say(f"  fs = {fs:5.1f} Hz: J optimized one-step {j1 if j1 is None else f'{j1:.4g}'}, "
            f"two-step {j2 if j2 is None else f'{j2:.4g}'}")
    out["sweep"] = sweep

    # 5. equal fidelity: the rate at which each optimized formula's J equals AB2's at 35 Hz
    say("equal-fidelity rates (root of J_opt(fs) = J_AB2(35 Hz))")
    target = out["ab2"]["J_35"]
    equal = {}
    for steps in (2, 1):
        cache = {"warm": np.asarray(designs["30"]["design"]["beta"]) if steps == 2 else None}

        def g(fs, steps=steps, cache=cache):
            res, _ = st.design_fast(make_problem(lin, fs, steps), beta0=cache.get("warm"))
            if res is None or not res.stable:
                return math.inf
            cache["warm"] = res.beta
            return math.log(res.J) - math.log(target)

        lo_edge = max((lowest[steps] or 0.0) + 0.5, 15.0)
        try:
            g_lo, g_hi = g(lo_edge), g(35.0)
            if g_hi > 0:
                equal[steps] = {"rate": None, "note": "optimized J above AB2's J at 35 Hz "
                                "already at 35 Hz"}
            elif g_lo < 0:
                equal[steps] = {"rate": None, "note": f"J stays below target down to "
                                f"{lo_edge:g} Hz"}
            else:
                import scipy.optimize as sopt  # here, not at the top: 0.16 s of start-up
                f_eq = sopt.brentq(g, lo_edge, 35.0, xtol=RATE_TOL)
                equal[steps] = {"rate": float(f_eq), "note": ""}
        except (ValueError, OptdiscError) as exc:
            equal[steps] = {"rate": None, "note": str(exc)}
    out["equal_fidelity"] = {"target_J": target, "two_step": equal[2], "one_step": equal[1]}
    dec = {"paper_claim": 0.29, "paper_rates": 1.0 - 25.0 / 35.0}
    dec["by_stability_two_step"] = 1.0 - lowest[2] / f_ab2
    dec["by_stability_one_step"] = None
    for steps, key in ((2, "two_step"), (1, "one_step")):
        r = equal[steps]["rate"]
        dec[f"by_fidelity_{key}"] = None if r is None else 1.0 - r / 35.0
    out["decrease"] = dec

    # 6. the readings table
    say("readings 10-13 of the open modelling choices")
    rows = []
    for rd in READINGS:
        row = {"name": rd.name, "item": rd.item, "description": rd.description}
        for fs in (30.0, 25.0):
            pr = st.problem(fs, 2, rd)
            key = str(int(fs))
            res = (st.design_fast(pr, beta0=designs[str(int(fs))]["design"]["beta"])[0]
                   if rd.name != "default" else None)
            beta = (np.asarray(designs[key]["design"]["beta"]) if rd.name == "default"
                    else (res.beta if res else None))
            Jd = (designs[key]["design"]["J"] if rd.name == "default"
                  else (res.J if res else None))
            guess_perm = [PAPER_ORDER_GUESS.index(s) for s in pr.state_names]
            paper_guess = np.asarray(PAPER_BETA[fs])[guess_perm]
            Jp = cost(pr, paper_guess)
            table = ordering_table(pr, PAPER_BETA[fs])
            row[key] = {
                "beta": None if beta is None else beta.tolist(),
                "J": Jd,
                "J_paper": Jp if math.isfinite(Jp) else None,
                "best_order": table[0]["order"],
                "J_paper_best_order": table[0]["J"],
                "distance": None if beta is None else float(
                    np.linalg.norm(beta - paper_guess) / np.linalg.norm(paper_guess)),
                "distance_best_order": None if beta is None else float(
                    np.linalg.norm(beta - np.asarray(table[0]["beta"]))
                    / np.linalg.norm(paper_guess)),
            }
        rows.append(row)
    out["readings"] = rows
    best = min(rows, key=lambda r: (r["30"]["distance"] or np.inf) + (r["25"]["distance"]
                                                                        or np.inf))
    out["closest_reading"] = best["name"]
    out["designs_run"] = st.designs
    out["wall_s_study"] = time.perf_counter() - t_start
    out["ab2"] = AB2Stability(**out["ab2"])
    out["sweep"] = RateSweep(**out["sweep"])
    return ReproductionData(**out)


@dataclass(frozen=True)
class Reproduction:
    """The outcome of :func:`reproduce`: the numbers, the time histories, the figures (file
    names in ``out_dir``) and the software versions."""

    data: ReproductionData
    simulations: Mapping
    figures: Mapping[str, str]
    figure_axes_deg: list
    software: Mapping
    wall_s: float
    out_dir: Path

    def as_dict(self) -> dict:
        """The document written as ``report.json``."""
        return {**self.data.as_dict(), "simulations": self.simulations,
                "figures": dict(self.figures), "figure_axes_deg": self.figure_axes_deg,
                "software": self.software, "wall_s": self.wall_s}

    def summary(self) -> dict:
        """The headline sections (what ``optdisc reproduce --json`` prints): the report
        without the ordering tables, the time histories and the software."""
        doc = self.as_dict()
        keys = ("designs", "ab2", "lowest_stable_optimized", "equal_fidelity", "decrease",
                "readings", "closest_reading", "wall_s", "figures")
        out = {k: doc[k] for k in keys}
        out["designs"] = {fs: {k: v for k, v in d.items() if k != "orderings"}
                          for fs, d in out["designs"].items()}
        return out


#: The Figs. 2-5 runs: name, frame rate, formula ("ab2" or the optimized design's rate).
FIGURE_RUNS = (
    ("fig2_ab2_35hz", 35.0, "ab2", "Fig. 2: AB2 at 35 Hz"),
    ("fig3_ab2_30hz", 30.0, "ab2", "Fig. 3: AB2 at 30 Hz"),
    ("fig4_optimized_30hz", 30.0, "opt30", "Fig. 4: optimized two-step formula at 30 Hz"),
    ("fig5_optimized_25hz", 25.0, "opt25", "Fig. 5: optimized two-step formula at 25 Hz"),
)
#: The input of Figs. 2-5: a 3-degree step in theta at 0.05 s.
FIGURE_INPUT = "step:3deg@0.05"
#: Horizon of Figs. 2-5 (the paper's time axes end at 1 s) and of the long AB2 30 Hz run.
FIGURE_T_END = 1.0
LONG_T_END = 10.0


def reproduce(out_dir="out/reproduce", *, solver: str = PAPER_SOLVER,
              check_solver: str = DEFAULT_SOLVER, progress=None,
              beyond: bool = False) -> Reproduction:
    """Run the whole reproduction and write figures, ``report.md`` and ``report.json``.

    Parameters
    ----------
    out_dir : str or Path
        Output folder (created; must be writable).
    solver, check_solver : str
        See :func:`compute_reproduction`.
    progress : callable, optional
        Receives one-line progress messages.
    beyond : bool
        Also sweep the open s-step families (:func:`optdisc.paper.beyond.compute_beyond`, several
        minutes) for the report's section "Beyond the paper" and its figures.

    Returns
    -------
    Reproduction
        The report's data (also in ``report.json``).
    """
    from ..analysis.plotting import (
        check_writable,
        plot_beta_vs_rate,
        plot_cost_vs_rate,
        plot_time_history,
    )
    from ..analysis.simulate import simulate
    from .report import write_report

    t_start = time.perf_counter()
    _check_solver_name(solver, "solver")
    _check_solver_name(check_solver, "check_solver")
    out = Path(out_dir)
    check_writable(out / "report.json")
    say = progress or (lambda msg: None)
    data = compute_reproduction(solver=solver, check_solver=check_solver, progress=progress)
    plant = load_plant("rotor")
    names = plant.state_names
    ab2 = get_formula("ab2")
    betas = {"ab2": ab2.beta_vector(plant.n)}
    for key, fs in (("opt30", "30"), ("opt25", "25")):
        betas[key] = data.design_beta(fs)
    say("time histories (nonlinear plant, 3-degree step in theta at 0.05 s)")
    sims, results = {}, {}
    for name, fs, which, title in FIGURE_RUNS:
        if betas[which] is None:
            continue
        r = simulate(plant, fs, betas[which], 2, None, FIGURE_INPUT, FIGURE_T_END)
        results[name] = r
        lin_rho = spectral_radius(make_problem(plant.linearize(), fs, 2).phibar(betas[which]))
        sims[name] = {**r.as_dict(), "title": title, "linear_spectral_radius": lin_rho}
    long = simulate(plant, 30.0, betas["ab2"], 2, None, FIGURE_INPUT, LONG_T_END)
    sims["ab2_30hz_long"] = {**long.as_dict(), "title": "AB2 at 30 Hz, 10 s",
                             "linear_spectral_radius": data.ab2.rho_30}
    # common axes: the accurate trajectories and the stable runs, 10% margin
    deg = 180.0 / math.pi
    stable_runs = [r for k, r in results.items() if is_stable(sims[k]["linear_spectral_radius"])]
    ylims = []
    for i in range(plant.p):
        vals = np.concatenate([np.r_[r.y[:, i], r.y_hat[:, i]] for r in stable_runs]
                              + [r.y[:, i] for r in results.values()]) * deg
        vals = vals[np.isfinite(vals)]
        lo, hi = float(vals.min()), float(vals.max())
        pad = 0.1 * (hi - lo)
        ylims.append((lo - pad, hi + pad))
    figures = {}
    say("figures")
    for name, r in results.items():
        rho_lin = sims[name]["linear_spectral_radius"]
        note = None
        if not is_stable(rho_lin):
            note = (f"UNSTABLE: spectral radius of the linearized discretization "
                    f"{rho_lin:.4f} > 1\n(error grows by x{rho_lin ** r.fs:.2f} per second; "
                    f"the nonlinear run diverges at t = {long.diverged_at:.3g} s)"
                    if long.diverged else
                    f"UNSTABLE: spectral radius {rho_lin:.4f} > 1")
        figures[name] = str(plot_time_history(r, out / f"{name}.png", units=plant.units,
                                              title=sims[name]["title"], ylims=ylims,
                                              note=note).name)
    figures["ab2_30hz_long"] = str(plot_time_history(
        long, out / "fig3b_ab2_30hz_10s.png", units=plant.units,
        title="AB2 at 30 Hz over 10 s (own axes)").name)
    sw = data.sweep
    out_units = [plant.units.get(n, "") for n in plant.output_names]
    marks = [(data.ab2.lowest_stable_rate, "AB2 stability limit"), (35.0, "35 Hz")]
    figures["J_vs_fs"] = str(plot_cost_vs_rate(
        sw.fs, {"Euler (one-step, beta = 1)": sw.euler, "AB2 (two-step, beta = 1.5)":
                sw.ab2, "optimized one-step": sw.opt1, "optimized two-step":
                sw.opt2}, out / "J_vs_fs.png", marks=marks, output_units=out_units,
        title="rotor: fidelity J against frame rate (default reading)").name)
    paper_ours = {float(k): data.designs[k]["paper_beta_in_our_order"] for k in ("30", "25")}
    figures["beta_vs_fs"] = str(plot_beta_vs_rate(
        sw.fs, sw.beta2, names, out / "beta_vs_fs.png", paper=paper_ours,
        title="rotor: optimized two-step coefficients against frame rate").name)
    figures["beta1_vs_fs"] = str(plot_beta_vs_rate(
        sw.fs, sw.beta1, names, out / "beta1_vs_fs.png", label="one-step",
        reference=(1.0, "Euler"),
        title="rotor: optimized one-step coefficients against frame rate").name)
    extra = {}
    if beyond:
        extra = _beyond(out, plant, figures, ylims, say)
    result = Reproduction(data, sims, figures, ylims, software_versions(),
                          time.perf_counter() - t_start, out)
    write_report({**result.as_dict(), **extra}, out)
    result = replace(result, wall_s=time.perf_counter() - t_start)
    say(f"wrote {out / 'report.md'} ({result.wall_s:.1f} s)")
    return result


def _beyond(out, plant, figures, ylims, say) -> dict:
    """The open s-step sweep, its two J-vs-fs figures and the time histories of the best
    designed families at 35 Hz beside AB2's (Fig. 2)."""
    from ..analysis.plotting import plot_cost_vs_rate, plot_time_history
    from ..analysis.simulate import simulate
    from ..families.registry import get_family
    from .beyond import compute_beyond

    b = compute_beyond(progress=say)
    marks = [(35.0, "35 Hz")]
    # the diagonal families with AB2 and the exact discretization; the full ones with the
    # one-step family, AB1-AB4 and the exact one
    keep = {"diagonal": ("AB2", "exact ZOH (linear)"),
            "full": ("one-step", "AB1", "AB2", "AB3", "AB4", "exact ZOH (linear)")}
    for kind, fname in (("diagonal", "beyond_J_vs_fs_diagonal"), ("full", "beyond_J_vs_fs_full")):
        series = {**{c.label: c.J for c in b.curves if c.kind == kind},
                  **{c.label: c.J for c in b.curves if c.label in keep[kind]}}
        designed = {c.label for c in b.curves if c.kind in ("diagonal", "full")}
        figures[fname] = str(plot_cost_vs_rate(
            b.fs, series, out / f"{fname}.png", marks=marks, no_design=designed,
            output_units=[plant.units.get(n, "") for n in plant.output_names],
            title=f"rotor: open s-step families ({kind} B_j), AB1-AB4, exact ZOH").name)
    sims = {}
    i35 = b.fs.index(35.0) if 35.0 in b.fs else None
    if i35 is not None:
        designed = [c for c in b.curves if c.kind in ("diagonal", "full") and c.J[i35]]
        for kind in ("diagonal", "full"):
            cand = [c for c in designed if c.kind == kind]
            if not cand:
                continue
            c = min(cand, key=lambda c: c.J[i35])
            fam = get_family(c.label)
            beta = fam.parameters_from_coefficients(np.asarray(c.coefficients[i35]), plant.n)
            r = simulate(plant, 35.0, beta, fam, None, FIGURE_INPUT, FIGURE_T_END)
            name = f"beyond_{kind}_best_35hz"
            figures[name] = str(plot_time_history(
                r, out / f"{name}.png", units=plant.units, ylims=ylims,
                title=f"best {kind} family at 35 Hz: {c.label} (J {c.J[i35]:.3g})").name)
            sims[name] = {"family": c.label, "J": c.J[i35],
                          "error_integral": r.error_integral, "diverged": r.diverged}
    return {"beyond": {**b.as_dict(), "simulations": sims}}
