"""``import optdisc`` gives the pipeline: its example runs, every exported name exists, and
importing it loads neither the CLI nor matplotlib."""

import doctest
import subprocess
import sys
import warnings

import optdisc
import optdisc.lyapunov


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
        for mod in (optdisc, optdisc.lyapunov):
            res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
            assert res.attempted > 0 and res.failed == 0, mod.__name__


def test_import_loads_no_cli_and_no_matplotlib():
    code = ("import sys, optdisc; "
            "print(any(m.startswith('optdisc.cli') for m in sys.modules), "
            "'matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["False", "False"]
