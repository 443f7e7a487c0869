"""Mesh problems that do not stop a load are counted and reported in one line."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from collar.mesh import TriMesh, mesh_problems, report_mesh_problems

# vertex 4 duplicates vertex 0 (both used), vertex 5 is referenced by nothing; edge 0-2 is in four
# faces; faces 3 and 4 face the other way in plan
V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 0], [9, 9, 9], [2, 2.5, 0]], float)
F = np.array([[0, 1, 2], [4, 2, 3], [0, 6, 2], [2, 0, 1], [0, 3, 2]])


def test_counts_each_problem() -> None:
    assert mesh_problems(TriMesh(V, F)) == {"duplicate_vertices": 1, "unreferenced_vertices": 1,
                                            "non_manifold_edges": 1, "faces_against_majority": 2}


def test_a_clean_grid_has_none() -> None:
    n = 20
    xs, ys = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    v = np.column_stack([xs.ravel() + 5e5, ys.ravel() + 5e6, np.zeros(n * n)])
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1))
    a = (j * n + i).ravel()
    f = np.concatenate([np.column_stack([a, a + 1, a + n + 1]), np.column_stack([a, a + n + 1, a + n])])
    assert not any(mesh_problems(TriMesh(v, f)).values())


def test_report_is_one_warning_line(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        report_mesh_problems("HR model 'x'", TriMesh(V, F))
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["HR model 'x': 1 duplicate vertices, 1 unreferenced vertices, 1 non manifold edges, "
                     "2 faces against majority (loaded as is)"]
