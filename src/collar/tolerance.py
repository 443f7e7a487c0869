"""The one tolerance policy of collar.

All distances are in the units of the data (normally metres). Tests use
``Tolerance(strict=True)``, which turns warnings about repaired input into errors.
"""

from __future__ import annotations

from dataclasses import dataclass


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
    strict : bool
        Raise instead of warn where input is repaired.
    """

    merge: float = 1e-3
    snap: float = 0.05
    on_segment: float = 1e-3
    height: float = 1e-4
    sliver_angle_deg: float = 1e-2
    strict: bool = False


DEFAULT = Tolerance()
STRICT = Tolerance(strict=True)
