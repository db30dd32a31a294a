"""The solver registry: each design solver's solve function, typed options, capabilities and
cost, and the one check of an options mapping against a solver's options class.

Everything that lists solvers or their options reads them from here: :func:`optdisc.design.
design`, ``optdisc design --solver`` (choices and help), ``optdisc compare``, the study schema
(:mod:`optdisc.study.spec`), the runner's submission order, the Lemma warnings and the envelope
designs. A new solver is one module (its ``solve`` and options dataclass) and one entry of
:data:`SOLVERS`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

from ..errors import ConfigError, SolverOptionError
from . import ipopt_full, ipopt_reduced, newton, paper_algorithm
from .options import OptionSpec, option_specs, suggest

__all__ = [
    "SolverSpec",
    "SOLVERS",
    "DEFAULT_SOLVER",
    "PAPER_SOLVER",
    "get_solver",
    "parse_options",
    "check_option",
    "solvers_with",
    "solvers_with_option",
    "envelope_solvers",
    "LEMMA_SOLVERS",
    "COST_RANK",
]


@dataclasses.dataclass(frozen=True)
class SolverSpec:
    """One registered design solver.

    Attributes
    ----------
    name : str
        Its name (``design(problem, name)``, ``--solver NAME``, ``design.solvers``).
    summary : str
        One line: what the solver does (the CLI's ``--solver`` help).
    solve : callable
        ``solve(problem, beta0, options) -> DesignResult``, ``options`` an instance of
        :attr:`options` checked by :func:`parse_options`; ``problem`` a
        :class:`~optdisc.problem.augmented.DesignProblem` or, for a solver with the ``"sum"``
        envelope
        capability, any :class:`~optdisc.design.objective.Objective` (then it returns the
        objective's result, :meth:`~optdisc.design.objective.SumObjective.finish`).
    options : type
        Its frozen options dataclass (fields made by :func:`optdisc.design.options.option`).
    envelope : tuple of str
        The envelope objectives (:data:`optdisc.envelope.OBJECTIVES`) it minimizes.
    envelope_note : str
        Why it lacks the others (in the refusal's message; empty: no reason to give).
    lemma_checks : bool
        Its search direction is built on the Eq. (65) matrix, so a failing Lemma condition is
        warned of (:class:`~optdisc.design.checks.LemmaWarning`).
    cost_rank : int
        Typical cost of a design: the lower, the more expensive (a study submits its tasks in
        this order, the most expensive first).
    sparse_progress : bool
        It takes thousands of iterations: progress printers show iterations 0-9 and every
        100th only.
    """

    name: str
    summary: str
    solve: Callable
    options: type
    envelope: tuple[str, ...] = ()
    envelope_note: str = ""
    lemma_checks: bool = False
    cost_rank: int = 0
    sparse_progress: bool = False

    @property
    def option_specs(self) -> tuple[OptionSpec, ...]:
        """Every option: name, type, default, doc, kind of value, CLI flag."""
        return option_specs(self.options)

    @property
    def option_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.option_specs)

    def has_option(self, name: str) -> bool:
        return name in self.option_names

    @property
    def bounds(self) -> bool:
        """It takes a box on the coefficients (the ``bounds`` option)."""
        return self.has_option("bounds")

    @property
    def margin(self) -> bool:
        """It keeps the design margin (the ``margin`` option)."""
        return self.has_option("margin")


#: The registered solvers, by name (in the order the CLI and the docs list them).
SOLVERS: dict[str, SolverSpec] = {
    spec.name: spec for spec in (
        SolverSpec(
            "paper", "the paper's Section III algorithm", paper_algorithm.solve,
            paper_algorithm.PaperOptions, envelope=("sum",),
            envelope_note="the paper's algorithm minimizes a smooth sum (its Eq. 65 matrix has "
            "no counterpart for a max; the max is an epigraph NLP)",
            lemma_checks=True, cost_rank=0, sparse_progress=True),
        SolverSpec(
            "ipopt", "IPOPT on the full-space NLP (beta, P and a stability certificate)",
            ipopt_full.solve, ipopt_full.IpoptFullOptions,
            envelope_note="the full-space solver carries P and a stability certificate of "
            "one problem as NLP variables and converges through trust-box solves started "
            "feasible at that problem; a sum over points would multiply those unknowns and "
            "needs a globalization of its own", cost_rank=1),
        SolverSpec(
            "ipopt-reduced", "IPOPT on beta only, Lyapunov solves inside",
            ipopt_reduced.solve, ipopt_reduced.IpoptReducedOptions, envelope=("sum", "max"),
            cost_rank=2),
        SolverSpec(
            "newton", "exact-Hessian Newton steps on beta, handing the design to "
            "ipopt-reduced where they cannot go (the fast alternative)",
            newton.solve, newton.NewtonOptions, envelope=("sum",),
            envelope_note="Newton's method minimizes a smooth sum (the max is an epigraph NLP)",
            cost_rank=3),
    )
}

#: The solver of :func:`~optdisc.design.design`, ``optdisc design``, studies, envelope designs,
#: schedules, ``optdisc codegen --schedule`` and the start search when none is named: IPOPT in
#: the reduced space (``newton`` is the fast alternative on the same problems).
DEFAULT_SOLVER = "ipopt-reduced"

#: The paper's own algorithm: the solver the reproduction of its example runs (``optdisc
#: reproduce``), checked there by :data:`DEFAULT_SOLVER`.
PAPER_SOLVER = "paper"

#: Solvers whose Lemma conditions are warned of (:attr:`SolverSpec.lemma_checks`).
LEMMA_SOLVERS = tuple(name for name, spec in SOLVERS.items() if spec.lemma_checks)

#: Submission rank of a study task by solver (:attr:`SolverSpec.cost_rank`).
COST_RANK = {name: spec.cost_rank for name, spec in SOLVERS.items()}


def get_solver(name: str) -> SolverSpec:
    """The registry entry of solver ``name``.

    Raises
    ------
    ConfigError
        ``name`` is not registered (the message lists the known solvers).
    """
    if not isinstance(name, str) or name not in SOLVERS:
        raise ConfigError(f"unknown solver {name!r}{suggest(name, SOLVERS)}; known solvers: "
                          f"{', '.join(SOLVERS)}")
    return SOLVERS[name]


def solvers_with(capability: str) -> tuple[str, ...]:
    """The solvers whose :class:`SolverSpec` attribute ``capability`` (``"bounds"``,
    ``"margin"``, ``"lemma_checks"``, ``"sparse_progress"``) is true."""
    return tuple(name for name, spec in SOLVERS.items() if getattr(spec, capability))


def solvers_with_option(name: str) -> tuple[str, ...]:
    """The solvers whose options class has option ``name``."""
    return tuple(s for s, spec in SOLVERS.items() if spec.has_option(name))


def envelope_solvers(objective: str) -> tuple[str, ...]:
    """The solvers that minimize envelope ``objective`` (:attr:`SolverSpec.envelope`)."""
    return tuple(name for name, spec in SOLVERS.items() if objective in spec.envelope)


def parse_options(solver: str, options: Mapping, *, prefix: str = "", where: str = ""):
    """``options`` checked against the options class of ``solver``: an instance of it.

    Parameters
    ----------
    solver : str
        A registered solver.
    options : mapping
        Option name -> value; an option left out, or given as ``None`` (unless ``None`` is one
        of its values, e.g. ``trust_radius``), takes its default.
    prefix : str
        Put before an option's name in messages (a study: ``"s.toml: design.options.paper."``).
    where : str
        Put before the unknown-option message (a study: ``"s.toml: [design.options.paper]: "``).

    Raises
    ------
    SolverOptionError
        An unknown option (named, with the valid ones listed), or a value of the wrong type
        or out of range (the option and the value named).
    ConfigError
        ``solver`` is not registered.
    """
    spec = get_solver(solver)
    if not isinstance(options, Mapping):
        raise SolverOptionError(f"{where}the options of solver {solver!r} must be a mapping of "
                                f"option names to values, got {type(options).__name__}")
    specs = {o.name: o for o in spec.option_specs}
    unknown = [str(k) for k in options if k not in specs]
    if unknown:
        hint = " (IPOPT's own options go in the ipopt option)" if "ipopt" in specs else ""
        names = ", ".join(repr(k) + suggest(k, specs) for k in unknown)
        raise SolverOptionError(
            f"{where}unknown option{'s' if len(unknown) > 1 else ''} {names} for solver "
            f"{solver!r}; valid options: {', '.join(specs)}{hint}")
    return spec.options(**{name: specs[name].check(value, f"{prefix}{name}")
                           for name, value in options.items()})


def check_option(solver: str, name: str, value, key: str | None = None):
    """One option's ``value`` checked by the options class of ``solver`` (``key``: the name in
    the message, e.g. the CLI flag ``--max-iter``), as :func:`parse_options` checks it.

    Raises
    ------
    SolverOptionError
        ``solver`` has no option ``name``, or the value is refused.
    """
    spec = {o.name: o for o in get_solver(solver).option_specs}
    if name not in spec:
        parse_options(solver, {name: value})  # the unknown-option refusal
    return spec[name].check(value, name if key is None else key)
