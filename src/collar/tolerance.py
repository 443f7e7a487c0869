"""The one tolerance policy of collar.

All distances are in the units of the data (normally metres). Tests use
``Tolerance(strict=True)``, which turns warnings about repaired input into errors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


@dataclass(frozen=True)
class Tolerance:
    """Distances and angles that decide when two things are "the same".

    Attributes
    ----------
    merge : float
        Points closer than this in plan are one point (HR wins over LR). Default 1 mm.
    snap : float
        A border vertex snaps to an HR vertex within this plan distance. Default 5 cm.
    on_segment : float
        A point this close to a segment's interior lies on it (the segment is split). Default 1 mm.
    height : float
        Heights agreeing to this are equal in checks. Default 0.1 mm.
    sliver_angle_deg : float
        Smallest interior angle a transition triangle may have in checks. Default 0.01°.
    exact_rel : float
        "Exactly on the LR surface" (outside the outer border) means within
        ``exact_rel × (plan extent of R + height range of R)``, see :meth:`exact_height`:
        1e-9, about 1 µm for a 1 km site, ~10⁴ ulps of float64 at 5·10⁶ m, so only rounding
        stays below it and any merge that bends the LR surface does not. Default 1e-9.
    strict : bool
        Raise instead of warn where input is repaired.
    """

    merge: float = 1e-3
    snap: float = 0.05
    on_segment: float = 1e-3
    height: float = 1e-4
    sliver_angle_deg: float = 1e-2
    exact_rel: float = 1e-9
    strict: bool = False

    def exact_height(self, xyz: np.ndarray) -> float:
        """Height that counts as zero for points (k, 3) spanning a region: the plan extent (the
        larger side of the bounding box) plus the height range, times ``exact_rel``."""
        import numpy as np

        p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        if len(p) == 0:
            return 0.0
        span = p.max(axis=0) - p.min(axis=0)
        return float(self.exact_rel * (max(span[0], span[1]) + span[2]))


DEFAULT = Tolerance()
STRICT = Tolerance(strict=True)
