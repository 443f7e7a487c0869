"""eps_max strategies (paper §3.4.1)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from collar.epsilon import (
    Curve,
    EpsChoice,
    choose_eps_max,
    find_knee,
    lr_irregularity,
    plot_curve,
    sigma_h,
    simplification_curve,
)
from collar.errors import InputError
from collar.simplify import simplify
from collar_testing.checker import annulus, jittered_grid


def test_sigma_h():
    c = sigma_h(0.1)
    assert c.value == 0.1 and c.strategy == "sigma-h" and "sigma_H" in c.reason
    with pytest.raises(InputError):
        sigma_h(-1)
    with pytest.raises(InputError):
        sigma_h("abc")


def _square_with_centre(h):
    v = np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0], [1, 1, h]], float)
    f = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]], np.int64)
    return v, f


def test_lr_irregularity_single_bump_is_its_height():
    v, f = _square_with_centre(0.37)
    c = lr_irregularity(v, f)
    assert c.strategy == "lr-irregularity"
    assert c.value == pytest.approx(0.37, rel=1e-12)


def test_lr_irregularity_takes_the_best_retriangulation():
    # a saddle-free ridge along the diagonal 0-2: the fan along the ridge is exact
    v = np.array([[0, 0, 1], [2, 0, 0], [2, 2, 1], [0, 2, 0], [1, 1, 1]], float)
    f = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]], np.int64)
    v[4, 2] = 1.0 + 0.01
    c = lr_irregularity(v, f)
    assert c.value == pytest.approx(0.01, rel=1e-9)  # diagonal 0-2 (z=1 along it), not 1-3


def test_lr_irregularity_min_over_vertices_and_consistent_with_simplify():
    rng = np.random.default_rng(0)
    xy, f = jittered_grid(9, 9, rng)
    v = np.c_[xy, rng.normal(size=len(xy))]
    c = lr_irregularity(v, f)
    assert c.value > 0
    n = len(v)
    below = simplify(v, f, np.full(n, c.value * (1 - 1e-6)), np.zeros(n, bool))
    above = simplify(v, f, np.full(n, c.value * (1 + 1e-9)), np.zeros(n, bool))
    assert below.removed == 0
    assert above.removed >= 1


def test_lr_irregularity_errors():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    with pytest.raises(InputError, match="no interior vertex"):
        lr_irregularity(v, np.array([[0, 1, 2]]))
    v, f = _square_with_centre(0.0)  # centre on the plane of its neighbours: one plane
    with pytest.raises(InputError, match="one plane"):
        lr_irregularity(v, f)


def test_find_knee_on_a_hyperbola_and_degenerate_curves():
    e = np.linspace(0, 1, 41)
    counts = (1000 / (1 + 40 * e) + 50 * (1 - e)).astype(int)
    k, i = find_knee(e, counts)
    assert 0.05 <= k <= 0.35 and e[i] == k
    assert find_knee([0.0, 1.0], [10, 5]) == (0.0, 0)
    assert find_knee(e, np.full(len(e), 7)) == (0.0, 0)
    lin = find_knee(e, (100 * (1 - e)).astype(int))
    assert lin[0] <= 0.1  # a straight line has no knee: stay low


def _collar(seed=1):
    rng = np.random.default_rng(seed)
    xy, f, d_n, border = annulus(1.0, 3.0, 5, rng)
    z = 0.2 * xy[:, 0] + 0.3 * np.sin(2 * xy[:, 1]) + 0.03 * rng.normal(size=len(xy))
    return np.c_[xy, z], f, d_n, border


@pytest.mark.parametrize("workers", [1, 2])
def test_simplification_curve_and_choice(tmp_path, workers):
    v, f, d_n, border = _collar()
    eps = np.linspace(0, 0.3, 7)
    curve = simplification_curve(v, f, d_n, border, eps, workers=workers, method="each" if workers == 2 else "levels")
    assert np.all(np.diff(curve.n_faces) <= 0) and curve.n_faces[0] <= len(f)
    again = Curve.from_json(curve.to_json())
    assert np.array_equal(again.n_faces, curve.n_faces)
    assert curve.to_csv().splitlines()[0] == "eps_max,n_faces,n_vertices"
    if workers == 1:
        c = choose_eps_max("curve", vertices=v, faces=f, d_n=d_n, frozen=border, eps_values=eps,
                           workers=1, plot_path=tmp_path / "curve.png")
        assert c.strategy == "curve" and c.value in eps and c.curve is not None
        assert (tmp_path / "curve.png").stat().st_size > 1000
        plot_curve(curve, None, tmp_path / "bare.png")


def test_choose_eps_max_dispatch():
    assert choose_eps_max("0.25").value == 0.25
    assert choose_eps_max(0.5).strategy == "value"
    none = choose_eps_max("none")
    assert none.skip and none.value == 0.0
    assert choose_eps_max("sigma-h", sigma_h_value=0.1).value == 0.1
    v, f = _square_with_centre(0.2)
    assert choose_eps_max("lr-irregularity", lr_vertices=v, lr_faces=f).value == pytest.approx(0.2)
    with pytest.raises(InputError, match="unknown"):
        choose_eps_max("banana")
    with pytest.raises(InputError):
        choose_eps_max("sigma-h")
    with pytest.raises(InputError):
        choose_eps_max("-1")
    assert isinstance(choose_eps_max("1e-3"), EpsChoice)
    json.loads(Curve(np.array([0.0]), np.array([1]), np.array([3])).to_json())


# --- the paper's two critical cases (§3.4.1.3) ------------------------------------------------


def _grid_tin(z: np.ndarray, spacing: float = 1.0):
    """A regular-grid LR TIN (two triangles per cell, CCW) over the height grid z."""
    ny, nx = z.shape
    x, y = np.meshgrid(np.arange(nx) * spacing, np.arange(ny) * spacing)
    v = np.c_[x.ravel(), y.ravel(), np.asarray(z, float).ravel()]
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return v, np.concatenate([np.c_[a, b, c], np.c_[a, c, d]]).astype(np.int64)


def _check_first_positive(v, f, c):
    """eps_DP^r is the first positive single-removal error once the zero-error vertices are out:
    below it nothing more goes, at it something does (the removal simplifier, exact test)."""
    n = len(v)
    zero = simplify(v, f, np.zeros(n), np.zeros(n, bool), method="removal")
    assert zero.removed == c.details["zero_error_vertices_removed"] > 0
    below = simplify(v, f, np.full(n, c.value * (1 - 1e-6)), np.zeros(n, bool), method="removal")
    above = simplify(v, f, np.full(n, c.value * (1 + 1e-9)), np.zeros(n, bool), method="removal")
    assert below.removed == zero.removed
    assert above.removed > zero.removed


def test_lr_irregularity_on_an_integer_height_grid_with_flat_patches():
    rng = np.random.default_rng(7)
    z = np.round(rng.normal(size=(14, 14)).cumsum(axis=1) * 0.6)  # integer heights, many flat runs
    z[3:8, 4:10] = 5.0  # a flat patch
    v, f = _grid_tin(z, 10.0)
    c = lr_irregularity(v, f)
    assert c.details["eps_dp_r_before"] == 0.0
    assert c.value > 0 and c.details["eps_dp_r"] == c.value
    assert "oversampled" in c.reason and "redundant" in c.reason
    _check_first_positive(v, f, c)


def test_lr_irregularity_on_the_st_helens_dem_quantisation():
    from collar.samples import shared_data_dir

    folder = shared_data_dir()
    if folder is None or not (folder / "dem_sthelens_30m.npz").exists():
        pytest.skip("../shared/data/dem_sthelens_30m.npz is absent")
    d = np.load(folder / "dem_sthelens_30m.npz")
    z = d["z"][100:130, 100:130]  # a nodata-free patch; heights are whole metres
    assert np.isfinite(z).all() and np.all(z == np.round(z))
    v, f = _grid_tin(z, 30.0)
    c = lr_irregularity(v, f)
    assert c.value > 0
    _check_first_positive(v, f, c)


def test_lr_irregularity_planar_lr_says_so_and_the_dispatcher_falls_back_to_the_curve():
    from collar.epsilon import LRPlanarError

    x, y = np.meshgrid(np.arange(6.0), np.arange(6.0))
    v, f = _grid_tin(0.3 * x - 0.2 * y + 4.0)
    with pytest.raises(LRPlanarError, match="one plane"):
        lr_irregularity(v, f)
    sv, sf, d_n, border = _collar()
    c = choose_eps_max("lr-irregularity", lr_vertices=v, lr_faces=f, vertices=sv, faces=sf, d_n=d_n,
                       frozen=border, eps_values=np.linspace(0, 0.3, 7))
    assert c.strategy == "curve" and c.details["fallback_from"] == "lr-irregularity"
    assert "one plane" in c.reason and "fell back to the curve" in c.reason and c.curve is not None


def test_lr_irregularity_zone_c_inside_one_lr_triangle_widens_to_the_ring():
    rng = np.random.default_rng(3)
    xy, ring_f = jittered_grid(6, 6, rng)
    ring_v = np.c_[xy, rng.normal(size=len(xy))]
    one = ring_f[len(ring_f) // 2 : len(ring_f) // 2 + 1]  # the one LR triangle zone C lies in
    with pytest.raises(InputError, match="no interior vertex"):
        lr_irregularity(ring_v, one)
    c = lr_irregularity(ring_v, one, ring_vertices=ring_v, ring_faces=ring_f)
    assert c.details["widened_to_lr_ring"] is True and c.details["imported_faces"] == 1
    assert c.details["ring_faces"] == len(ring_f)
    assert c.value == pytest.approx(lr_irregularity(ring_v, ring_f).value)
    assert "ring" in c.reason


def test_strategies_have_one_definition():
    """CLI choices and the SQL validation are the list of collar.eps_strategies."""
    import re
    from pathlib import Path

    from collar.cli import cli
    from collar.eps_strategies import STRATEGIES

    opt = next(p for p in cli.commands["run"].params if p.name == "eps_strategy")
    assert tuple(opt.type.choices) == STRATEGIES
    root = Path(__file__).resolve().parents[2]
    sql = "\n".join(p.read_text() for p in root.rglob("build_transition.sql") if ".venv" not in p.parts)
    m = re.search(r"eps_strategy NOT IN \(([^)]*)\)", sql)
    assert m, "build_transition.sql no longer validates eps_strategy with NOT IN (...)"
    assert tuple(x.strip().strip("'") for x in m.group(1).split(",")) == STRATEGIES
