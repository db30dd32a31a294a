"""Shared test helpers: the bundled models as ``optdisc.models``, central-difference Jacobians
of a plant's numeric rhs and outputs, seeded random stable plants."""

import importlib.util
import sys

import numpy as np
import pytest

import optdisc
from optdisc.bundled import MODELS_DIR


def _bundled_models_importable():
    """An install maps the repository's ``models/`` to ``optdisc.models``; a source checkout run
    with ``PYTHONPATH=.`` has no such package, so register the folder under that name here."""
    if importlib.util.find_spec("optdisc.models") is not None:
        return
    spec = importlib.util.spec_from_file_location(
        "optdisc.models", MODELS_DIR / "__init__.py", submodule_search_locations=[str(MODELS_DIR)])
    module = importlib.util.module_from_spec(spec)
    sys.modules["optdisc.models"] = module
    spec.loader.exec_module(module)
    optdisc.models = module


_bundled_models_importable()


def _central(fun, z0, rel_step=1e-6):
    z0 = np.asarray(z0, dtype=float)
    f0 = np.asarray(fun(z0))
    J = np.zeros((f0.size, z0.size))
    for j in range(z0.size):
        h = rel_step * max(1.0, abs(z0[j]))
        zp, zm = z0.copy(), z0.copy()
        zp[j] += h
        zm[j] -= h
        J[:, j] = (np.asarray(fun(zp)) - np.asarray(fun(zm))) / (2.0 * h)
    return J


def central_jacobians(plant, x0, u0):
    """``(A, B, C, D)`` by central differences of ``plant.rhs`` and ``plant.output``."""
    x0 = np.asarray(x0, dtype=float)
    u0 = np.asarray(u0, dtype=float)
    A = _central(lambda x: plant.rhs(x, u0), x0)
    B = _central(lambda u: plant.rhs(x0, u), u0)
    C = _central(lambda x: plant.output(x, u0), x0)
    D = _central(lambda u: plant.output(x0, u), u0)
    return A, B, C, D


def assert_jacobians_match(plant, x0, u0, rtol=1e-6):
    """Exact Jacobians agree with central differences to ``rtol`` relative to each matrix's
    largest entry (entries that are exactly zero must come out tiny)."""
    lin = plant.linearize((x0, u0))
    for name, exact, approx in zip("ABCD", (lin.A, lin.B, lin.C, lin.D),
                                   central_jacobians(plant, x0, u0), strict=True):
        scale = max(1.0, float(np.max(np.abs(exact))))
        err = float(np.max(np.abs(exact - approx))) if exact.size else 0.0
        assert err <= rtol * scale, f"{plant.name}: {name} differs by {err:.3e} (scale {scale:g})"


@pytest.fixture
def check_jacobians():
    return assert_jacobians_match


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


def _random_stable_plant(rng, n, m, p=None):
    """A seeded random stable (A, B, C, D): eigenvalues with real parts <= -0.5 rad/s."""
    p = p or min(n, 2)
    X = rng.standard_normal((n, n))
    Y = rng.standard_normal((n, n))
    A = -(X @ X.T) / n - 0.5 * np.eye(n) + 2.0 * (Y - Y.T)
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((p, n))
    return A, B, C, np.zeros((p, m))


def _benchmark_plant(n: int, seed: int | None = None):
    """``random_stable_plant(n, 1, seed)`` of benchmarks/bench_design.py (``seed`` n unless
    given), rebuilt here by the same formula (eigenvalues with real parts <= -0.5 rad/s)."""
    rng = np.random.default_rng(n if seed is None else seed)
    X = rng.standard_normal((n, n))
    Y = rng.standard_normal((n, n))
    A = -(X @ X.T) / n - 0.5 * np.eye(n) + 2.0 * (Y - Y.T) / np.sqrt(n)
    return A, rng.standard_normal((n, 1)), rng.standard_normal((2, n)), np.zeros((2, 1))


@pytest.fixture(scope="session")
def benchmark_plant():
    """The 50-state benchmark plant: ``random_stable_plant(50, 1, seed=50)`` of
    benchmarks/bench_design.py."""
    return _benchmark_plant(50)


@pytest.fixture(scope="session")
def benchmark_plants():
    """``benchmark_plants(n, seed=None)`` -> ``random_stable_plant(n, 1, seed)`` of
    benchmarks/bench_design.py (``seed`` n unless given)."""
    return _benchmark_plant


@pytest.fixture
def random_stable_plant():
    """``random_stable_plant(rng, n, m, p=None)`` -> a seeded random stable (A, B, C, D)."""
    return _random_stable_plant
