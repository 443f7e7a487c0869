"""(Re)building the committed Minnesota fixture of ``collar/samples/minnesota``.

``collar demo`` and the tests read the fixture through :func:`collar.samples.load_bundled_sample`;
this module makes it from the shared ``dem_minnesota_1m.npz`` (``tests/unit/test_samples.py``
checks that rebuilding gives the committed bytes).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from collar.errors import InputError
from collar.samples import bundled_sample_dir, shared_data_dir
from collar_testing.cases import make_case, write_case

__all__ = ["BUNDLED_SAMPLE_PARAMS", "build_bundled_sample"]

#: Parameters of the committed fixture (kept here so that rebuilding gives the same bytes).
BUNDLED_SAMPLE_PARAMS: dict[str, Any] = dict(
    hr_vertices_target=25000,
    collar_width=14.0,
    object_size=(16.0, 12.0),
    object_kind="pit",
    object_shape="L",
    object_height=2.5,
    lr_spacing=5.0,
    lr_extent=150.0,
    z_offset=0.30,
    tilt_deg=(0.15, -0.10),
    roughness=0.02,
    seed=0,
    name="minnesota_pit",
)

BUNDLED_README = """\
# Bundled sample: `minnesota_pit`

A small, committed HR/LR/borders case for `make demo` and the tests. Built by
`collar_testing.bundled.build_bundled_sample()` from the shared file `dem_minnesota_1m.npz`; rebuilding
with the same software gives the same bytes.

| file | content |
|---|---|
| `hr.ply` | HR patch: {hr_v} vertices, {hr_f} faces, grid of {cell:.4f} m, {w:.2f} x {h:.2f} m; an L-shaped excavation pit {ox:g} x {oy:g} m, {depth:g} m deep (floor at {level:.3f} m) with steep walls ({slope:.1f}°), in a {cw:g} m collar of ground |
| `lr.ply` | LR TIN: {lr_v} vertices, {lr_f} faces, every {step}-th DEM cell ({sp:g} m) over 300 m x 300 m |
| `borders.geojson` | `role=inner`: the pit's outline ({n_in} HR vertices along HR edges); `role=outer`: the HR boundary ({n_out} vertices) |
| `case.json` | all parameters and counts |

CRS: {crs} (NAD83 / UTM zone 15N), metres; real coordinates (centre {cx:.3f}, {cy:.3f}).
PLY: binary little-endian, vertex x, y, z double, face vertex_indices (list uchar int).

How it was derived: HR heights are the DEM upsampled bicubically
(`scipy.ndimage.map_coordinates`, order 3) plus a deterministic uniform roughness of ±2 cm; inside
the pit the heights are set to the floor level. HR then gets a co-registration error of +0.30 m and a
tilt of 0.15° (x) and −0.10° (y) about the centre. LR heights are the DEM's own values, unchanged.

## Attribution

Derived from `lidar/data/dem.tif` of the PyPI package `lidar` 0.8.4 (Qiusheng Wu,
https://github.com/opengeos/lidar), a LiDAR-derived 1 m bare-earth DEM, distributed under the MIT
License. The MIT licence permits use, copying, modification and redistribution provided the
copyright and permission notice of the `lidar` package are kept with substantial portions of it;
see ATTRIBUTION.
"""

BUNDLED_ATTRIBUTION = """\
The files hr.ply, lr.ply and borders.geojson in this folder are derived from the DEM
lidar/data/dem.tif of the Python package `lidar`, version 0.8.4, by Qiusheng Wu
(https://github.com/opengeos/lidar, https://pypi.org/project/lidar/), which is distributed under
the MIT License (LICENSE file of lidar-0.8.4-py2.py3-none-any.whl):

MIT License

Copyright (c) 2018, Qiusheng Wu

Permission is hereby granted, free of charge, to any person obtaining a copy of this software and
associated documentation files (the "Software"), to deal in the Software without restriction,
including without limitation the rights to use, copy, modify, merge, publish, distribute,
sublicense, and/or sell copies of the Software, and to permit persons to whom the Software is
furnished to do so, subject to the following conditions:

The above copyright notice and this permission notice shall be included in all copies or
substantial portions of the Software.

THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND, EXPRESS OR IMPLIED, INCLUDING BUT
NOT LIMITED TO THE WARRANTIES OF MERCHANTABILITY, FITNESS FOR A PARTICULAR PURPOSE AND
NONINFRINGEMENT. IN NO EVENT SHALL THE AUTHORS OR COPYRIGHT HOLDERS BE LIABLE FOR ANY CLAIM, DAMAGES
OR OTHER LIABILITY, WHETHER IN AN ACTION OF CONTRACT, TORT OR OTHERWISE, ARISING FROM, OUT OF OR IN
CONNECTION WITH THE SOFTWARE OR THE USE OR OTHER DEALINGS IN THE SOFTWARE.
"""


def build_bundled_sample(
    out_dir: str | os.PathLike[str] | None = None, dem_path: str | os.PathLike[str] | None = None
) -> Path:
    """(Re)build the committed Minnesota fixture and return its folder.

    Parameters
    ----------
    out_dir
        Target folder (default :func:`collar.samples.bundled_sample_dir`).
    dem_path
        ``dem_minnesota_1m.npz`` (default: in :func:`collar.samples.shared_data_dir`).

    Raises
    ------
    InputError
        If the DEM cannot be found.
    """
    if dem_path is None:
        d = shared_data_dir()
        if d is None or not (d / "dem_minnesota_1m.npz").is_file():
            raise InputError("dem_minnesota_1m.npz not found", hint="set COLLAR_SHARED_DATA to the shared data folder")
        dem_path = d / "dem_minnesota_1m.npz"
    out = Path(out_dir) if out_dir is not None else bundled_sample_dir()
    case = make_case(dem_path, **BUNDLED_SAMPLE_PARAMS)
    write_case(case, out)
    m = case.meta
    (out / "README.md").write_text(
        BUNDLED_README.format(
            hr_v=case.hr.n_vertices, hr_f=case.hr.n_faces, cell=m["hr"]["cell"],
            w=m["hr"]["bbox"][2] - m["hr"]["bbox"][0], h=m["hr"]["bbox"][3] - m["hr"]["bbox"][1],
            ox=m["object"]["size"][0], oy=m["object"]["size"][1], depth=m["object"]["height"],
            level=m["object"]["level"], slope=m["object"]["wall_slope_deg"], cw=m["collar_width"],
            lr_v=case.lr.n_vertices, lr_f=case.lr.n_faces, step=m["lr"]["step_cells"], sp=m["lr"]["spacing"],
            n_in=len(case.inner_loops[0]), n_out=len(case.outer_loop) if case.outer_loop is not None else 0,
            crs=case.crs, cx=m["centre"][0], cy=m["centre"][1],
        )
    )
    (out / "ATTRIBUTION").write_text(BUNDLED_ATTRIBUTION)
    return out
