"""The compiled part of :func:`collar.ply.write_ply_streamed`, in a module of its own so that
reading or writing a small PLY (``collar load``, ``collar export``) does not import numba
(~0.3 s); only the streamed writer of ``integrated.ply`` imports it."""

from __future__ import annotations

from collar.jit import njit

__all__ = ["gather_corners"]


@njit(cache=True)
def gather_corners(lookup, faces, out):  # pragma: no cover - compiled
    """``out[i, j] = lookup[faces[i, j]]``: a face record's corners straight from the lookup,
    into the (k, 3) corner column of the records (strided, unaligned), no temporary."""
    for i in range(faces.shape[0]):
        for j in range(3):
            out[i, j] = lookup[faces[i, j]]
