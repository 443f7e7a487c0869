"""Issue 8 item 1 on real data, step 2 alone (no database): outside the outer border every
transition face is the LR surface, to 1e-9 x (plan extent + height range), whatever the
tolerance policy merged, dropped or kept apart.

The cases are built at test time from ../shared/data (the range scan is GPL-3 and is never
copied into the repository); see :mod:`collar_testing.exact`.
"""

from __future__ import annotations

import numpy as np
import pytest

from collar.tolerance import DEFAULT
from collar.triangulate import triangulate_transition
from collar_testing.exact import collar_input, make_cone_case, make_relief_case, outside_deviation
from collar_testing.shared import require_shared

RELIEF = [
    pytest.param(dict(window=(0.45, 1.0, 0.0, 0.5), seed=8), id="relief-corner"),
    pytest.param(dict(window=(0.0, 0.55, 0.45, 1.0), seed=1), id="relief-other-corner"),
    pytest.param(dict(seed=2, border_share=0.8), id="relief-whole-dense-border"),
]
CONE = [
    pytest.param(dict(seed=8), id="cone"),
    pytest.param(dict(seed=3, r_outer=60.0, r_inner=20.0, lr_every=3), id="cone-small-dense-lr"),
]


def _assert_exact(case) -> dict:
    mesh = triangulate_transition(collar_input(case), DEFAULT)
    dev, limit = outside_deviation(mesh, case)
    assert dev <= limit, (dev, limit)
    # the limit is the issue's: 1e-9 x (plan extent + height range) of R
    assert limit < 1e-8 * (np.ptp(mesh.xyz[:, :2], axis=0).max() + np.ptp(mesh.z_low))
    return mesh.stats


@pytest.mark.parametrize("kw", RELIEF)
def test_relief_with_jagged_border_is_exact_outside(kw: dict) -> None:
    case = make_relief_case(require_shared("scan_face000.ply"), **kw)
    stats = _assert_exact(case)
    # LR vertices within the merge distance of HR border vertices: merged inside, kept outside
    assert stats["lr_merged"] > 0 and stats["lr_kept_near_hr"] > 0 and stats["crossings"] > 0


@pytest.mark.parametrize("kw", CONE)
def test_lidar_tin_is_exact_outside(kw: dict) -> None:
    case = make_cone_case(require_shared("lidar_autzen.npz"), **kw)
    stats = _assert_exact(case)
    assert stats["lr_merged"] > 0 and stats["lr_dropped"] > 0
