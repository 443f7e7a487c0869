"""The pictures and styles made for people and GIS clients, without a database."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from collar.gis.styles import MAX_FEATURES_ON_SCREEN, LayerFacts, min_scale, styles_for
from collar.integrate import PART_COLOURS
from collar.mesh import TriMesh
from collar.plots import RELIEF_GAP_RGB, relief_image
from collar.report_html import render


def _two_part_grid(step: float = 0.0, crack: bool = False) -> TriMesh:
    """A 10 x 10 m grid, west half LR, east half transition; ``step`` lifts the east half,
    ``crack`` gives the east half its own seam vertices (so the seam can open)."""
    n = 11
    xs, ys = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    base = np.column_stack([xs.ravel(), ys.ravel(), 0.05 * xs.ravel() + 0.03 * ys.ravel()])
    vid = np.arange(n * n).reshape(n, n)  # [row y, col x]
    verts = [base]
    east_ids = vid.copy()
    if crack:
        seam = base[vid[:, 5]].copy()
        east_ids[:, 5] = len(base) + np.arange(n)
        verts.append(seam)
    v = np.vstack(verts)
    v[east_ids[:, 5:].ravel(), 2] += step
    faces, part = [], []
    for r in range(n - 1):
        for c in range(n - 1):
            ids = east_ids if c >= 5 else vid
            a, b, d, e = ids[r, c], ids[r, c + 1], ids[r + 1, c], ids[r + 1, c + 1]
            faces += [(a, b, e), (a, e, d)]
            part += [1 if c >= 5 else 0] * 2
    p = np.array(part, dtype=np.uint8)
    rgb = PART_COLOURS[p]
    return TriMesh(v, np.array(faces), face_data={"part": p, "red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2]})


def _column_jump(img: np.ndarray) -> float:
    """The largest mean brightness change between neighbouring pixel columns (a N-S line)."""
    grey = img.astype(np.float64).mean(axis=2)
    h = grey.shape[0]
    return float(np.abs(np.diff(grey[h // 4: 3 * h // 4], axis=1)).mean(axis=0).max())


def _one_part(mesh: TriMesh) -> TriMesh:
    for k in ("part", "red", "green", "blue"):
        mesh.face_data[k] = np.full_like(mesh.face_data[k], mesh.face_data[k][0])
    return mesh


def test_relief_shows_a_height_step_as_a_line_and_a_seamless_model_as_none() -> None:
    window = (0.0, 0.0, 10.0, 10.0)
    seamless = relief_image(_two_part_grid(), width=400, window=window)
    assert not (np.abs(seamless.astype(int) - np.array(RELIEF_GAP_RGB)).sum(axis=2) == 0).any()
    assert _column_jump(relief_image(_one_part(_two_part_grid()), width=400, window=window)) < 3  # no line anywhere
    for step in (0.3, -0.3):  # a cliff lit by the sun or turned away from it
        stepped = relief_image(_one_part(_two_part_grid(step=step, crack=True)), width=400, window=window)
        assert _column_jump(stepped) > 15, step  # a line along the seam
    for part in (0, 1):  # both parts in their colours (shaded)
        tint = PART_COLOURS[part] / np.linalg.norm(PART_COLOURS[part])
        px = seamless.reshape(-1, 3).astype(float)
        cos = px @ tint / (np.linalg.norm(px, axis=1) + 1e-9)
        assert (cos > 0.99).mean() > 0.2


def test_relief_shows_a_gap_in_plan_in_magenta() -> None:
    mesh = _two_part_grid()
    drop = np.zeros(mesh.n_faces, dtype=bool)
    drop[[90, 91]] = True  # two faces in the middle of the grid
    holed = TriMesh(mesh.vertices, mesh.faces[~drop], face_data={k: v[~drop] for k, v in mesh.face_data.items()})
    img = relief_image(holed, width=400, window=(0.0, 0.0, 10.0, 10.0))
    assert (np.abs(img.astype(int) - np.array(RELIEF_GAP_RGB)).sum(axis=2) == 0).sum() > 500


def test_scale_limit_only_for_layers_too_big_to_draw_at_full_extent() -> None:
    assert min_scale(MAX_FEATURES_ON_SCREEN, 1e6) is None
    s = min_scale(2_000_000, 400.0 * 400.0)  # a 2 M-face HR scan over 400 m x 400 m
    assert s is not None and 100 <= s <= 1000
    density = 2_000_000 / 160_000.0
    assert density * 0.42 * 0.26 * s * s <= MAX_FEATURES_ON_SCREEN  # at the limit, at most that many on screen


@pytest.mark.parametrize("kind", ["integrated", "hr_faces", "lr_faces", "points", "borders", "transition_faces", "transition_points"])
def test_styles_are_well_formed_qml_with_one_default(kind: str) -> None:
    styles = styles_for(LayerFacts(kind, 5_000_000, 1e6, eps_max=0.05, dz_absmax=0.3))
    assert [s.default for s in styles].count(True) == 1
    for s in styles:
        root = ET.fromstring(s.qml.split("\n", 1)[1])
        assert root.tag == "qgis" and root.find("renderer-v2") is not None
        assert root.get("hasScaleBasedVisibilityFlag") == "1"  # 5 M features over 1 km²


def test_report_page_lists_checks_with_values_and_limits() -> None:
    page = render({"run_id": 7, "checks": [{"name": "seams_watertight", "passed": True, "value": 0, "limit": 0},
                                           {"name": "no_slivers", "passed": False, "value": 0.001, "limit": 0.01}],
                   "files": {"relief": "relief.png", "view": "view.png"}, "params": {"weight": "spline"}})
    assert "seams_watertight" in page and "FAIL" in page and "0.01" in page
    assert page.count("<img ") == 2 and 'src="relief.png"' in page
