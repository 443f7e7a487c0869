"""Report pictures at scale: beyond MAX_DRAWN_FACES the plan view and the d_n map are rasterised."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import collar.plots as plots
from collar.integrate import PART_COLOURS
from collar.mesh import TriMesh


def _disc_model(n_side: int = 120) -> TriMesh:
    """A georeferenced grid whose faces are LR / transition / HR by distance from the centre."""
    xs, ys = np.meshgrid(np.arange(n_side) * 0.5, np.arange(n_side) * 0.5)
    v = np.column_stack([500000.0 + xs.ravel(), 5820000.0 + ys.ravel(), np.full(n_side * n_side, 100.0)])
    idx = np.arange(n_side * n_side).reshape(n_side, n_side)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    mesh = TriMesh(v, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]))
    r = np.hypot(*(v[mesh.faces].mean(axis=1)[:, :2] - v[:, :2].mean(axis=0)).T)
    part = np.where(r < 8, 2, np.where(r < 16, 1, 0)).astype(np.uint8)
    rgb = PART_COLOURS[part]
    mesh.face_data.update(part=part, red=rgb[:, 0], green=rgb[:, 1], blue=rgb[:, 2])
    return mesh


def _has_colour(png: Path, rgb: np.ndarray, tol: float = 0.03) -> bool:
    import matplotlib.image

    img = matplotlib.image.imread(str(png))[..., :3]
    return bool((np.abs(img - rgb / 255.0).max(axis=2) < tol).any())


@pytest.mark.parametrize("limit", [10**9, 500])  # drawn as polygons / rasterised
def test_plan_view_shows_every_part(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, limit: int) -> None:
    monkeypatch.setattr(plots, "MAX_DRAWN_FACES", limit)
    mesh = _disc_model()
    out = tmp_path / "view.png"
    plots.plot_plan(mesh, out)
    for colour in PART_COLOURS:
        assert _has_colour(out, colour), colour


def test_d_n_map_rasterised_spans_the_colour_scale(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib

    monkeypatch.setattr(plots, "MAX_DRAWN_FACES", 500)
    mesh = _disc_model()
    d_n = np.clip(1 - np.hypot(*(mesh.vertices[:, :2] - mesh.vertices[:, :2].mean(axis=0)).T) / 30, 0, 1)
    out = tmp_path / "d_n.png"
    plots.plot_d_n(mesh.vertices, mesh.faces, d_n, out)
    cmap = matplotlib.colormaps["viridis"]
    for value in (0.0, 1.0):
        assert _has_colour(out, np.array(cmap(value)[:3]) * 255, tol=0.05), value


@pytest.mark.parametrize("fill_px", [0, 1, 2, 5])
def test_gap_fill_takes_the_nearest_filled_pixel_as_scipys_distance_transform(fill_px: int) -> None:
    """The compiled fill (no scipy.ndimage import) against the exact Euclidean distance
    transform it replaced: same pixels filled, each with the value of a pixel at the nearest
    distance (ties may pick another pixel at that distance, so distances are compared)."""
    from scipy import ndimage

    w, h = plots.RASTER_PIXELS
    rng = np.random.default_rng(fill_px)
    count = np.where(rng.random(w * h) < 0.02, rng.integers(1, 4, w * h), 0).astype(np.float64)
    count[: w * 40] = 0.0  # a band far from everything: stays NaN beyond fill_px
    sums = np.column_stack([count * rng.random(w * h), count * 2.0])
    got = plots.fill_gaps(sums, count, fill_px=fill_px)
    empty = (count == 0).reshape(h, w)
    dist, (ri, ci) = ndimage.distance_transform_edt(empty, return_indices=True)
    assert np.array_equal(np.isnan(got[..., 0]), dist > fill_px)
    ok = ~np.isnan(got[..., 0])
    filled = ~empty
    # the pixel whose value was taken is filled and at the nearest distance
    ys, xs = np.nonzero(ok)
    pick = rng.choice(len(ys), size=min(len(ys), 150), replace=False)
    mean0 = sums[:, 0].reshape(h, w) / np.maximum(count.reshape(h, w), 1)
    for y, x in zip(ys[pick], xs[pick]):
        match = filled & (mean0 == got[y, x, 0])
        yy, xx = np.nonzero(match)
        assert np.isclose(np.hypot(yy - y, xx - x).min(), dist[y, x])
    assert np.all(got[ok][:, 1] == 2.0)
    assert np.array_equal(got[filled], (sums / np.maximum(count, 1)[:, None]).reshape(h, w, 2)[filled])


def test_warm_up_draws_nothing_to_disk_and_the_pictures_still_draw(tmp_path: Path) -> None:
    """collar run warms the pictures up in a thread while it exports: the warm-up writes no file,
    and a picture drawn after it is a real PNG."""
    import threading

    from collar.plots import plot_density, warm_up

    cwd_before = set(Path.cwd().iterdir())
    t = threading.Thread(target=warm_up)
    t.start()
    t.join()
    assert set(Path.cwd().iterdir()) == cwd_before
    xyz = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    means = plot_density(xyz, faces, np.array([0.0, 0.3, 0.6, 1.0]), tmp_path / "density.png")
    assert (tmp_path / "density.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert np.nansum(means) > 0
