"""numba for the step-4 kernels, optional, with its machine code compiled ahead.

Why ahead: compiling the step-4 kernels costs tens of seconds of CPU (docs/design.md §7: ~30 s
on the first demo of a fresh install). ``cache=True`` keeps the machine code on disk (in
``__pycache__`` next to the sources, or numba's per-user cache directory when that is not
writable, or ``NUMBA_CACHE_DIR``), so only the very first process pays. ``python -m
collar.jit`` pays it at install time instead: ``make venv`` and the Docker image run it, so a
user's first ``collar run`` starts simplifying at once.

Without numba the same kernels run as plain Python (about two orders of magnitude slower).

Parallel kernels (``parallel=True`` with :data:`prange`: the exact check's walks, the removal
sweep's two halves) run on numba's ``workqueue`` threading layer unless
``NUMBA_THREADING_LAYER`` says otherwise. Why that one: step 4 runs in a forked child of the
worker (:func:`collar.worker.run_isolated`), and a process that forks after using GNU OpenMP
(the ``omp`` layer numba would pick first here) kills the child; ``workqueue`` starts its
threads again in a forked child. It must not be entered by two Python threads at once
(numba aborts the process then): every call of a parallel kernel holds
:data:`PARALLEL_LOCK`.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any

try:  # numba is optional: the same code runs as plain Python (slowly) without it
    from numba import config as _numba_config
    from numba import njit as _numba_njit
    from numba import prange as _numba_prange

    HAVE_NUMBA = True
    if "NUMBA_THREADING_LAYER" not in os.environ:
        setattr(_numba_config, "THREADING_LAYER", "workqueue")  # noqa: B010 (numba's config is untyped)
except ImportError:  # pragma: no cover - exercised only where numba is missing
    HAVE_NUMBA = False
    _numba_njit = None  # type: ignore[assignment]
    _numba_prange = None  # type: ignore[assignment,misc]

__all__ = ["COMPILED_FROM", "HAVE_NUMBA", "njit", "prange", "PARALLEL_LOCK", "compile_ahead"]

#: ``numba.prange`` (iterations spread over the cores in a ``parallel=True`` kernel), else ``range``
prange: Any = _numba_prange if _numba_prange is not None else range

#: held around every call of a parallel kernel: the workqueue layer takes one caller at a time
#: (re-entrant: a caller holding it may call a helper that takes it again)
PARALLEL_LOCK = threading.RLock()

#: rows below which a one-pass kernel over an array is left to numpy: the first call of a
#: cached kernel in a process loads its machine code (0.1-0.4 s here, more when another thread
#: loads at the same time), which numpy's few milliseconds on such an array do not repay
#: (``collar run`` at 10 k: export 0.9 s with the kernels, 0.08 s without; at 10 M faces the
#: kernels save 0.5-1.5 s)
COMPILED_FROM = 2_000_000


def njit(*args: Any, **kwargs: Any) -> Any:
    """``numba.njit`` when numba is installed, else the identity decorator."""
    if _numba_njit is not None:
        return _numba_njit(*args, **kwargs)
    if args and callable(args[0]):
        return args[0]
    return lambda f: f


def compile_ahead() -> float:
    """Compile (or load from the cache) every step-4 kernel on a tiny surface; returns seconds.

    Runs both simplifiers (and the insertion's fix kernels), the exactness walk, the curve and the
    ``lr-irregularity`` kernel with the
    argument types a real run uses, so the cache holds exactly the signatures a run needs.
    """
    import numpy as np

    from collar.epsilon import lr_irregularity
    from collar.refine import refine, refine_levels, warm_up_insertion
    from collar.simplify import simplify

    t = time.perf_counter()
    g = np.linspace(0.0, 4.0, 6)
    x, y = np.meshgrid(g, g)
    z = np.sin(x) * np.cos(y)
    v = np.c_[x.ravel(), y.ravel(), z.ravel()]
    idx = np.arange(36).reshape(6, 6)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    f = np.concatenate([np.c_[a, b, c], np.c_[a, c, d]]).astype(np.int64)
    eps = np.full(len(v), 0.05)
    frozen = np.zeros(len(v), bool)
    floor = np.full(len(v), 2.0)
    for fl in (None, floor):
        simplify(v, f, eps, frozen, density_floor=fl, method="removal")
        refine(v, f, eps, frozen, density_floor=fl)
    warm_up_insertion()  # the fixes' kernels a tiny surface may not need
    lr_irregularity(v, f)
    refine_levels(v, f, eps, frozen, np.array([0.0, 1.0, 2.0]))
    from collar import blend, integrate, plots, quality

    blend.compile_kernels()  # step 3's fast marching
    quality.compile_kernels()  # the checks and the pictures of every run
    plots.compile_kernels()
    integrate.compile_kernels()
    integrate.compile_export_kernels()
    return time.perf_counter() - t


if __name__ == "__main__":  # python -m collar.jit
    s = compile_ahead()
    print(f"collar: step-4 kernels compiled/loaded in {s:.1f} s (numba: {HAVE_NUMBA})")
