"""The paper's algorithm (Section III), the automatic stable start and the Lemma checks."""

import warnings

import numpy as np
import pytest

from optdisc.design import SOLVERS, design
from optdisc.design.checks import (
    PBH_RTOL,
    LemmaWarning,
    _sqrt_psd,
    finish,
    is_controllable,
    is_observable,
    pbh_margins,
    warn_lemma,
)
from optdisc.design.paper_algorithm import _direction
from optdisc.design.start import resolve_start, stable_start
from optdisc.errors import NoStableStartError, ParameterValueError, UnstableDesignError
from optdisc.fidelity import STABILITY_MARGIN, cost, evaluate
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem

pytestmark = pytest.mark.filterwarnings("ignore::optdisc.design.checks.LemmaWarning")


@pytest.fixture(scope="module")
def rotor():
    return load_plant("rotor", {})


def test_rotor_two_step_35hz_from_ab2_monotone_and_stationary(rotor):
    problem = make_problem(rotor, 35.0, 2)
    res = design(problem, "paper", beta0=[1.5] * 4)
    J = np.array([h.J for h in res.history])
    # Eq. (67): every accepted step decreases J strictly.
    assert np.all(np.diff(J) < 0)
    assert res.converged and res.stable
    assert res.J < cost(problem, [1.5] * 4)  # better than AB2 (J = 0.0570 measured)
    # gtol rule or relative-change rule; either way the gradient is small on J's scale 0.04
    assert res.gradient_norm < 1e-5
    assert res.iterations == res.history[-1].iteration
    assert res.lyapunov_solves >= 2 * res.iterations
    assert [h.epsilon for h in res.history[1:]] and all(
        0 < h.epsilon <= 1 for h in res.history[1:])


@pytest.mark.parametrize("n,m", [(2, 1), (3, 2), (5, 1), (6, 3)])
def test_random_plants_monotone_gradient_small(n, m, random_stable_plant):
    rng = np.random.default_rng(1000 + 10 * n + m)
    problem = make_problem(random_stable_plant(rng, n, m), 20.0, 2)
    res = design(problem, "paper")
    J = np.array([h.J for h in res.history])
    assert np.all(np.diff(J) < 0), "J must decrease at every accepted step (Eq. 67)"
    assert res.converged, res.message
    assert res.stable and res.spectral_radius < 1 - STABILITY_MARGIN
    # converged by the gradient rule (1e-10 (1+J)) or by a relative change 1e-13 in J;
    # 1e-6 (1+J) still means J is stationary to far better than the 1e-6 agreement asked.
    assert res.gradient_norm <= 1e-6 * (1 + res.J), res.message


def test_iteration_limit_marks_not_converged(rotor):
    problem = make_problem(rotor, 35.0, 2)
    res = design(problem, "paper", beta0=[1.5] * 4, max_iter=3)
    assert not res.converged
    assert res.iterations == 3
    assert res.stop_reason == "iteration-limit" and "iteration limit (3)" in res.stop_detail
    assert res.stable


def test_unknown_option_and_bad_max_iter(rotor):
    problem = make_problem(rotor, 35.0, 2)
    with pytest.raises(ParameterValueError, match="unknown option.*tolerance"):
        design(problem, "paper", tolerance=1e-3)
    with pytest.raises(ParameterValueError, match="max_iter"):
        design(problem, "paper", max_iter=-1)


def test_unstable_beta0_names_spectral_radius(rotor):
    problem = make_problem(rotor, 30.0, 2)  # AB2 unstable at 30 Hz (rho 1.0243)
    with pytest.raises(UnstableDesignError, match=r"spectral radius 1\.024"):
        design(problem, "paper", beta0=[1.5] * 4)
    start = resolve_start(problem, [1.5] * 4, auto_start=True)
    assert start.spectral_radius < 1
    assert start.source != "given beta0"


def test_start_uses_classical_member_where_stable(rotor):
    start = stable_start(make_problem(rotor, 35.0, 2))
    assert start.source.startswith("classical member")
    start1 = stable_start(make_problem(rotor, 60.0, 1))
    assert start1.source == "classical member euler"


def test_start_search_where_classical_members_are_unstable(rotor):
    # 18 Hz two-step: AB2, Euler and the midpoint are all unstable, the scalar scan too.
    problem = make_problem(rotor, 18.0, 2)
    start = stable_start(problem)
    assert "Nelder-Mead" in start.source
    assert start.spectral_radius < 1 - STABILITY_MARGIN
    assert np.isfinite(start.J)


def test_no_stable_start_at_very_low_rate(rotor):
    problem = make_problem(rotor, 3.0, 2)
    with pytest.raises(NoStableStartError, match=r"fs = 3 Hz.*smallest spectral radius") as e:
        stable_start(problem, max_nm_evals=300)
    # the best spectral radius in the message is > 1
    rho = float(str(e.value).split("smallest spectral radius found is ")[1].split()[0])
    assert rho > 1


def test_direction_safeguard_on_indefinite_matrix():
    H = np.array([[1.0, 0.0], [0.0, -2.0]])
    g = np.array([1.0, 1.0])
    d, shifted = _direction(H, g)
    assert shifted
    assert g @ d > 0  # still a descent direction for beta - eps d
    d2, shifted2 = _direction(np.eye(2) * 2, g)
    assert not shifted2 and np.allclose(d2, g / 2)


def test_pbh_checks_on_known_pairs():
    F = np.diag([0.5, 0.2])
    assert is_controllable(F, np.diag([1.0, 1.0]))
    assert not is_controllable(F, np.diag([1.0, 0.0]))  # second mode not excited
    Fc = np.array([[0.5, 1.0], [0.0, 0.2]])
    assert is_controllable(Fc, np.diag([0.0, 1.0]))  # reached through the coupling
    assert is_observable(np.diag([1.0, 0.0]), Fc)  # x2 seen through x1
    assert not is_observable(np.diag([1.0, 0.0]), Fc.T)
    assert not is_observable(np.diag([0.0, 1.0]), F)


def _pbh_reference(F, Q):
    """One complex SVD of ``[F - lam I, Q^(1/2)]`` per eigenvalue, no shortcut."""
    R = _sqrt_psd(Q)
    lam = np.linalg.eigvals(F)
    out = []
    for lm in lam:
        s = np.linalg.svd(np.hstack([F - lm * np.eye(F.shape[0]), R]), compute_uv=False)
        out.append(s[-1] / s[0])
    return np.array(out), lam


@pytest.mark.parametrize("n", [12, 70])  # the batched path and the per-eigenvalue one
def test_pbh_margins_of_conjugate_pairs_and_real_modes_match_one_svd_each(n):
    """The shortcut (real SVDs for real modes, one SVD per conjugate pair) gives the margins
    of one complex SVD per eigenvalue, to the SVD's rounding (ratios are <= 1; a few N eps)."""
    rng = np.random.default_rng(7)
    F = rng.standard_normal((n, n)) / np.sqrt(n)
    G = rng.standard_normal((n, 2))
    Q = G @ G.T
    margins, lam = pbh_margins(F, Q)
    ref, lam_ref = _pbh_reference(F, Q)
    assert np.sum(lam.imag != 0) >= 4 and np.sum(lam.imag == 0) >= 1
    np.testing.assert_array_equal(lam, lam_ref)
    np.testing.assert_allclose(margins, ref, rtol=0, atol=50 * n * np.finfo(float).eps)


def test_pbh_finds_an_unexcited_oscillatory_pair():
    """A lightly damped rotation the noise does not reach: both members of the pair fail."""
    c, s = 0.95 * np.cos(0.3), 0.95 * np.sin(0.3)
    F = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 0.5]])
    margins, lam = pbh_margins(F, np.diag([0.0, 0.0, 1.0]))
    pair = lam.imag != 0
    assert np.sum(pair) == 2
    assert np.all(margins[pair] < PBH_RTOL) and np.all(margins[~pair] > 0.1)
    assert not is_controllable(F, np.diag([0.0, 0.0, 1.0]))
    assert is_controllable(F, np.diag([1.0, 0.0, 1.0]))


def test_finish_records_lemma_and_warn_lemma_warns(rotor):
    problem = make_problem(rotor, 35.0, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("error", LemmaWarning)  # finish records, never warns
        res = finish(problem, [1.5] * 4, solver="paper", beta0=[1.5] * 4, iterations=0,
                     evaluations=0, lyapunov_solves=0, wall_s=0.0, converged=True,
                     stop_reason="converged", stop_detail="m")
    # two-step rotor: structurally uncontrollable/unobservable modes at lambda = 0
    assert not res.controllable and not res.observable
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LemmaWarning)
        warn_lemma(res)
    lemma = [w for w in caught if issubclass(w.category, LemmaWarning)]
    assert len(lemma) == 1 and lemma[0].message.solver == "paper"
    assert lemma[0].message.failed == ("{Phi_bar, Z} is not controllable",
                                       "{M, Phi_bar} is not observable")
    assert res.J == evaluate(problem, [1.5] * 4).J  # AB2 at 35 Hz, recomputed by evaluate
    # design() warns for the solvers whose entry checks the Lemma only (the paper's)
    assert [n for n, spec in SOLVERS.items() if spec.lemma_checks] == ["paper"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", LemmaWarning)
        other = finish(problem, [1.5] * 4, solver="ipopt", beta0=[1.5] * 4, iterations=0,
                       evaluations=0, lyapunov_solves=0, wall_s=0.0, converged=True,
                       stop_reason="converged", stop_detail="m")
    assert not other.controllable and not other.observable
    one = make_problem(rotor, 60.0, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", LemmaWarning)
        r1 = finish(one, [1.0] * 4, solver="test", beta0=[1.0] * 4, iterations=0,
                    evaluations=0, lyapunov_solves=0, wall_s=0.0, converged=True,
                    stop_reason="converged", stop_detail="m")
    assert r1.controllable and r1.observable
    unstable = finish(make_problem(rotor, 30.0, 2), [1.5] * 4, solver="test", beta0=[1.5] * 4,
                      iterations=0, evaluations=0, lyapunov_solves=0, wall_s=0.0,
                      converged=True, stop_reason="converged", stop_detail="m")
    assert not unstable.stable and not unstable.converged
    assert unstable.stop_reason == "unstable" and "UNSTABLE" in unstable.notes[0]
