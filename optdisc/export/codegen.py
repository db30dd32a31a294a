"""C99 code for one real-time frame of a designed formula on the nonlinear plant.

:func:`generate_c` writes two files, ``PREFIX_frame.c`` and ``PREFIX_frame.h`` (``PREFIX`` is
the model name, made a C identifier, so several plants link into one program), rendered from
the templates ``frame.c.in`` and ``frame.h.in`` (:mod:`optdisc.export.render`):

* the right-hand side ``f(x, u)``, the outputs ``h(x, u)`` and the formula's update by
  CasADi's code generator (``casadi.CodeGenerator`` with ``casadi_real = double``; every
  symbol prefixed), pasted into the source so it needs nothing but ``<math.h>``. The update
  ``PREFIX_update(x, xdot, xdot_prev, beta, dt) -> x_next`` is the family's own frame
  function (:meth:`optdisc.families.base.FormulaFamily.frame_function`), the one
  :func:`optdisc.analysis.simulate.simulate` steps: the C and the simulation run one definition;
* the designed ``beta``, the frame rate and the trim point as constants;
* ``PREFIX_frame_init`` (``x = x0``, ``xdot_prev = f(x0, u0)``) and ``PREFIX_frame_step``.

:func:`generate_scheduled_c` renders the same templates with a schedule section
(``frame_schedule.c.in``, ``frame_schedule.h.in``): the coefficient table and its
interpolation feed the same frame.

All work memory is in the caller's ``PREFIX_frame_state`` struct, sized at generation time
from CasADi's work-size functions (``sz_arg``, ``sz_res``, ``sz_iw``, ``sz_w``): the frame
function allocates nothing and one struct per simulated plant instance makes it reentrant.
"""

from __future__ import annotations

import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import ConfigError, UnstableDesignError
from ..families.registry import get_family
from ..numerics.lyapunov import format_radius
from ..outputs import check_output_dir
from .render import render

__all__ = ["GeneratedCode", "c_identifier", "generate_c", "generate_scheduled_c",
           "check_design_stable"]


@dataclass(frozen=True)
class GeneratedCode:
    """The files written by :func:`generate_c` and what they implement."""

    source: Path
    header: Path
    prefix: str
    fs: float
    steps: int
    beta: tuple[float, ...]
    spectral_radius: float | None
    formula: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    x0: tuple[float, ...]
    u0: tuple[float, ...]
    family: str = ""
    order: int = 0
    structure: str = "diagonal"
    coefficients: tuple = ()

    def as_dict(self) -> dict:
        return {
            "source": str(self.source), "header": str(self.header), "prefix": self.prefix,
            "fs": self.fs, "family": self.family, "steps": self.steps, "order": self.order,
            "structure": self.structure, "coefficients": [list(c) for c in self.coefficients],
            "beta": list(self.beta),
            "spectral_radius": self.spectral_radius, "formula": self.formula,
            "state_names": list(self.state_names), "input_names": list(self.input_names),
            "output_names": list(self.output_names), "x0": list(self.x0), "u0": list(self.u0),
        }


def c_identifier(name: str) -> str:
    """A lower-case C identifier from a model name (``"two-mass"`` -> ``"two_mass"``)."""
    ident = re.sub(r"[^0-9a-zA-Z_]", "_", str(name)).strip("_").lower() or "plant"
    return "m_" + ident if ident[0].isdigit() else ident


def check_design_stable(plant, fs: float, steps: int, beta) -> float:
    """Spectral radius of the linearized design at the model's default environment.

    Raises
    ------
    UnstableDesignError
        When the design is not stable (the message names the spectral radius).
    """
    from ..fidelity import evaluate
    from ..problem.augmented import make_problem

    problem = make_problem(plant, fs, steps)
    fid = evaluate(problem, beta)
    if not fid.stable:
        raise UnstableDesignError(
            f"refusing to generate code: the {problem.steps}-step formula with beta = "
            f"{[float(b) for b in beta]} at fs = {fs:g} Hz is unstable on the linearized "
            f"{plant.name!r} model (spectral radius {format_radius(fid.spectral_radius)}; "
            "stable needs < 1)"
        )
    return fid.spectral_radius


def _c_double(v: float) -> str:
    return repr(float(v)) if np.isfinite(v) else "NAN"


def _c_array(values) -> str:
    return "{" + ", ".join(_c_double(v) for v in values) + "}"


def _comment_safe(text: str) -> str:
    return str(text).replace("*/", "* /")


def _check_plant(plant) -> None:
    from ..model.plant import Plant

    if not isinstance(plant, Plant):
        raise ConfigError(f"plant must be an optdisc Plant (e.g. optdisc.load_plant('rotor')), "
                          f"got {type(plant).__name__}")


def _update_function(fam, n: int, name: str) -> ca.Function:
    """The family's frame function as an SX ``Function`` named ``name`` (the C symbol)."""
    frame = fam.frame_function(n)
    args = [ca.SX.sym(frame.name_in(i), frame.sparsity_in(i)) for i in range(frame.n_in())]
    return ca.Function(name, args, frame.call(args), frame.name_in(), frame.name_out())


@dataclass(frozen=True)
class _ScheduleSection:
    """The values of the schedule templates (``frame_schedule.c.in``, ``.h.in``)."""

    variable: str
    knots: np.ndarray
    table: np.ndarray
    sigma0: float


def _write_frame(plant, fs, fam, b, out_dir, *, formula, prefix, operating_point,
                 check_stable, units, schedule: _ScheduleSection | None) -> GeneratedCode:
    """Render and write ``PREFIX_frame.c`` and ``.h`` (see :func:`generate_c`)."""
    rho = check_design_stable(plant, fs, fam, b) if check_stable else None
    op = operating_point if operating_point is not None else plant.trim()
    pre = c_identifier(prefix if prefix is not None else plant.name)
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", pre):
        raise ConfigError(f"prefix {prefix!r} is not a C identifier")
    units = dict(units or getattr(plant, "units", None) or {})
    n = plant.n
    x, u, f, h = plant.symbols
    rhs = ca.Function(f"{pre}_rhs", [x, u], [f], ["x", "u"], ["xdot"])
    out = ca.Function(f"{pre}_output", [x, u], [h], ["x", "u"], ["y"])
    if isinstance(x, ca.MX):  # SX code is flat straight-line C; expand MX graphs to it
        rhs, out = rhs.expand(), out.expand()
    update = _update_function(fam, n, f"{pre}_update")
    cg = ca.CodeGenerator(f"{pre}_casadi.c", {"with_header": True, "casadi_real": "double",
                                               "prefix": f"{pre}_casadi_"})
    for fun in (rhs, out, update):
        cg.add(fun)
    sz = {k: max(getattr(fun, f"sz_{k}")() for fun in (rhs, out, update))
          for k in ("arg", "res", "iw", "w")}
    sz = {k: max(v, 1) for k, v in sz.items()}
    dt = 1.0 / fs
    P = pre.upper()
    lags = fam.derivative_memory
    nbeta = max(b.size, 1)  # C has no empty array: a family without coefficients has a 0

    def sig_table(names, kind):
        return "\n".join(
            f" *   {kind}[{i}] {nm}" + (f" [{units[nm]}]" if nm in units else "")
            for i, nm in enumerate(names))

    common = {"pre": pre, "P": P, "family": fam.name, "fs_text": f"{fs:g}"}
    sched_h = sched_c = sched_part = ""
    if schedule is not None:
        if schedule.table.shape[1] != nbeta:
            raise ConfigError(f"the schedule has {schedule.table.shape[1]} coefficients per "
                              f"knot; the {fam.name} family takes {nbeta}")
        var = _comment_safe(schedule.variable)
        sched_h = render("frame_schedule.h.in", pre=pre, P=P, variable=var,
                         knots=int(schedule.knots.size), sigma0=f"{schedule.sigma0:g}")
        sched_c = render("frame_schedule.c.in", pre=pre, P=P, variable=var,
                         knots=_c_array(schedule.knots), table=_c_array(schedule.table.ravel()))
        sched_part = f"\n * Part 3: the coefficient schedule in {var}."
    header = render(
        "frame.h.in", **common,
        model=repr(_comment_safe(plant.name)),
        model_doc="\n *   ".join(textwrap.wrap(_comment_safe(plant.description or plant.name),
                                              88)),
        formula=_comment_safe(formula or fam.name), dt=_c_double(dt),
        update_text=_comment_safe(fam.update_text),
        beta_doc="\n".join(f" *   beta[{nm}] = {_c_double(v)}"
                           for nm, v in zip(fam.parameter_names(plant.state_names), b)),
        radius="not checked" if rho is None else f"{rho:.9f}",
        state_table=sig_table(plant.state_names, "x"),
        input_table=sig_table(plant.input_names, "u"),
        output_table=sig_table(plant.output_names, "y"),
        nx=n, nu=plant.m, ny=plant.p, steps=int(fam.steps), memory=int(lags),
        memory_doc=("derivative of the previous frame, xdot_{k-1}" if lags == 1 else
                    f"derivatives of the {lags} previous frames, xdot_{{k-1}} first"),
        nbeta=int(nbeta),
        nbeta_doc="none: the family has no free coefficient" if not b.size else
        "the order of beta above",
        fs=_c_double(fs),
        sz_arg=sz["arg"], sz_res=sz["res"], sz_iw=sz["iw"], sz_w=sz["w"],
        schedule=sched_h)
    source = render(
        "frame.c.in", **common, casadi_version=ca.__version__, casadi_code=cg.dump(),
        schedule_part=sched_part,
        beta=_c_array(b if b.size else np.zeros(1)), x0=_c_array(op.x0),
        u0=_c_array(op.u0), xdot0=_c_array(plant.rhs(op.x0, op.u0)), schedule=sched_c)
    out_path = Path(out_dir)
    out_path.mkdir(parents=True, exist_ok=True)
    src, hdr = out_path / f"{pre}_frame.c", out_path / f"{pre}_frame.h"
    src.write_text(source, encoding="utf-8")
    hdr.write_text(header, encoding="utf-8")
    return GeneratedCode(
        src, hdr, pre, fs, int(fam.steps), tuple(float(v) for v in b), rho,
        formula or fam.name,
        tuple(plant.state_names), tuple(plant.input_names), tuple(plant.output_names),
        tuple(float(v) for v in op.x0), tuple(float(v) for v in op.u0), fam.name,
        int(fam.order), str(fam.structure),
        tuple(np.asarray(fam.coefficients(b, plant.n), dtype=float).tolist()),
    )


def generate_c(
    plant,
    fs: float,
    beta,
    steps: int,
    out_dir,
    *,
    formula: str = "",
    prefix: str | None = None,
    operating_point=None,
    check_stable: bool = True,
    units: dict | None = None,
) -> GeneratedCode:
    """Write ``PREFIX_frame.c`` and ``PREFIX_frame.h`` for one frame of the formula.

    Parameters
    ----------
    plant : Plant
        The nonlinear plant.
    fs : float
        Frame rate in Hz (``dt = 1/fs`` is a constant of the code).
    beta : array_like
        Coefficients, one per state (state order of the plant).
    steps : int, str or FormulaFamily
        The formula family (see :func:`optdisc.families.registry.get_family`).
    out_dir : path
        Created if needed.
    formula : str
        Description for the header comment (e.g. ``"ab2"`` or a design id).
    prefix : str, optional
        Symbol prefix (default: the model name as a C identifier).
    operating_point : OperatingPoint, optional
        Trim point of the init function (default ``plant.trim()``).
    check_stable : bool
        Refuse an unstable design (:func:`check_design_stable`).
    units : dict, optional
        Units by signal name for the header documentation.

    Raises
    ------
    UnstableDesignError
        The linearized design is unstable (spectral radius named).
    """
    from ..problem.augmented import check_fs

    _check_plant(plant)
    check_output_dir(out_dir, "out_dir")
    fs = check_fs(fs)
    fam = get_family(steps)
    b = fam.check_parameters(beta, plant.state_names)
    return _write_frame(plant, fs, fam, b, out_dir, formula=formula, prefix=prefix,
                        operating_point=operating_point, check_stable=check_stable,
                        units=units, schedule=None)


def generate_scheduled_c(
    plant,
    schedule,
    out_dir,
    *,
    prefix: str | None = None,
    operating_point=None,
    check_stable: bool = True,
    units: dict | None = None,
) -> GeneratedCode:
    """Write the frame of :func:`generate_c` with scheduled coefficients.

    The scheduling variable ``sigma`` (e.g. the weight W) is an input of the frame:
    ``PREFIX_frame_step_scheduled(s, sigma, u, y)`` interpolates the coefficient table of
    ``schedule`` linearly in ``sigma`` (``PREFIX_frame_schedule_beta``; held at the end knots
    outside them, as :meth:`optdisc.envelope.Schedule.beta_at`) and advances the frame with
    them. ``PREFIX_frame_step`` keeps its meaning with the coefficients at the plant's own
    value of the variable. The right-hand side is that of ``plant`` (its parameters fixed at
    generation): the variable selects the coefficients, not the dynamics.

    Parameters
    ----------
    plant : Plant
    schedule : optdisc.envelope.Schedule
    out_dir : path
    prefix, operating_point, units
        As for :func:`generate_c`.
    check_stable : bool
        Refuse a schedule whose interpolated coefficients are unstable at a checked midpoint.

    Raises
    ------
    UnstableDesignError
        A midpoint of the schedule is unstable (named).
    """
    from ..problem.augmented import check_fs

    _check_plant(plant)
    check_output_dir(out_dir, "out_dir")
    knots = np.asarray(schedule.knots, dtype=float)
    table = np.asarray(schedule.betas, dtype=float)
    if check_stable:
        bad = [c for c in schedule.midpoints if not c.stable]
        if bad:
            raise UnstableDesignError(
                f"refusing to generate code: the interpolated schedule is unstable at "
                f"{schedule.variable} = {bad[0].value:g} (spectral radius "
                f"{bad[0].spectral_radius:.6f}); add a knot there")
    own = plant.parameters.get(schedule.variable)
    sigma0 = float(own.value) if own is not None and own.choices is None else float(knots[0])
    fam = get_family(getattr(schedule, "family", "") or schedule.steps)
    b = fam.check_parameters(schedule.beta_at(sigma0), plant.state_names)
    section = _ScheduleSection(str(schedule.variable), knots, table.reshape(knots.size, -1),
                               sigma0)
    return _write_frame(plant, check_fs(schedule.fs), fam, b, out_dir,
                        formula=f"schedule in {schedule.variable} ({knots.size} knots)",
                        prefix=prefix, operating_point=operating_point, check_stable=False,
                        units=units, schedule=section)
