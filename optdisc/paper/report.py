"""The reproduction report: ``report.md`` (for people) and ``report.json`` (every number)
from the data of :func:`optdisc.paper.reproduce.reproduce`."""

from __future__ import annotations

import json
from pathlib import Path

from ..serialize import jsonable

__all__ = ["render_markdown", "write_report"]


def _f(v, fmt=".5g"):
    return "—" if v is None else format(v, fmt)


def _pct(v, fmt="+.2f"):
    return "—" if v is None else format(100.0 * v, fmt) + " %"


def fb(x):
    return "—" if x is None else "[" + ", ".join(f"{v:.4f}" for v in x) + "]"


def _vs(dec, claim=0.29, tol=0.03):
    """Compare a measured decrease with the claimed one (within ``tol`` counts as agreeing)."""
    if dec is None:
        return "not measurable"
    if abs(dec - claim) <= tol:
        return "agrees with the claim"
    return "more than claimed" if dec > claim else "less than claimed"


def _rate_or_note(e):
    return f"{e['rate']:.2f} Hz" if e["rate"] is not None else f"none ({e['note']})"


def _worst(e, names):
    i = max(range(len(names)), key=lambda k: abs(e["rel_diff"][k]))
    return f"{_pct(abs(e['rel_diff'][i]), '.1f')}, beta[{names[i]}]"


def _ei(sims, key):
    return sims[key]["error_integral"] if key in sims else None


def _diverged(s):
    return f"at t = {s['diverged_at']:.3g} s" if s["diverged"] else "no"


def _reading_phrase(d, name):
    r = {x["name"]: x for x in d["readings"]}[name]
    return (f"distance {_pct(r['30']['distance'], '.1f')} / {_pct(r['25']['distance'], '.1f')}"
            f" at 30 / 25 Hz, J at the paper's β {_f(r['30']['J_paper'], '.4g')} at 30 Hz")


def _beta_section(d, names):
    lines = []
    for fs in ("30", "25"):
        e = d["designs"][fs]
        des, chk = e["design"], e.get("check")
        lines += [f"### {fs} Hz", ""]
        head = "| state | paper (entry in the printed vector) | ours (" + d["solver"] + ")"
        if chk:
            head += f" | check ({d['check_solver']})"
        head += " | ours vs paper |"
        lines += [head, "|" + "---|" * (head.count("|") - 1)]
        perm = e["orderings"][0]["perm"]
        for i, name in enumerate(names):
            j = perm.index(i)
            row = (f"| {name} | {e['paper_beta_in_our_order'][i]:.5f} (entry {j + 1}) | "
                   f"{des['beta'][i]:.5f}")
            if chk:
                row += f" | {chk['beta'][i]:.5f}"
            row += f" | {_pct(e['rel_diff'][i])} |"
            lines.append(row)
        lines += [
            "",
            f"- J at the paper's β (this ordering): **{_f(e['J_paper'])}**; J at ours: "
            f"**{_f(des['J'])}** (paper's is {_pct(e['J_paper_over_ours'] - 1.0)} higher); "
            f"‖β_ours − β_paper‖/‖β_paper‖ = {_pct(e['distance'], '.2f')}.",
            f"- Our design: stable = {des['stable']} (spectral radius "
            f"{des['spectral_radius']:.6f}), converged = {des['converged']} after "
            f"{des['iterations']} iterations ({des['message']}).",
        ]
        if chk:
            lines.append(
                f"- Cross-check with {d['check_solver']}: converged = {chk['converged']}, "
                f"largest relative difference in β {e['check_beta_max_rel_diff']:.2e}, in J "
                f"{e['check_J_rel_diff']:.2e}.")
        lines.append("")
    return lines


def _orderings(d):
    t30, t25 = d["designs"]["30"]["orderings"], d["designs"]["25"]["orderings"]
    j25 = {r["order"]: r for r in t25}
    lines = ["| paper's vector read as | J at 30 Hz | stable | J at 25 Hz | stable |",
             "|---|---|---|---|---|"]
    for r in t30:
        s = j25[r["order"]]
        lines.append(f"| {r['order']} | {_f(r['J'])} | {r['stable']} | {_f(s['J'])} | "
                     f"{s['stable']} |")
    return lines


def _beyond_section(d: dict) -> list[str]:
    """The section "Beyond the paper": the open s-step families on the rotor."""
    b = d["beyond"]
    fs = b["fs"]
    L = ["## Beyond the paper: open s-step families", "",
         "Command: `optdisc reproduce --beyond`. Every open formula x+ = x + dt sum_j B_j "
         "x'_(k-j) with s = 1..4 steps, per-state (diagonal) or full n x n B_j and the order "
         "conditions up to p imposed per state (p = 0 free, 1 consistent, p = s only AB-s), "
         "designed by reduced-space IPOPT from the classical members, the nested family's "
         "optimum (B_(s-1) = 0), the diagonal optimum, the previous rate's optimum and one "
         "seeded random start; the exactly discretized linearized plant (ZOH equivalent, "
         "fed the same sampled prefilter output) as a reference. Figures "
         "`beyond_J_vs_fs_diagonal.png`, `beyond_J_vs_fs_full.png`; for a designed family a "
         "dash in the table (an x in the figures) is a rate where the starts gave no stable "
         "converged design whose J passed the accuracy guard (not a proof that none "
         "exists); rates are on the 5 Hz grid, the matching rate interpolates log J "
         "linearly between grid rates.", "",
         f"AB2's J at 35 Hz (the equal-fidelity target): {_f(b['J_ab2_35'])}.", "",
         "| formula | lowest rate with a stable member/design [Hz] | rate matching AB2 at 35 Hz "
         "[Hz] | rate reduction | J at 25 Hz | J at 35 Hz | J at 50 Hz | most distinct "
         "minima seen |", "|---|---|---|---|---|---|---|---|"]

    def at(c, f):
        return _f(c["J"][fs.index(f)], ".4g") if f in fs and c["J"][fs.index(f)] else "-"

    for c in b["curves"]:
        red = "-" if c["rate_reduction"] is None else f"{100 * c['rate_reduction']:+.1f} %"
        low = "-" if c["lowest_stable"] is None else f"{c['lowest_stable']:g}"
        match = "-" if c["matching_rate"] is None else f"{c['matching_rate']:.1f}"
        mins = max(c["minima"]) if c["minima"] else "-"
        L.append(f"| {c['label']} | {low} | {match} | {red} | {at(c, 25.0)} | {at(c, 35.0)} "
                 f"| {at(c, 50.0)} | {mins} |")
    L += ["", "Best designed family at each rate: " + ", ".join(
        f"{f:g} Hz: {w or '-'}" for f, w in zip(fs, b["best"])) + ".", ""]
    sims = b.get("simulations", {})
    ab2 = d["simulations"].get("fig2_ab2_35hz", {})
    if sims and ab2:
        L += ["Time domain (nonlinear rotor, 3-degree step in theta, as Figs. 2-5): integral "
              f"of e^T e over 1 s for AB2 at 35 Hz {_f(ab2.get('error_integral'))}; "
              + "; ".join(f"{v['family']} at 35 Hz {_f(v['error_integral'])} ("
                          f"{'diverged' if v['diverged'] else 'bounded'})"
                          for v in sims.values()) + ".", ""]
    return L


def render_markdown(d: dict) -> str:
    """The text of ``report.md``."""
    names = d["designs"]["30"]["design"]["state_names"]
    ab2, low, eq, dec = d["ab2"], d["lowest_stable_optimized"], d["equal_fidelity"], d["decrease"]
    sims = d["simulations"]
    L = ["# Reproduction of Section IV (rotor blade, flap and lag)", "",
         f"Command: `optdisc reproduce` (or `python scripts/reproduce_paper.py`). Wall time "
         f"{d['wall_s']:.1f} s; {d['designs_run']} designs. Solver: `{d['solver']}` for the "
         f"30 and 25 Hz designs, `{d['sweep'].get('solver2', ['?'])[0]}` (falling back to "
         f"`{d['solver']}` if it does not converge) for the sweeps, the readings and the "
         "root finding.", ""]
    # verdict
    v30, v25 = d["designs"]["30"], d["designs"]["25"]
    L += ["## Verdict", "",
          f"- **Ordering of the paper's β** (reading 14 of docs/paper.md): of the 24 assignments, "
          f"{v30['best_order']} gives the lowest J at 30 Hz and {v25['best_order']} at 25 Hz "
          f"({'as guessed' if d['order_guess_is_best'] else 'NOT the guess ' + d['order_guess']})."
          + (" Each printed pair lists the rate before the angle." if d["order_guess_is_best"]
             else ""),
          f"- **β at 30 Hz**: ours is within {_pct(v30['distance'], '.1f')} of the paper's "
          f"(largest entry difference {_worst(v30, names)}); **at 25 Hz** within "
          f"{_pct(v25['distance'], '.1f')} (largest {_worst(v25, names)}).",
          f"- **J at the paper's β** is {_pct(v30['J_paper_over_ours'] - 1)} (30 Hz) and "
          f"{_pct(v25['J_paper_over_ours'] - 1)} (25 Hz) above our optimum: the published "
          "designs are near-optimal for our J, not optimal.",
          f"- **AB2** is stable at 35 Hz (spectral radius {ab2['rho_35']:.5f}) and unstable "
          f"at 30 Hz ({ab2['rho_30']:.5f}), as in the paper; its lowest stable rate is "
          f"{ab2['lowest_stable_rate']:.2f} Hz. The optimized designs are stable at 30 Hz "
          f"({v30['design']['stable']}) and 25 Hz ({v25['design']['stable']}).",
          f"- **The \"roughly 29 % decrease\"** is 1 − 25/35 = {_pct(dec['paper_rates'], '.1f')}"
          " (the paper's two example rates). Checked two ways: *by stability* the optimized "
          f"two-step formula stays stable down to {low['two_step']:.2f} Hz against AB2's "
          f"{ab2['lowest_stable_rate']:.2f} Hz, a {_pct(dec['by_stability_two_step'], '.1f')} "
          f"decrease ({_vs(dec['by_stability_two_step'])}); *at equal fidelity* the "
          "optimized two-step J equals "
          f"AB2's J at 35 Hz ({eq['target_J']:.4g}) at "
          f"{_f(eq['two_step']['rate'], '.2f')} Hz, a "
          f"{_pct(dec['by_fidelity_two_step'], '.1f')} decrease "
          f"({_vs(dec['by_fidelity_two_step'])}). The 25 Hz design has "
          f"J = {v25['design']['J']:.4g}, {v25['design']['J'] / eq['target_J']:.1f} times "
          "AB2's at 35 Hz. The paper calls the 25 Hz response \"quite comparable\" to AB2 at "
          "35 Hz; our time-domain error integrals (3-degree step, 1 s) are "
          f"{_f(_ei(sims, 'fig5_optimized_25hz'), '.3g')} against "
          f"{_f(_ei(sims, 'fig2_ab2_35hz'), '.3g')} rad² s.",
          f"- **Readings** (readings 10-13 of docs/paper.md): the reading closest to the paper's "
          f"β is `{d['closest_reading']}`; see the table below.", ""]
    L += ["## Designed β beside the paper's", "",
          "Paper entries assigned to our states by the ordering with the lowest J "
          "(table below); relative difference (ours − paper)/paper.", ""]
    L += _beta_section(d, names)
    L += ["## All 24 orderings of the paper's vectors (default reading)", ""] + _orderings(d)
    L += ["", "## Stability", "",
          "| formula | 35 Hz | 30 Hz | 25 Hz | lowest stable rate |", "|---|---|---|---|---|",
          f"| AB2 | ρ = {ab2['rho_35']:.5f} (stable) | ρ = {ab2['rho_30']:.5f} (unstable) | "
          f"unstable | {ab2['lowest_stable_rate']:.2f} Hz (bisection, 0.01 Hz) |",
          f"| optimized two-step | — | ρ = {v30['design']['spectral_radius']:.5f} | "
          f"ρ = {v25['design']['spectral_radius']:.5f} | {low['two_step']:.2f} Hz "
          "(bisection on min ρ; upper bound) |",
          f"| optimized one-step | — | — | — | none: {low['one_step_note']} (checked: "
          f"β = {low['one_step_check']['beta']:.3g} at {low['one_step_check']['fs']:g} Hz "
          f"has ρ = {low['one_step_check']['spectral_radius']:.4f}) |",
          f"| AB2, simulator block only | ρ_sim = {ab2['rho_sim_35']:.5f} | "
          f"ρ_sim = {ab2['rho_sim_30']:.5f} | | |",
          f"| optimized two-step, simulator block only | — | ρ_sim = "
          f"{v30['design']['simulator_spectral_radius']:.5f} | ρ_sim = "
          f"{v25['design']['simulator_spectral_radius']:.5f} | |", "",
          "ρ is the spectral radius of all of Φ̄ and decides stability; below 1 it is set by "
          "the slowest continuous mode (the input model's exp(-0.01 dt)), the same for every "
          "stable formula. ρ_sim, of the simulator block alone (the formula applied to the "
          "linearized plant), is the formula's own margin.", "",
          "## The 29 % claim", "",
          "| check | AB2 | optimized two-step | decrease | optimized one-step | decrease |",
          "|---|---|---|---|---|---|",
          f"| lowest stable rate | {ab2['lowest_stable_rate']:.2f} Hz | {low['two_step']:.2f} Hz"
          f" | {_pct(dec['by_stability_two_step'], '.1f')} | no limit | — |",
          f"| rate with J = J_AB2(35 Hz) = {eq['target_J']:.4g} | 35 Hz | "
          f"{_f(eq['two_step']['rate'], '.2f')} Hz | {_pct(dec['by_fidelity_two_step'], '.1f')}"
          f" | {_rate_or_note(eq['one_step'])} | "
          f"{_pct(dec['by_fidelity_one_step'], '.1f')} |",
          f"| the paper's example rates | 35 Hz | 25 Hz | {_pct(dec['paper_rates'], '.1f')} | "
          "| |", ""]
    L += ["## Time histories (nonlinear plant, 3-degree step in θ at 0.05 s)", "",
          "Accurate: scipy DOP853, rtol 1e-10, atol 1e-12, split at the step. Simulation: the "
          "nonlinear right-hand side once per frame, Butterworth prefilter (2nd order, cutoff "
          "fs Hz), zero-order hold output. ∫eᵀe dt over 0-1 s by Gauss-Legendre per frame.", "",
          "| run | ∫eᵀe dt [rad² s] | max abs error β, ζ [deg] | linearized ρ | diverged |",
          "|---|---|---|---|---|"]
    for s in sims.values():
        me = ", ".join(f"{57.29577951 * v:.3g}" for v in s["max_abs_error"])
        L.append(f"| {s['title']} ({s['t_end']:g} s) | {_f(s['error_integral'], '.4g')} | "
                 f"{me} | {s['linear_spectral_radius']:.5f} | "
                 f"{_diverged(s)} |")
    L += ["", "Divergence test: stop when the simulator state leaves the accurate one by more "
          "than 1000 times the largest peak-to-peak excursion of an accurate state, or is not "
          "finite.", ""]
    for k in ("fig2_ab2_35hz", "fig3_ab2_30hz", "fig4_optimized_30hz", "fig5_optimized_25hz",
              "ab2_30hz_long"):
        if k in d["figures"]:
            L += [f"![{k}]({d['figures'][k]})", ""]
    L += ["## J and β against the frame rate", "", f"![J]({d['figures']['J_vs_fs']})", "",
          f"![beta]({d['figures']['beta_vs_fs']})", "",
          f"![beta1]({d['figures']['beta1_vs_fs']})", ""]
    L += ["## Readings of the open modelling choices (readings 10-13 of docs/paper.md)", "",
          "Each row changes one choice from the default. β in our state order "
          f"({', '.join(names)}); J at the paper's β read in the order "
          f"{d['order_guess']}; distance = ‖β_ours − β_paper‖/‖β_paper‖ in that order.", "",
          "| reading | item | β at 30 Hz | β at 25 Hz | J ours / J paper's β, 30 Hz | "
          "J ours / J paper's β, 25 Hz | distance 30 / 25 Hz | best ordering of the paper's β "
          "at 30 Hz (J there; distance 30 / 25 Hz, each under its rate's best ordering) |",
          "|---|---|---|---|---|---|---|---|"]
    for r in d["readings"]:
        a, b = r["30"], r["25"]
        L.append(f"| `{r['name']}`: {r['description']} | {r['item']} | {fb(a['beta'])} | "
                 f"{fb(b['beta'])} | {_f(a['J'], '.4g')} / {_f(a['J_paper'], '.4g')} | "
                 f"{_f(b['J'], '.4g')} / {_f(b['J_paper'], '.4g')} | "
                 f"{_pct(a['distance'], '.1f')} / {_pct(b['distance'], '.1f')} | "
                 f"{a['best_order']} ({_f(a['J_paper_best_order'], '.4g')}; "
                 f"{_pct(a['distance_best_order'], '.1f')} / "
                 f"{_pct(b['distance_best_order'], '.1f')}) |")
    L += ["", "Which reading the defaults use, and why (distances from the table):", "",
          f"- all defaults (`default`): {_reading_phrase(d, 'default')}.",
          "- item 10, inflow: **coupled** (λ(θ) from Eq. 71 in the linearization, "
          "quasi-steady inflow; the rotor model's default `inflow=coupled`). The frozen "
          f"reading (λ = λ0; {_reading_phrase(d, 'inflow-frozen')}) is "
          f"{'closer to' if d['closest_reading'] == 'inflow-frozen' else 'not closer to'} "
          "the paper's β; select it with `--set inflow=frozen`.",
          "- item 11, input model: pole **−0.01 rad/s** (the step as a nearly marginal "
          "integrator, Section I's \"very slight asymptotic stability\"). The literal time "
          "constant 0.01 s (pole −100 rad/s) makes the modelled input a 10 ms pulse rather "
          f"than a step: {_reading_phrase(d, 'input-pole-100')}.",
          "- item 12, prefilter cutoff: **fs in Hz** (2π fs rad/s). fs read in rad/s puts the "
          f"cutoff at fs/(2π) Hz, far below Nyquist: {_reading_phrase(d, 'cutoff-rad')}.",
          "- item 13, X0: **unit variance on the input-model state** (the homogeneous response "
          "of the integrator to its initial condition; plant, prefilter and simulator start "
          "at rest, as in a step from trim). X0 = I/N over the whole augmented state: "
          f"{_reading_phrase(d, 'x0-sphere')}.",
          "- The defaults of items 11-13 were chosen by the physics and the text before these "
          "numbers were computed. Item 10 is the one default chosen by this table: both "
          "inflow readings are physically defensible, and the coupled one reproduces the "
          "paper's β more closely. No numeric parameter was tuned to the paper's β.", ""]
    if "beyond" in d:
        L += _beyond_section(d)
    sw = d["software"]
    L += ["## Software", "", ", ".join(f"{k} {v}" for k, v in sw.items()), ""]
    return "\n".join(L)


def write_report(data: dict, out_dir) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.json`` into ``out_dir``."""
    out = Path(out_dir)
    md = out / "report.md"
    js = out / "report.json"
    md.write_text(render_markdown(data), encoding="utf-8")
    js.write_text(json.dumps(jsonable(data), indent=1, allow_nan=False) + "\n",
                  encoding="utf-8")
    return md, js
