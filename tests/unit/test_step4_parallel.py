"""Step 4 on all cores (the exact check's walks, the removal sweep's two halves, the lazy
greedy's batches): the same result on one thread and on all, in a forked child as in the
parent (the worker runs step 4 in one, :func:`collar.worker.run_isolated`), and from two Python
threads at once. Every result goes through the independent checker."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from collar.jit import HAVE_NUMBA
from collar.simplify import SimplifyResult, simplify
from collar.worker import run_isolated
from collar_testing.checker import check_simplification, jittered_grid


def _surface(nx: int = 90, seed: int = 7):
    """A rough height field on a jittered grid: a few thousand removals, stars across the line."""
    rng = np.random.default_rng(seed)
    xy, f = jittered_grid(nx, nx, rng)
    z = np.sin(xy[:, 0] / 7.0) * np.cos(xy[:, 1] / 5.0) * 3.0 + 0.05 * rng.normal(size=len(xy))
    v = np.c_[xy * 0.5 + np.array([512000.25, 5403000.75]), z]
    eps = np.full(len(v), 0.08)
    return v, f, eps, np.zeros(len(v), bool)


def _step4(v, f, eps, frozen, *, progress) -> SimplifyResult:
    return simplify(v, f, eps, frozen, progress=lambda x: progress("simplify", x))


def _same(a: SimplifyResult, b: SimplifyResult) -> None:
    assert np.array_equal(a.keep, b.keep)
    assert np.array_equal(a.faces, b.faces)


def test_one_thread_and_all_cores_give_the_same_surface():
    v, f, eps, frozen = _surface()
    r = simplify(v, f, eps, frozen)
    check_simplification(v, f, eps, r.keep, r.faces, frozen=frozen, min_angle_deg=0.01)
    assert r.removed > 1000  # the sweep's halves and the waiting batches had work
    if not HAVE_NUMBA:
        pytest.skip("numba not installed: the kernels run serially anyway (checked above)")
    import numba

    n = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        one = simplify(v, f, eps, frozen)
    finally:
        numba.set_num_threads(n)
    _same(r, one)


def test_step4_in_a_forked_child_after_the_parent_ran_it():
    v, f, eps, frozen = _surface()
    here = simplify(v, f, eps, frozen)  # the parallel layer is started in this process first
    seen: list[tuple[str, float]] = []
    there = run_isolated(_step4, v, f, eps, frozen, progress=lambda s, x: seen.append((s, x)))
    _same(here, there)
    check_simplification(v, f, eps, there.keep, there.faces, frozen=frozen, min_angle_deg=0.01)
    assert seen and seen[-1] == ("simplify", 1.0)
    again = run_isolated(_step4, v, f, eps, frozen, progress=lambda s, x: None)  # a second child as well
    _same(here, again)
    if HAVE_NUMBA:
        import numba

        assert numba.threading_layer() == "workqueue"


def test_two_threads_running_step4_at_once():
    v, f, eps, frozen = _surface(70, seed=3)
    ref = simplify(v, f, eps, frozen)
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda _: simplify(v, f, eps, frozen), range(4)))
    for r in results:
        _same(ref, r)
