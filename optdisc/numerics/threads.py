"""BLAS threads of the numeric kernels, chosen by problem size.

The Lyapunov solves, J and its derivatives, the frame integrals and the design loops run
inside :func:`blas_threads`: below :data:`BLAS_THREADS_MIN_SIZE` (the augmented size of the
problem, or the order of the matrix) with one BLAS thread, from there on with the BLAS
libraries' own setting. At these sizes the products are small and many: a second thread
costs more in hand-overs than it saves, and on a machine whose cores are busy it waits for
them (``python benchmarks/bench_threads.py`` measures the ratio by size).

The rule also makes the numbers independent of the machine and the worker. OpenBLAS splits
some calls by thread (``dgetrs`` solves two right-hand sides one by each thread, by another
kernel than both together), so the same problem gave designs that differed in the last bits
between a process with two BLAS threads and a Dask worker started with one; with one thread
chosen by size, both compute the same sums.

The setting is changed only while a kernel runs and restored when the outermost kernel
returns (the count is shared by all Python threads of the process, as is the BLAS thread
pool): a user's own numpy code keeps its threads, nothing changes at import, and no
environment variable is set. The libraries are those that ``threadpoolctl`` finds (numpy's
and scipy's OpenBLAS, MKL, BLIS) and CasADi's OpenBLAS, which IPOPT's linear solver uses.
"""

from __future__ import annotations

import ctypes
import functools
import numbers
import os
import threading
from pathlib import Path

__all__ = ["BLAS_THREADS_MIN_SIZE", "blas_threads", "threads_for", "sized_by"]

#: Smallest size (augmented size of a problem, order of a matrix) whose kernels run with the
#: BLAS libraries' own thread setting; smaller ones run with one thread: below it the BLAS
#: calls are too small to gain from a second thread and lose to its synchronisation.
#: ``python benchmarks/bench_threads.py [--large]`` prints the ratio of the two settings by
#: size on the machine that runs it (docs/design.md, "Speed").
BLAS_THREADS_MIN_SIZE = 1000

_lock = threading.Lock()
_depth = 0
_saved: list[tuple[object, int]] = []
_libraries: list | None = None


def threads_for(size: int) -> int | None:
    """The BLAS threads of a kernel of ``size``: 1 below :data:`BLAS_THREADS_MIN_SIZE`,
    ``None`` (the libraries' own setting) from there on."""
    return 1 if size < BLAS_THREADS_MIN_SIZE else None


def _casadi_openblas() -> list:
    """Controllers of CasADi's own OpenBLAS, which IPOPT's linear solver uses (its file name is
    not one ``threadpoolctl`` looks for): IPOPT's plugin is loaded, as every design by IPOPT
    does, and the OpenBLAS copy it brought found with ``RTLD_NOLOAD`` (which loads nothing)."""
    noload = getattr(os, "RTLD_NOLOAD", None)
    if noload is None:
        return []
    import casadi
    from threadpoolctl import OpenBLASController

    if not casadi.has_nlpsol("ipopt"):
        return []
    found = []
    for path in sorted(Path(casadi.__file__).parent.glob("libcasadi-tp-openblas*")):
        try:
            ctypes.CDLL(str(path), mode=noload)
        except OSError:  # not loaded
            continue
        lib = OpenBLASController(filepath=str(path), prefix="libcasadi-tp-openblas")
        if lib.get_num_threads() is not None:
            found.append(lib)
    return found


def _controllers() -> list:
    """The BLAS libraries' controllers, found once per process (numpy's and scipy's are
    loaded by then: this package imports both; CasADi's by :func:`_casadi_openblas`)."""
    global _libraries
    if _libraries is None:
        from threadpoolctl import ThreadpoolController

        _libraries = (list(ThreadpoolController().select(user_api="blas").lib_controllers)
                      + _casadi_openblas())
    return _libraries


def _release() -> None:
    """Let any Python thread set OpenBLAS's threads next: threadpoolctl lets only one thread
    change OpenBLAS's process-wide pool (the first that set it, until released), and the
    outermost kernel may end in another thread than it began."""
    from threadpoolctl import OpenBLASController

    release = getattr(OpenBLASController, "clear_controlling_thread", None)
    if release is not None:
        release(force=True)


def _enter() -> None:
    global _depth
    with _lock:
        _depth += 1
        if _depth == 1:
            _saved.clear()
            _release()
            for lib in _controllers():
                n = lib.get_num_threads()
                if n is not None and n != 1:
                    _saved.append((lib, n))
                    lib.set_num_threads(1)
            _release()


def _exit() -> None:
    global _depth
    with _lock:
        _depth -= 1
        if _depth == 0:
            _release()
            for lib, n in _saved:
                lib.set_num_threads(n)
            _saved.clear()
            _release()


class blas_threads:  # noqa: N801 - used as a function: ``with blas_threads(size):``
    """Run the block with the BLAS threads of :func:`threads_for` ``(size)``.

    Nested blocks and blocks in several Python threads share one setting: the first to enter
    sets one thread, the last to leave restores what was there. A block of a size that keeps
    the libraries' setting changes nothing (inside a one-thread block it stays one).
    """

    __slots__ = ("_limit",)

    def __init__(self, size: int):
        self._limit = threads_for(size) is not None

    def __enter__(self):
        if self._limit:
            _enter()
        return self

    def __exit__(self, *exc):
        if self._limit:
            _exit()
        return False


def _size(obj) -> int:
    """The size that decides the threads for ``obj``: a problem's augmented size, a matrix's
    order, 0 for anything else (the callee then reports a bad argument itself)."""
    shape = getattr(obj, "shape", None)
    if isinstance(shape, tuple):  # an array: its order (``size`` counts its entries)
        return int(shape[0]) if shape else 0
    size = getattr(obj, "size", None)
    return int(size) if isinstance(size, numbers.Integral) else 0


def sized_by(func):
    """Decorate ``func`` (whose first argument is a problem or a matrix) to run inside
    :func:`blas_threads` of that argument's size."""

    @functools.wraps(func)
    def wrapper(first, *args, **kwargs):
        with blas_threads(_size(first)):
            return func(first, *args, **kwargs)

    return wrapper
