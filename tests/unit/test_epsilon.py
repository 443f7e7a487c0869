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
from collar_testing.checker import annulus, ensure_blend_weight, jittered_grid

ensure_blend_weight()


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
    v, f = _square_with_centre(0.0)  # centre on the plane of its neighbours
    with pytest.raises(InputError, match="oversampled"):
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
    curve = simplification_curve(v, f, d_n, border, eps, workers=workers)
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
