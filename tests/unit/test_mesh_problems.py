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


@pytest.mark.parametrize("seed", range(5))
def test_duplicate_pairs_are_those_of_a_lexsort_of_the_rows(seed: int) -> None:
    """Duplicates are found through a hash of the coordinates' bits; the pairs must be exactly
    those of sorting the rows (consecutive equal rows, later id first), -0.0 equal to 0.0."""
    from collar.mesh import mesh_problem_sites

    rng = np.random.default_rng(seed)
    n = 3000
    v = rng.integers(0, 6, (n, 3)).astype(float)  # a coarse lattice: many equal x, many repeats
    v[rng.integers(0, n, 50), 1] = -0.0
    v[:, 0] += 5e5
    f = rng.integers(0, n, (4000, 3))
    used = np.flatnonzero(np.bincount(f.ravel(), minlength=n) > 0)
    order = used[np.lexsort((v[used, 2], v[used, 1], v[used, 0]))]
    same = (v[order][1:] == v[order][:-1]).all(axis=1)
    expected = np.column_stack([order[1:][same], order[:-1][same]])
    got = mesh_problem_sites(TriMesh(v, f)).duplicate_vertices
    assert len(expected) > 100
    np.testing.assert_array_equal(got, expected)
