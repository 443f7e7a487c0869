"""integrate(): one mesh with shared seams, on a hand-built toy case (no database, no real data).

The toy: an LR grid (10 m) of an analytic surface, an HR grid (0.75 m) of a bumpier surface with an
offset and a pit in the middle, the outer border = HR boundary, and a transition surface built here
by hand with ``triangle`` over region R (the LR faces touching the HR square) minus the pit,
blended with straight-line d_n (exact for these concentric squares) and the spline of eq. 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import triangle

from collar.errors import MeshError
from collar.integrate import PART_COLOURS, integrate
from collar.locate import PlanLocator
from collar.mesh import ORIGIN_CROSSING, ORIGIN_HR, ORIGIN_LR, TriMesh, boundary_edges, edges_of
from collar.quality import INVARIANTS, run_checks
from collar_testing.cases import loops_from_edges
from collar_testing.dem import grid_faces

X0, Y0 = 500000.0, 5000000.0  # georeferenced, to exercise the local-origin handling
LR_H, HR_H, HR_HALF, LR_HALF = 10.0, 0.75, 15.0, 60.0


def f_lr(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 100.0 + 0.05 * (x - X0) + 0.02 * (y - Y0) + 0.8 * np.sin((x - X0) / 23.0)


def f_hr(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return f_lr(x, y) + 0.25 + 0.004 * (x - X0) + 0.5 * np.sin((x - X0) / 1.7) * np.cos((y - Y0) / 2.1)


def spline(d: np.ndarray) -> np.ndarray:
    """Eq. 3 of the paper."""
    return np.where(d <= 0.5, 2 * d**2, -2 * d**2 + 4 * d - 1)


def grid_mesh(half: float, h: float, fz) -> TriMesh:
    n = int(round(2 * half / h))
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1))
    x = X0 - half + i.ravel() * h
    y = Y0 - half + j.ravel() * h
    return TriMesh(np.c_[x, y, fz(x, y)], grid_faces(n, n))


@dataclass
class Toy:
    lr: TriMesh
    hr: TriMesh
    lr_keep_face: np.ndarray
    hr_object_face: np.ndarray
    xyz: np.ndarray
    faces: np.ndarray
    origin: np.ndarray
    source: np.ndarray
    d_n: np.ndarray
    inner_loop: np.ndarray
    outer_xy: np.ndarray


def build_toy(pit_half: float = 5.0) -> Toy:
    lr = grid_mesh(LR_HALF, LR_H, f_lr)
    hr = grid_mesh(HR_HALF, HR_H, f_hr)
    n = int(round(2 * HR_HALF / HR_H))
    # object: cells with centre inside |u|,|v| < pit_half; a pit 2 m deep
    cc = (np.arange(n) + 0.5) * HR_H - HR_HALF
    cu, cv = np.meshgrid(cc, cc)
    obj = np.repeat(((np.abs(cu) < pit_half) & (np.abs(cv) < pit_half)).ravel(), 2)
    inner = loops_from_edges(boundary_edges(hr.faces[obj]))[0]
    in_obj = np.zeros(hr.n_vertices, bool)
    in_obj[hr.faces[obj].ravel()] = True
    in_obj[inner] = False
    hr.vertices[in_obj, 2] -= 2.0
    ih = np.abs(hr.vertices[inner, :2] - [X0, Y0]).max()  # inner square half size

    # zone B: LR faces whose closed plan bbox misses the HR square
    tri = lr.vertices[lr.faces]
    lo, hi = tri[:, :, :2].min(1) - [X0, Y0], tri[:, :, :2].max(1) - [X0, Y0]
    touch = (hi >= -HR_HALF).all(1) & (lo <= HR_HALF).all(1)
    keep = ~touch

    # points: HR collar vertices (incl. both loops)
    collar = np.zeros(hr.n_vertices, bool)
    collar[hr.faces[~obj].ravel()] = True
    hr_idx = np.flatnonzero(collar)
    # LR vertices of R strictly outside the HR square
    lr_used = np.zeros(lr.n_vertices, bool)
    lr_used[lr.faces[touch].ravel()] = True
    rel = np.abs(lr.vertices[:, :2] - [X0, Y0]).max(1)
    lr_idx = np.flatnonzero(lr_used & (rel > HR_HALF + 1e-9))
    # crossings of R's LR edges with the outer square, unless on an HR vertex
    e = np.unique(np.sort(edges_of(lr.faces[touch]), axis=1), axis=0)
    cross = []
    for a, b in e:
        pa, pb = lr.vertices[a], lr.vertices[b]
        for axis in (0, 1):
            for s in (-HR_HALF, HR_HALF):
                ta, tb = pa[axis] - (X0, Y0)[axis] - s, pb[axis] - (X0, Y0)[axis] - s
                if ta * tb < 0:
                    t = ta / (ta - tb)
                    p = pa + t * (pb - pa)
                    if np.abs(p[:2] - [X0, Y0]).max() <= HR_HALF + 1e-9:
                        cross.append(p)
    cross = np.array(cross)
    hr_boundary_xy = hr.vertices[hr_idx, :2]
    dist = np.min(np.linalg.norm(cross[:, None, :2] - hr_boundary_xy[None], axis=2), axis=1)
    cross = cross[dist > 1e-3]
    cross = cross[np.unique(np.round(cross[:, :2], 6), axis=0, return_index=True)[1]]

    xyz = np.concatenate([hr.vertices[hr_idx], lr.vertices[lr_idx], cross])
    origin = np.concatenate([np.full(len(hr_idx), ORIGIN_HR), np.full(len(lr_idx), ORIGIN_LR),
                             np.full(len(cross), ORIGIN_CROSSING)]).astype(np.uint8)
    source = np.concatenate([hr_idx, lr_idx, np.full(len(cross), -1)]).astype(np.int64)
    local = xyz[:, :2] - [X0, Y0]
    # segments: inner loop, outer square (split at crossings), R boundary, LR pieces outside
    pos = {int(v): k for k, v in enumerate(hr_idx)}
    segs = [(pos[a], pos[b]) for a, b in zip(inner, np.roll(inner, -1))]
    on_outer = np.flatnonzero(np.isclose(np.abs(local).max(1), HR_HALF) & (origin != ORIGIN_LR))
    ang = np.arctan2(local[on_outer, 1], local[on_outer, 0])
    ring = on_outer[np.argsort(ang)]
    segs += list(zip(ring, np.roll(ring, -1)))
    lpos = {int(v): len(hr_idx) + k for k, v in enumerate(lr_idx)}
    for a, b in e:
        if a in lpos and b in lpos:
            segs.append((lpos[a], lpos[b]))
        elif a in lpos or b in lpos:
            out_v = a if a in lpos else b
            other = b if out_v == a else a
            pa, pb = lr.vertices[out_v, :2], lr.vertices[other, :2]
            # the crossing (or HR vertex) on this edge
            d = local - (pa - [X0, Y0])
            u = (pb - pa) / np.linalg.norm(pb - pa)
            along = d @ u
            perp = np.abs(d[:, 0] * u[1] - d[:, 1] * u[0])
            cand = np.flatnonzero((perp < 1e-6) & (along > 1e-9) & (np.abs(local).max(1) >= HR_HALF - 1e-9))
            k = cand[np.argmin(along[cand])]
            segs.append((lpos[out_v], int(k)))
    segs = np.unique(np.sort(np.array(segs), axis=1), axis=0)
    t = triangle.triangulate({"vertices": local, "segments": segs, "holes": [[0.0, 0.0]]}, "pQ")
    assert len(t["vertices"]) == len(local), "Triangle added Steiner points"
    faces = t["triangles"].astype(np.int64)

    # heights: eq. 1 with straight-line d_n (exact for concentric squares)
    lr_loc = PlanLocator(lr.vertices, lr.faces)
    z_low = lr_loc.z(xyz[:, :2])
    cheb = np.abs(local).max(1)
    d_in = np.linalg.norm(np.maximum(np.abs(local) - ih, 0), axis=1)
    d_out = np.maximum(HR_HALF - cheb, 0)
    d_n = np.where(origin == ORIGIN_HR, d_out / np.maximum(d_out + d_in, 1e-300), 0.0)
    d_n[np.isin(source, inner) & (origin == ORIGIN_HR)] = 1.0
    z = z_low + spline(d_n) * (xyz[:, 2] - z_low)
    z = np.where(d_n >= 1.0, xyz[:, 2], z)  # HR z kept exactly on the inner border
    z = np.where(d_n <= 0.0, z_low, z)
    z[origin == ORIGIN_LR] = lr.vertices[lr_idx, 2]  # LR vertices keep LR z exactly
    xyz = np.c_[xyz[:, :2], z]
    outer_xy = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * HR_HALF + [X0, Y0]
    return Toy(lr, hr, keep, obj, xyz, faces, origin, source, d_n, inner, outer_xy)


@pytest.fixture(scope="module")
def toy() -> Toy:
    return build_toy()


def do_integrate(t: Toy, xyz: np.ndarray | None = None, origin: np.ndarray | None = None) -> TriMesh:
    return integrate(t.lr, t.lr_keep_face, t.hr, t.hr_object_face, t.xyz if xyz is None else xyz, t.faces,
                     t.origin if origin is None else origin, t.source)


def test_toy_transition_is_sane(toy: Toy) -> None:
    from collar.mesh import signed_area_2d

    assert (signed_area_2d(toy.xyz, toy.faces) > 0).all()
    assert toy.lr_keep_face.sum() == toy.lr.n_faces - 32  # 4 x 4 LR cells touch the HR square


def test_integrate_shares_seam_vertices(toy: Toy) -> None:
    m = do_integrate(toy)
    # one vertex per position: the seams are shared, not duplicated
    assert len(np.unique(m.vertices, axis=0)) == m.n_vertices
    part = m.face_data["part"]
    assert part.dtype == np.uint8 and set(np.unique(part)) == {0, 1, 2}
    n_b = toy.lr_keep_face.sum()
    n_a = toy.hr_object_face.sum()
    assert (part[:n_b] == 0).all() and (part[-n_a:] == 2).all()
    # inner loop vertices are used by both the transition and the HR object faces
    vt = np.unique(m.faces[part == 1])
    va = np.unique(m.faces[part == 2])
    vb = np.unique(m.faces[part == 0])
    assert len(np.intersect1d(vt, va)) == len(toy.inner_loop)
    # the R boundary: 16 LR edges around the 4 x 4 removed cells -> 16 shared LR vertices
    assert len(np.intersect1d(vt, vb)) == 16
    assert len(np.intersect1d(va, vb)) == 0
    # colours
    for code in range(3):
        rgb = np.c_[m.face_data["red"], m.face_data["green"], m.face_data["blue"]][part == code]
        assert (rgb == PART_COLOURS[code]).all()
    # paper's colours: LR green, transition blue, HR yellow
    assert PART_COLOURS[0, 1] > PART_COLOURS[0, [0, 2]].max()
    assert PART_COLOURS[1, 2] > PART_COLOURS[1, :2].max()
    assert PART_COLOURS[2, :2].min() > 2 * PART_COLOURS[2, 2]
    # no unreferenced vertex
    assert len(np.unique(m.faces)) == m.n_vertices


def test_integrated_toy_passes_all_checks(toy: Toy) -> None:
    m = do_integrate(toy)
    res = run_checks(m, lr=toy.lr, lr_keep_face=toy.lr_keep_face, hr=toy.hr, hr_object_face=toy.hr_object_face,
                     transition_xyz=toy.xyz, transition_faces=toy.faces, n_inner_borders=1,
                     outer_border_xy=toy.outer_xy, d_n=toy.d_n)
    failed = [r for r in res if r["passed"] is not True and r["name"] not in ("density_grows_outward", "eps_bound")]
    assert not failed, failed
    # unsimplified: density and eps_bound do not apply (uniform HR triangles, nothing removed)
    by_name = {r["name"]: r for r in res}
    for name in ("density_grows_outward", "eps_bound"):
        assert by_name[name]["passed"] is None and by_name[name]["status"] == "not applicable"
    assert {r["kind"] for r in res if r["name"] in INVARIANTS} == {"invariant"}
    import json

    json.dumps(res)  # report-ready


def test_integrate_raises_on_a_moved_inner_seam_vertex(toy: Toy) -> None:
    xyz = toy.xyz.copy()
    k = int(np.flatnonzero(np.isin(toy.source, toy.inner_loop) & (toy.origin == ORIGIN_HR))[0])
    xyz[k, 2] += 1e-6
    with pytest.raises(MeshError, match="crack"):
        do_integrate(toy, xyz=xyz)


def test_integrate_raises_on_a_moved_lr_seam_vertex(toy: Toy) -> None:
    xyz = toy.xyz.copy()
    k = int(np.flatnonzero(toy.origin == ORIGIN_LR)[0])
    xyz[k, 0] += 1e-7
    with pytest.raises(MeshError, match="zone B"):
        do_integrate(toy, xyz=xyz)


def test_integrate_rejects_bad_arrays(toy: Toy) -> None:
    with pytest.raises(MeshError):
        integrate(toy.lr, toy.lr_keep_face[:-1], toy.hr, toy.hr_object_face, toy.xyz, toy.faces, toy.origin, toy.source)
    src = toy.source.copy()
    src[0] = toy.hr.n_vertices
    with pytest.raises(MeshError):
        integrate(toy.lr, toy.lr_keep_face, toy.hr, toy.hr_object_face, toy.xyz, toy.faces, toy.origin, src)


def test_integrate_bundled_sample_parts_only() -> None:
    """Zone B + zone A alone (no transition): sizes and parts add up on the real fixture."""
    from collar.samples import load_bundled_sample

    case = load_bundled_sample()
    keep = np.ones(case.lr.n_faces, bool)
    m = integrate(case.lr, keep, case.hr, case.hr_object_face, np.zeros((0, 3)), np.zeros((0, 3), int),
                  np.zeros(0, np.uint8), np.zeros(0, np.int64))
    assert m.n_faces == case.lr.n_faces + int(case.hr_object_face.sum())
    assert (m.vertices[: case.lr.n_vertices] == case.lr.vertices).all()


@pytest.mark.parametrize("compiled", [False, True], ids=["numpy", "kernels"])
@pytest.mark.parametrize("max_runs", [0, 10**6], ids=["gathered", "slices"])
def test_streamed_ply_is_the_assembled_mesh_byte_for_byte(toy: Toy, tmp_path, monkeypatch, max_runs: int,
                                                          compiled: bool) -> None:
    """The streamed export (chunks and record buffers smaller than every part; zone B's vertices
    gathered, or written as slices of the LR's; marking and corners by numpy or by the compiled
    kernels) writes what write_ply writes for the assembled mesh (without its vertex parts, as
    collar run exports it)."""
    import collar.integrate as integ
    import collar.jit
    import collar.ply as ply
    from collar.integrate import plan_integration
    from collar.ply import read_ply, write_ply

    monkeypatch.setattr(integ, "CHUNK", 7)
    monkeypatch.setattr(integ, "MAX_RUNS", max_runs)
    monkeypatch.setattr(ply, "STREAM_CHUNK", 5)
    monkeypatch.setattr(integ, "COMPILED_FROM", 0 if compiled else 10**9)
    monkeypatch.setattr(collar.jit, "COMPILED_FROM", 0 if compiled else 10**9)
    plan = plan_integration(toy.lr, toy.lr_keep_face, toy.hr, toy.hr_object_face, toy.xyz, toy.faces, toy.origin,
                            toy.source)
    m = plan.mesh()
    m.vertex_data.clear()
    write_ply(tmp_path / "a.ply", m, comments=["c"])
    plan.write_ply(tmp_path / "b.ply", comments=["c"])
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()
    back = read_ply(tmp_path / "b.ply")
    assert back.n_faces == toy.lr_keep_face.sum() + len(toy.faces) + toy.hr_object_face.sum()
    runs = np.flatnonzero(np.diff(np.r_[0, plan.map_b >= 0, 0]))
    assert 2 < len(runs) // 2  # zone B's vertices are several runs of the LR's: both paths matter


def test_streamed_ply_with_per_face_extras_is_write_plys(tmp_path, monkeypatch) -> None:
    """Blocks whose extras are (k,) arrays, beside a block of scalars, across record buffers
    smaller than a block: the bytes write_ply writes for the same faces and colours."""
    import collar.ply as ply
    from collar.ply import write_ply, write_ply_streamed

    monkeypatch.setattr(ply, "STREAM_CHUNK", 2)
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
    f = np.array([[0, 1, 2], [1, 3, 2], [0, 1, 3], [0, 3, 2], [2, 1, 0]])
    red = np.array([5, 6, 7, 8, 9], np.uint8)
    write_ply(tmp_path / "a.ply", TriMesh(v, f, face_data={"red": red}))
    write_ply_streamed(tmp_path / "b.ply", 4, [v[:1], v[1:]], 5, [(f[:3], None, (red[:3],)), (f[3:4], None, (8,)),
                                                                   (f[4:], None, (red[4:],))], [("red", "u1")])
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()


def test_streamed_ply_refuses_blocks_the_header_does_not_count(tmp_path) -> None:
    """Blocks that hold fewer faces than the header says: a MeshError, and no file left behind."""
    from collar.errors import MeshError
    from collar.ply import write_ply_streamed

    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    path = tmp_path / "short.ply"
    with pytest.raises(MeshError, match="held 3 vertices and 1 faces, the header says 3 and 2"):
        write_ply_streamed(path, 3, [v], 2, [(np.array([[0, 1, 2]]), None, (0,))], [("part", "u1")])
    assert not path.exists()


def test_window_mesh_keeps_the_collar_and_the_terrain_around_it(toy: Toy) -> None:
    """The pictures' part of the model: every transition and HR face, and exactly the LR faces
    whose plan box meets the window; coordinates those of the assembled model."""
    from collar.integrate import PART_LR, PART_TRANSITION, plan_integration

    plan = plan_integration(toy.lr, toy.lr_keep_face, toy.hr, toy.hr_object_face, toy.xyz, toy.faces, toy.origin,
                            toy.source)
    full = plan.mesh()
    everything = plan.window_mesh(np.array([-1e12, -1e12]), np.array([1e12, 1e12]))
    assert everything.n_faces == full.n_faces
    assert np.array_equal(everything.vertices[everything.faces], full.vertices[full.faces])
    lo, hi = np.array([X0 - 20.0, Y0 - 20.0]), np.array([X0 + 20.0, Y0 + 20.0])
    near = plan.window_mesh(lo, hi)
    part = near.face_data["part"]
    assert (part == PART_TRANSITION).sum() == len(toy.faces) and (part == 2).sum() == toy.hr_object_face.sum()
    tri = full.vertices[full.faces[full.face_data["part"] == PART_LR]]
    meets = ((tri[:, :, 0].max(1) >= lo[0]) & (tri[:, :, 0].min(1) <= hi[0]) & (tri[:, :, 1].max(1) >= lo[1])
             & (tri[:, :, 1].min(1) <= hi[1]))
    assert 0 < (part == PART_LR).sum() == meets.sum() < len(tri)
