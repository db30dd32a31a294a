"""BLAS threads chosen by problem size (optdisc.numerics.threads): one thread inside the kernels of
small problems, the user's setting outside and for large ones, and numbers that do not
depend on the setting around them."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

import optdisc
from optdisc.numerics import threads
from optdisc.numerics.lyapunov import DiscreteLyapunov, _Stein


def _counts() -> list[int]:
    return [lib.get_num_threads() for lib in threads._controllers()]


@pytest.fixture
def two_threads():
    """Every BLAS library at two threads around the test (CasADi's copy, which threadpoolctl
    does not list, set and restored here), skipped where BLAS cannot run two: the
    comparisons below need a second thread to mean anything."""
    with threadpool_limits(limits=2, user_api="blas"):
        others = [lib for lib in threads._controllers() if "casadi" in lib.filepath]
        saved = [lib.get_num_threads() for lib in others]
        for lib in others:
            lib.set_num_threads(2)
        try:
            if set(_counts()) != {2}:
                pytest.skip(f"BLAS runs {_counts()} threads here, not 2")
            yield
        finally:
            for lib, n in zip(others, saved):
                lib.set_num_threads(n)


def test_small_kernels_run_with_one_thread_and_the_setting_comes_back(two_threads):
    with threads.blas_threads(10):
        assert _counts() == [1] * len(_counts())
        with threads.blas_threads(20):  # nested: still one, and the outer exit restores
            assert set(_counts()) == {1}
        assert set(_counts()) == {1}
    assert set(_counts()) == {2}
    with threads.blas_threads(threads.BLAS_THREADS_MIN_SIZE):  # large: the user's setting
        assert set(_counts()) == {2}


def test_casadi_openblas_is_controlled_too():
    """IPOPT's linear solver calls CasADi's own OpenBLAS copy; it is among the controlled
    libraries (where the platform can find it without loading it)."""
    import os

    if not hasattr(os, "RTLD_NOLOAD"):
        pytest.skip("finds CasADi's OpenBLAS with RTLD_NOLOAD (Linux, macOS)")
    names = [lib.filepath for lib in threads._controllers()]
    assert any("libcasadi-tp-openblas" in name for name in names), names


def test_overlapping_blocks_in_two_python_threads_restore_the_setting(two_threads):
    """A enters, B enters, A leaves (B still computes with one thread), B leaves: the
    setting before both comes back, whichever thread leaves last."""
    a_in, a_out, b_in, b_out = (threading.Event() for _ in range(4))
    seen = {}

    def a():
        with threads.blas_threads(5):
            a_in.set()
            b_in.wait(30)
        a_out.set()

    def b():
        a_in.wait(30)
        with threads.blas_threads(5):
            b_in.set()
            a_out.wait(30)
            seen["b after a left"] = _counts()
        b_out.set()

    ta, tb = threading.Thread(target=a), threading.Thread(target=b)
    ta.start(), tb.start()
    ta.join(60), tb.join(60)
    assert b_out.is_set()
    assert set(seen["b after a left"]) == {1}
    assert set(_counts()) == {2}


def test_a_design_leaves_the_users_threads_as_they_were(two_threads):
    plant = optdisc.load_plant("spring_mass")
    before = [(i["filepath"], i["num_threads"]) for i in threadpool_info()]
    optdisc.design(optdisc.make_problem(plant, 20.0, 2), "ipopt-reduced")
    assert [(i["filepath"], i["num_threads"]) for i in threadpool_info()] == before


def test_kronecker_solve_with_two_right_hand_sides_is_independent_of_the_threads(two_threads):
    """OpenBLAS's dgetrs solves two right-hand sides one per thread (by another kernel than
    both together): the direct Lyapunov solve gave different last bits with two threads and
    with one (a study resumed on a Dask worker, started with one, differed from the
    uninterrupted run)."""
    rng = np.random.default_rng(3)
    A = rng.standard_normal((6, 6))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    lyap = DiscreteLyapunov(A)
    stein = _Stein(lyap, lyap, lyap.radius)
    assert stein.lu is not None  # 36 unknowns: the direct solve
    R = rng.standard_normal((2, 6, 6))
    with_two = stein.solve(R)
    with threadpool_limits(limits=1, user_api="blas"):
        with_one = stein.solve(R)
    assert np.array_equal(with_two, with_one)


def test_design_is_independent_of_the_threads_around_it(two_threads):
    """The two-step design of the spring-mass plant (the fault tests' study) to the last bit,
    with two BLAS threads set around it and with one."""
    problem = optdisc.make_problem(optdisc.load_plant("spring_mass"), 10.0, 2)
    with_two = optdisc.design(problem, "ipopt-reduced")
    with threadpool_limits(limits=1, user_api="blas"):
        with_one = optdisc.design(problem, "ipopt-reduced")
    assert with_two.beta.tobytes() == with_one.beta.tobytes()
    assert with_two.J == with_one.J


def test_size_of_a_problem_a_matrix_and_anything_else():
    problem = optdisc.make_problem(optdisc.load_plant("spring_mass"), 10.0, 2)
    assert threads._size(problem) == problem.size
    assert threads._size(np.zeros((7, 7))) == 7
    assert threads._size("not a problem") == 0
    assert threads.threads_for(0) == 1
    assert threads.threads_for(threads.BLAS_THREADS_MIN_SIZE) is None
