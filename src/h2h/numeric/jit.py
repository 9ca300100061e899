"""numba kernels compiled on first use: :func:`njit` records a function, the first call of any
recorded kernel imports numba and compiles (``cache=True``: later processes load the machine code
from ``__pycache__``). Without numba, :func:`njit` returns the plain Python function."""

from __future__ import annotations

import functools
import importlib.util
import threading
from collections.abc import Callable
from typing import Any

HAVE_NUMBA = importlib.util.find_spec("numba") is not None
_KERNELS: list[_Kernel] = []
_COMPILE_LOCK = threading.Lock()


class _Kernel:
    """A function that becomes a numba kernel on its first call.

    Importing numba loads LLVM (about a second of CPU), which ``h2h --help`` and every command
    that retargets nothing would pay at start-up. So :func:`njit` only records the function;
    the first call of any kernel imports numba once and turns *every* recorded function into
    its ``numba.njit`` dispatcher (the names in the defining modules too, so kernels that call
    kernels resolve to dispatchers when numba compiles them). ``cache=True`` keeps working:
    later processes load the machine code from ``__pycache__``.
    """

    def __init__(self, fn: Callable, options: dict[str, Any]):
        functools.update_wrapper(self, fn)
        self.py_func = fn
        self.options = options
        self.dispatcher: Callable | None = None

    def __call__(self, *args):  # noqa: ANN002, ANN204
        if self.dispatcher is None:
            _compile_all()
        return self.dispatcher(*args)


def _compile_all() -> None:
    """Make every recorded function a numba dispatcher (compiled lazily by numba on first call)."""
    import numba  # deferred on purpose: see _Kernel

    with _COMPILE_LOCK:
        pending = [k for k in _KERNELS if k.dispatcher is None]
        for k in pending:
            k.dispatcher = numba.njit(**k.options)(k.py_func)
        for k in pending:  # module globals -> dispatchers, so kernel-to-kernel calls type-check
            scope = k.py_func.__globals__
            for name, value in list(scope.items()):
                if isinstance(value, _Kernel) and value.dispatcher is not None:
                    scope[name] = value.dispatcher


def kernels_loaded() -> bool:
    """Whether this process has made its kernels numba dispatchers (numba is imported), so a further
    kernel costs only its own (cached) machine code, not loading LLVM."""
    return bool(_KERNELS) and _KERNELS[0].dispatcher is not None


def njit(*args, **options):  # noqa: ANN002, ANN003, ANN201
    """``numba.njit(**options)`` compiled on first use (see :class:`_Kernel`); without numba the
    plain Python function."""
    if args and callable(args[0]):  # bare @njit
        return njit(**options)(args[0])

    def wrap(fn):  # noqa: ANN001, ANN202
        if not HAVE_NUMBA:
            return fn
        kernel = _Kernel(fn, options)
        _KERNELS.append(kernel)
        return kernel

    return wrap
