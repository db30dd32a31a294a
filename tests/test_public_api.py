"""``import optdisc`` gives the pipeline: its example runs, every exported name exists, and
importing it loads neither the CLI nor matplotlib."""

import doctest
import subprocess
import sys
import warnings

import numpy as np
import pytest

import optdisc
import optdisc.numerics.lyapunov


def test_all_names_exist_once():
    assert len(set(optdisc.__all__)) == len(optdisc.__all__)
    missing = [n for n in optdisc.__all__ if not hasattr(optdisc, n)]
    assert not missing
    for stage in ("load_plant", "Environment", "make_problem", "evaluate", "design",
                  "simulate", "generate_c", "load_study", "run_study", "reproduce"):
        assert stage in optdisc.__all__


def test_the_package_example_runs():
    """The docstring example of optdisc (load, problem, evaluate, design, simulate)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optdisc.LemmaWarning)
        for mod in (optdisc, optdisc.numerics.lyapunov):
            res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
            assert res.attempted > 0 and res.failed == 0, mod.__name__


def test_import_loads_no_cli_no_matplotlib_and_no_scipy_signal():
    """Every CLI command, process-pool worker and Dask worker pays for ``import optdisc``;
    ``scipy.signal`` was half of it, for one Butterworth realization."""
    code = ("import sys, optdisc; "
            "print(any(m.startswith('optdisc.cli') for m in sys.modules), "
            "'matplotlib' in sys.modules, 'scipy.signal' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["False", "False", "False"]


@pytest.mark.parametrize("order", range(1, 9))
def test_butterworth_realization_equals_scipy_signal_to_the_bit(order):
    import scipy.signal

    from optdisc.problem.environment import _butterworth_companion

    for cutoff_hz in (0.01, 0.3, 1.0, 2.5, 7.0, 13.3, 123.456, 1e3, 1e5):
        wc = 2.0 * np.pi * cutoff_hz
        ref = scipy.signal.zpk2ss(*scipy.signal.butter(order, wc, btype="low", analog=True,
                                                       output="zpk"))
        for r, g in zip(ref, _butterworth_companion(order, wc)):
            assert r.shape == g.shape and r.dtype == g.dtype
            assert r.tobytes() == g.tobytes(), (order, cutoff_hz)
