"""Property tests for step 4: any height field, any eps_max, any collar shape -> checker passes."""

from __future__ import annotations

import os

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from collar.simplify import density_floor_field, simplify, tolerance_field
from collar_testing.checker import annulus, check_simplification, jittered_grid

# HYPOTHESIS_MAX_EXAMPLES=500 for a longer hunt
SETTINGS = dict(max_examples=int(os.environ.get("HYPOTHESIS_MAX_EXAMPLES", "30")), deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _height(xy, rng, kind, amp):
    x, y = xy[:, 0], xy[:, 1]
    if kind == 0:  # smooth
        return amp * np.sin(x / 2.3) * np.cos(y / 3.1)
    if kind == 1:  # noise
        return amp * rng.normal(size=len(x))
    if kind == 2:  # terraces: many exactly coplanar pieces
        return amp * np.floor(x / 3.0)
    return amp * (0.1 * x + np.abs(y - y.mean()) < 1.5)  # a step/ridge


@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31 - 1), nx=st.integers(4, 14), ny=st.integers(4, 14),
       kind=st.integers(0, 3), amp=st.floats(0.0, 5.0), eps_max=st.floats(0.0, 2.0),
       variable=st.booleans(), method=st.sampled_from(["refine", "removal"]))
def test_height_fields(seed, nx, ny, kind, amp, eps_max, variable, method):
    rng = np.random.default_rng(seed)
    xy, f = jittered_grid(nx, ny, rng, jitter=0.35)
    v = np.c_[xy, _height(xy, rng, kind, amp)]
    eps = rng.uniform(0, eps_max, len(v)) if variable else np.full(len(v), eps_max)
    frozen = rng.random(len(v)) < 0.05
    r = simplify(v, f, eps, frozen, method=method)
    check_simplification(v, f, eps, r.keep, r.faces, frozen=frozen, min_angle_deg=0.01)


@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31 - 1), n_holes=st.integers(1, 2), r_in=st.floats(0.4, 1.5),
       rings=st.integers(3, 6), kind=st.integers(0, 3), amp=st.floats(0.0, 2.0),
       eps_max=st.floats(0.0, 1.0), weight=st.sampled_from(["spline", "linear", "power:3"]),
       offset=st.booleans(), method=st.sampled_from(["refine", "removal"]), floor=st.booleans())
def test_collars(seed, n_holes, r_in, rings, kind, amp, eps_max, weight, offset, method, floor):
    rng = np.random.default_rng(seed)
    xy, f, d_n, border = annulus(r_in, 4.0, rings, rng, n_holes=n_holes)
    z = _height(xy, rng, kind, amp)
    if offset:  # georeferenced coordinates
        xy = xy + np.array([390000.123, 5820000.456])
        z = z + 312.25
    v = np.c_[xy, z]
    eps = tolerance_field(d_n, eps_max, weight)
    fl = density_floor_field(d_n, 0.2, 1.5) if floor else None
    r = simplify(v, f, eps, border, method=method, density_floor=fl)
    check_simplification(v, f, eps, r.keep, r.faces, frozen=border, min_angle_deg=0.01)
    assert r.keep[border].all()
    if fl is not None:  # the density floor: no new edge longer than the larger bound at its ends
        e = np.unique(np.sort(np.concatenate([r.faces[:, [0, 1]], r.faces[:, [1, 2]], r.faces[:, [2, 0]]]), axis=1), axis=0)
        e0 = {tuple(x) for x in np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1).tolist()}
        new = np.array([tuple(x) not in e0 for x in e.tolist()], bool)
        length = np.linalg.norm(v[e[new, 0], :2] - v[e[new, 1], :2], axis=1)
        assert (length <= np.maximum(fl[e[new, 0]], fl[e[new, 1]]) * (1 + 1e-12)).all()


@settings(**SETTINGS)
@given(seed=st.integers(0, 2**31 - 1), nx=st.integers(4, 12), kind=st.integers(0, 3), amp=st.floats(0.0, 3.0),
       eps_max=st.floats(0.0, 1.0))
def test_regular_grids_cocircular(seed, nx, kind, amp, eps_max):
    """Unjittered grids: every quad cocircular, so the Delaunay triangulation of a subset need
    not reuse the original diagonals -- the refinement must add them as constraints when the
    bound needs them."""
    rng = np.random.default_rng(seed)
    xy, f = jittered_grid(nx, nx, rng, jitter=0.0)
    v = np.c_[xy, _height(xy, rng, kind, amp)]
    eps = np.full(len(v), eps_max)
    r = simplify(v, f, eps, np.zeros(len(v), bool), method="refine")
    check_simplification(v, f, eps, r.keep, r.faces, min_angle_deg=0.01)
