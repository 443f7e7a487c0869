"""Steps 2–4 run in a child process: a crash there fails the run, the worker lives on."""

from __future__ import annotations

import os
import signal

import pytest

from collar.errors import InputError, TriangulationError
from collar.worker import run_isolated


def _crash(*, progress) -> None:
    import faulthandler

    progress("triangulate", 0.5)
    faulthandler.disable()  # pytest's handler would print a scary traceback for this deliberate crash
    os.kill(os.getpid(), signal.SIGSEGV)


def _bad_input(*, progress) -> None:
    raise InputError("bad collar", hint="fix it")


def _fine(x: int, *, progress) -> int:
    progress("blend", 1.0)
    return x * 2


def test_a_segfault_in_the_child_becomes_a_triangulation_error() -> None:
    seen: list[tuple[str, float]] = []
    with pytest.raises(TriangulationError, match="-11"):
        run_isolated(_crash, progress=lambda s, f: seen.append((s, f)))
    assert seen == [("triangulate", 0.5)]


def test_errors_and_results_come_back_unchanged() -> None:
    with pytest.raises(InputError, match="bad collar"):
        run_isolated(_bad_input, progress=lambda s, f: None)
    seen: list[tuple[str, float]] = []
    assert run_isolated(_fine, 21, progress=lambda s, f: seen.append((s, f))) == 42
    assert seen == [("blend", 1.0)]
