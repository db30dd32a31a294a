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


def test_names_are_the_defining_modules_objects():
    """Each lazily bound name is the object of the module its import names (PEP 562)."""
    import importlib

    for module, names in optdisc._LAZY.items():
        mod = importlib.import_module(module, "optdisc")
        for name in names:
            assert getattr(optdisc, name) is getattr(mod, name), name
    assert sorted(set(optdisc.__all__) - set(dir(optdisc))) == []
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        optdisc.no_such_name  # noqa: B018


def test_import_loads_only_the_design_stages():
    """``import optdisc`` loads the design chain (model to design) and none of the
    applications (envelope, export, studies, comparison, the paper's reproduction) until one
    of their names is used; ``optdisc.design`` stays the function after the subpackage's
    modules are imported."""
    code = ("import sys, optdisc, optdisc.design.search; "
            "apps = ('optdisc.envelope', 'optdisc.export', 'optdisc.study', "
            "'optdisc.analysis', 'optdisc.paper'); "
            "print(sorted({m for m in sys.modules if m.startswith(apps)})); "
            "print(callable(optdisc.design)); optdisc.run_study; "
            "print('optdisc.study.run' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split("\n")
    assert out[:3] == ["[]", "True", "True"]


def test_the_command_line_imports_only_its_command():
    from optdisc.cli import COMMANDS, build_parser

    def commands(parser):
        sub = next(a for a in parser._actions if a.dest == "command")
        return sorted(sub.choices)

    assert commands(build_parser()) == sorted(COMMANDS)
    assert commands(build_parser(["design", "rotor", "--fs", "30"])) == ["design"]
    assert commands(build_parser(["--version"])) == sorted(COMMANDS)
    assert commands(build_parser(["desgn"])) == sorted(COMMANDS)  # argparse names the choices
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name, parser in sub.choices.items():  # descriptions are printed as written
        assert "%%" not in parser.format_help(), name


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
