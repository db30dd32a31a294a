"""C99 code for one real-time frame of a designed formula on the nonlinear plant.

:func:`generate_c` writes two files, ``PREFIX_frame.c`` and ``PREFIX_frame.h`` (``PREFIX`` is
the model name, made a C identifier, so several plants link into one program):

* the right-hand side ``f(x, u)`` and the outputs ``h(x, u)`` by CasADi's code generator
  (``casadi.CodeGenerator`` with ``casadi_real = double``; every symbol prefixed), pasted into
  the source so it needs nothing but ``<math.h>``;
* the frame update of the formula family (:meth:`optdisc.family.FormulaFamily.c_update`:
  ``x_{k+1} = x_k + dt (beta .* xdot_k + (1 - beta) .* xdot_{k-1})`` for the two-step
  family, ``x_{k+1} = x_k + dt beta .* xdot_k`` for the one-step family) with the designed
  ``beta``, the frame rate and the trim point as constants;
* ``PREFIX_frame_init`` (``x = x0``, ``xdot_prev = f(x0, u0)``) and ``PREFIX_frame_step``.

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

from .errors import ConfigError, UnstableDesignError
from .formulas import get_family
from .lyapunov import format_radius
from .outputs import check_output_dir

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
    from .fidelity import evaluate
    from .problem import make_problem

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
    from .plant import Plant

    if not isinstance(plant, Plant):
        raise ConfigError(f"plant must be an optdisc Plant (e.g. optdisc.load_plant('rotor')), "
                          f"got {type(plant).__name__}")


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
        The formula family (see :func:`optdisc.formulas.get_family`).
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
    from .problem import check_fs

    _check_plant(plant)
    check_output_dir(out_dir, "out_dir")
    fs = check_fs(fs)
    fam = get_family(steps)
    steps = fam.steps
    b = fam.check_parameters(beta, plant.state_names)
    rho = check_design_stable(plant, fs, fam, b) if check_stable else None
    op = operating_point if operating_point is not None else plant.trim()
    pre = c_identifier(prefix if prefix is not None else plant.name)
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", pre):
        raise ConfigError(f"prefix {prefix!r} is not a C identifier")
    units = dict(units or getattr(plant, "units", None) or {})
    n, m, p = plant.n, plant.m, plant.p
    x, u, f, h = plant.symbols
    rhs = ca.Function(f"{pre}_rhs", [x, u], [f], ["x", "u"], ["xdot"])
    out = ca.Function(f"{pre}_output", [x, u], [h], ["x", "u"], ["y"])
    if isinstance(x, ca.MX):  # SX code is flat straight-line C; expand MX graphs to it
        rhs, out = rhs.expand(), out.expand()
    cg = ca.CodeGenerator(f"{pre}_casadi.c", {"with_header": True, "casadi_real": "double",
                                               "prefix": f"{pre}_casadi_"})
    cg.add(rhs)
    cg.add(out)
    casadi_code = cg.dump()
    sz = {k: max(getattr(rhs, f"sz_{k}")(), getattr(out, f"sz_{k}")(), 1)
          for k in ("arg", "res", "iw", "w")}
    xdot0 = plant.rhs(op.x0, op.u0)
    dt = 1.0 / fs
    P = pre.upper()
    family = fam.name
    update = fam.update_text
    lags = fam.derivative_memory
    prev_size = f"{P}_FRAME_NX" if lags == 1 else f"{P}_FRAME_NX * {lags}"
    prev_doc = ("derivative of the previous frame, xdot_{k-1}" if lags == 1 else
                f"derivatives of the {lags} previous frames, xdot_{{k-1}} first")
    shift_c = "".join(f"        s->xdot_prev[{j} * {P}_FRAME_NX + i] = "
                      f"s->xdot_prev[{j - 1} * {P}_FRAME_NX + i];\n"
                      for j in range(lags - 1, 0, -1))
    fill_c = "".join(f"        s->xdot_prev[{j} * {P}_FRAME_NX + i] = s->xdot_prev[i];\n"
                     for j in range(1, lags))
    init_loop = (f"    for (i = 0; i < {P}_FRAME_NX; ++i) s->xdot[i] = s->xdot_prev[i];"
                 if lags == 1 else
                 f"    for (i = 0; i < {P}_FRAME_NX; ++i) {{\n{fill_c}"
                 f"        s->xdot[i] = s->xdot_prev[i];\n    }}")

    def sig_table(names, kind):
        return "\n".join(
            f" *   {kind}[{i}] {nm}" + (f" [{units[nm]}]" if nm in units else "")
            for i, nm in enumerate(names))

    model_doc = "\n *   ".join(textwrap.wrap(_comment_safe(plant.description or plant.name), 88))
    beta_doc = "\n".join(f" *   beta[{nm}] = {_c_double(v)}"
                         for nm, v in zip(fam.parameter_names(plant.state_names), b))
    nbeta = f"{P}_FRAME_NX" if b.size == n else str(max(b.size, 1))  # C has no empty array
    b_c = b if b.size else np.zeros(1)
    header = f"""/* {pre}_frame.h: one real-time frame of an open {family} integration formula
 * for the nonlinear model {_comment_safe(plant.name)!r}, generated by optdisc (do not edit).
 *
 * Model: {model_doc}
 * Formula: {_comment_safe(formula or family)}; frame rate fs = {fs:g} Hz (dt = {dt!r} s)
 *   {update}
 *   with, per state,
{beta_doc}
 * Linearized design spectral radius: {"not checked" if rho is None else f"{rho:.9f}"}
 *
 * States (x, xdot):
{sig_table(plant.state_names, "x")}
 * Inputs (u):
{sig_table(plant.input_names, "u")}
 * Outputs (y = h(x_k, u_k), held constant over the frame: zero-order hold):
{sig_table(plant.output_names, "y")}
 *
 * Use:
 *   {pre}_frame_state s;
 *   {pre}_frame_init(&s);                 // trim point: x = x0, xdot_prev = f(x0, u0)
 *   each frame k: {pre}_frame_step(&s, u_k, y_k);   // y_k from x_k, then x_k -> x_{{k+1}}
 * The state struct holds every work array (sizes from CasADi's work-size functions); the
 * frame functions allocate nothing. One struct per simulated instance (reentrant).
 * Compile: cc -std=c99 -O2 -c {pre}_frame.c (link with -lm).
 */
#ifndef {P}_FRAME_H
#define {P}_FRAME_H

#ifdef __cplusplus
extern "C" {{
#endif

#define {P}_FRAME_NX {n}   /* states */
#define {P}_FRAME_NU {m}   /* inputs */
#define {P}_FRAME_NY {p}   /* outputs */
#define {P}_FRAME_STEPS {steps}   /* derivative values per update ({family} formula) */
#define {P}_FRAME_FS {_c_double(fs)}   /* frame rate, Hz */
#define {P}_FRAME_DT {_c_double(dt)}   /* frame time, s */
#define {P}_FRAME_SZ_ARG {sz["arg"]}
#define {P}_FRAME_SZ_RES {sz["res"]}
#define {P}_FRAME_SZ_IW {sz["iw"]}
#define {P}_FRAME_SZ_W {sz["w"]}

/* Designed coefficients beta, trim point (x0, u0) and f(x0, u0), in the orders above. */
extern const double {pre}_frame_beta[{nbeta}];
extern const double {pre}_frame_x0[{P}_FRAME_NX];
extern const double {pre}_frame_u0[{P}_FRAME_NU];

typedef struct {{
    double x[{P}_FRAME_NX];          /* simulator state x_k */
    double xdot_prev[{prev_size}];  /* {prev_doc} */
    double xdot[{P}_FRAME_NX];       /* derivative of the last frame, xdot_k */
    long long k;                     /* frames stepped since init */
    /* CasADi work memory (fixed size; no allocation) */
    const double* arg[{P}_FRAME_SZ_ARG];
    double* res[{P}_FRAME_SZ_RES];
    long long iw[{P}_FRAME_SZ_IW];
    double w[{P}_FRAME_SZ_W];
}} {pre}_frame_state;

/* Start at the trim point of the generator: x = x0, xdot_prev = f(x0, u0). Returns 0. */
int {pre}_frame_init({pre}_frame_state* s);

/* Start at a given state x0 (NX) with input u0 (NU): x = x0, xdot_prev = f(x0, u0).
 * Returns 0, or nonzero when CasADi's work sizes exceed the struct's (cannot happen for code
 * generated together). */
int {pre}_frame_init_at({pre}_frame_state* s, const double* x0, const double* u0);

/* One frame: writes y = h(x_k, u) (NY values; y may be NULL), computes xdot_k = f(x_k, u),
 * advances s->x to x_{{k+1}} by the formula and keeps xdot_k as the next xdot_prev.
 * u: NU values (the sampled input of this frame). Returns 0 on success. */
int {pre}_frame_step({pre}_frame_state* s, const double* u, double* y);

/* CasADi-generated functions (x, u) -> xdot and (x, u) -> y in the same calling convention
 * as casadi::Function code generation. */
int {pre}_rhs(const double** arg, double** res, long long* iw, double* w, int mem);
int {pre}_output(const double** arg, double** res, long long* iw, double* w, int mem);
int {pre}_rhs_work(long long* sz_arg, long long* sz_res, long long* sz_iw, long long* sz_w);
int {pre}_output_work(long long* sz_arg, long long* sz_res, long long* sz_iw,
    long long* sz_w);

#ifdef __cplusplus
}}
#endif

#endif /* {P}_FRAME_H */
"""
    update_c = fam.c_update(f"{P}_FRAME_NX")
    source = f"""/* {pre}_frame.c: generated by optdisc (do not edit); see {pre}_frame.h.
 * Part 1: CasADi {ca.__version__} code generation of the right-hand side and the outputs.
 * Part 2: the frame update of the {family} formula at fs = {fs:g} Hz.
 */
#define casadi_real double
#define casadi_int long long int
#include "{pre}_frame.h"

/* ---------- part 1: CasADi ---------- */
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif
{casadi_code}
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif
/* ---------- part 2: the frame ---------- */
const double {pre}_frame_beta[{nbeta}] = {_c_array(b_c)};
const double {pre}_frame_x0[{P}_FRAME_NX] = {_c_array(op.x0)};
const double {pre}_frame_u0[{P}_FRAME_NU] = {_c_array(op.u0)};
/* f(x0, u0) at generation time (zero at an exact trim), for reference */
static const double {pre}_frame_xdot0[{P}_FRAME_NX] = {_c_array(xdot0)};

static int {pre}_frame_work_fits(void) {{
    long long a, r, iw, w;
    {pre}_rhs_work(&a, &r, &iw, &w);
    if (a > {P}_FRAME_SZ_ARG || r > {P}_FRAME_SZ_RES || iw > {P}_FRAME_SZ_IW
        || w > {P}_FRAME_SZ_W) return 0;
    {pre}_output_work(&a, &r, &iw, &w);
    if (a > {P}_FRAME_SZ_ARG || r > {P}_FRAME_SZ_RES || iw > {P}_FRAME_SZ_IW
        || w > {P}_FRAME_SZ_W) return 0;
    return 1;
}}

int {pre}_frame_init_at({pre}_frame_state* s, const double* x0, const double* u0) {{
    int i;
    if (!{pre}_frame_work_fits()) return 1;
    for (i = 0; i < {P}_FRAME_NX; ++i) s->x[i] = x0[i];
    s->arg[0] = s->x;
    s->arg[1] = u0;
    s->res[0] = s->xdot_prev;
    if ({pre}_rhs(s->arg, s->res, s->iw, s->w, 0)) return 2;
{init_loop}
    s->k = 0;
    return 0;
}}

int {pre}_frame_init({pre}_frame_state* s) {{
    (void){pre}_frame_xdot0;
    return {pre}_frame_init_at(s, {pre}_frame_x0, {pre}_frame_u0);
}}

int {pre}_frame_step({pre}_frame_state* s, const double* u, double* y) {{
    static const double dt = {P}_FRAME_DT;
    const double* beta = {pre}_frame_beta;
    int i;
    s->arg[0] = s->x;
    s->arg[1] = u;
    if (y) {{
        s->res[0] = y;
        if ({pre}_output(s->arg, s->res, s->iw, s->w, 0)) return 1;
    }}
    s->res[0] = s->xdot;
    if ({pre}_rhs(s->arg, s->res, s->iw, s->w, 0)) return 2;
    (void)beta;
    for (i = 0; i < {P}_FRAME_NX; ++i) {{
{update_c}
    }}
    for (i = 0; i < {P}_FRAME_NX; ++i) {{  /* after every update: a full B_j reads all */
{shift_c}        s->xdot_prev[i] = s->xdot[i];
    }}
    s->k += 1;
    return 0;
}}
"""
    out_path = Path(out_dir)
    out_path.mkdir(parents=True, exist_ok=True)
    src, hdr = out_path / f"{pre}_frame.c", out_path / f"{pre}_frame.h"
    src.write_text(source, encoding="utf-8")
    hdr.write_text(header, encoding="utf-8")
    return GeneratedCode(
        src, hdr, pre, fs, steps, tuple(float(v) for v in b), rho, formula or family,
        tuple(plant.state_names), tuple(plant.input_names), tuple(plant.output_names),
        tuple(float(v) for v in op.x0), tuple(float(v) for v in op.u0), family,
        int(fam.order), str(fam.structure),
        tuple(np.asarray(fam.coefficients(b, plant.n), dtype=float).tolist()),
    )


def _replace_once(text: str, old: str, new: str, what: str) -> str:
    if text.count(old) != 1:
        raise ConfigError(f"cannot emit the schedule: the generated {what} does not have the "
                          f"expected frame function (found {text.count(old)} times)")
    return text.replace(old, new)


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
    gen = generate_c(plant, schedule.fs, schedule.beta_at(sigma0),
                     getattr(schedule, "family", "") or schedule.steps, out_dir,
                     formula=f"schedule in {schedule.variable} ({knots.size} knots)",
                     prefix=prefix, operating_point=operating_point, check_stable=False,
                     units=units)
    pre, P = gen.prefix, gen.prefix.upper()
    nb, k = table.shape[1], knots.size
    src = gen.source.read_text(encoding="utf-8")
    src = _replace_once(
        src,
        f"int {pre}_frame_step({pre}_frame_state* s, const double* u, double* y) {{\n"
        f"    static const double dt = {P}_FRAME_DT;\n"
        f"    const double* beta = {pre}_frame_beta;\n",
        f"static int {pre}_frame_advance({pre}_frame_state* s, const double* beta,\n"
        f"                               const double* u, double* y) {{\n"
        f"    static const double dt = {P}_FRAME_DT;\n",
        "source")
    src += f"""
/* ---------- part 3: the coefficient schedule in {_comment_safe(schedule.variable)} ---------- */
const double {pre}_frame_schedule_knots[{P}_FRAME_SCHEDULE_KNOTS] = {_c_array(knots)};
const double {pre}_frame_schedule_table[{P}_FRAME_SCHEDULE_KNOTS * {P}_FRAME_NBETA] =
    {_c_array(table.ravel())};

void {pre}_frame_schedule_beta(double sigma, double* beta) {{
    const double* k = {pre}_frame_schedule_knots;
    const double* b = {pre}_frame_schedule_table;
    int i, j = 0;
    double t;
    if (sigma <= k[0]) {{
        for (i = 0; i < {P}_FRAME_NBETA; ++i) beta[i] = b[i];
        return;
    }}
    if (sigma >= k[{P}_FRAME_SCHEDULE_KNOTS - 1]) {{
        for (i = 0; i < {P}_FRAME_NBETA; ++i)
            beta[i] = b[({P}_FRAME_SCHEDULE_KNOTS - 1) * {P}_FRAME_NBETA + i];
        return;
    }}
    while (sigma > k[j + 1]) ++j;  /* k[j] < sigma <= k[j + 1] */
    t = (sigma - k[j]) / (k[j + 1] - k[j]);
    for (i = 0; i < {P}_FRAME_NBETA; ++i)
        beta[i] = b[j * {P}_FRAME_NBETA + i]
                  + t * (b[(j + 1) * {P}_FRAME_NBETA + i] - b[j * {P}_FRAME_NBETA + i]);
}}

int {pre}_frame_step({pre}_frame_state* s, const double* u, double* y) {{
    return {pre}_frame_advance(s, {pre}_frame_beta, u, y);
}}

int {pre}_frame_step_scheduled({pre}_frame_state* s, double sigma, const double* u,
                               double* y) {{
    double beta[{P}_FRAME_NBETA];
    {pre}_frame_schedule_beta(sigma, beta);
    return {pre}_frame_advance(s, beta, u, y);
}}
"""
    hdr = gen.header.read_text(encoding="utf-8")
    decl = f"int {pre}_frame_step({pre}_frame_state* s, const double* u, double* y);\n"
    hdr = _replace_once(hdr, decl, decl + f"""
/* Coefficient schedule in {_comment_safe(schedule.variable)}: {k} knots, {nb} coefficients
 * per knot (row per knot, in the order of {pre}_frame_beta), linear between knots and held
 * at the end knots outside them. {pre}_frame_beta is the schedule at
 * {_comment_safe(schedule.variable)} = {sigma0:g}, the generator's value. */
#define {P}_FRAME_SCHEDULE_KNOTS {k}
#define {P}_FRAME_NBETA {nb}
extern const double {pre}_frame_schedule_knots[{P}_FRAME_SCHEDULE_KNOTS];
extern const double {pre}_frame_schedule_table[{P}_FRAME_SCHEDULE_KNOTS * {P}_FRAME_NBETA];

/* The interpolated coefficients at sigma (NBETA values into beta). */
void {pre}_frame_schedule_beta(double sigma, double* beta);

/* One frame as {pre}_frame_step with the coefficients of the schedule at sigma, the
 * scheduling variable of this frame. Returns 0 on success. */
int {pre}_frame_step_scheduled({pre}_frame_state* s, double sigma, const double* u,
                               double* y);
""", "header")
    gen.source.write_text(src, encoding="utf-8")
    gen.header.write_text(hdr, encoding="utf-8")
    return gen
