"""The database side of the terrain cache (:mod:`collar.terrain_cache`): the key of a terrain
version, and the cache write of a load from the arrays it holds."""

from __future__ import annotations

import logging

import numpy as np
import psycopg

from collar import terrain_cache
from collar.mesh import TriMesh
from collar.terrain_cache import TerrainArrays, TerrainKey

log = logging.getLogger(__name__)

#: the database's identity and the model row's load; loaded_at to the microsecond as text
#: (the registry's identity never hands out a model_id twice within a database, and a
#: database dropped and made again restarts it: its oid and the load's timestamp differ)
KEY_QUERY = """
SELECT (SELECT system_identifier::text FROM pg_control_system()), current_database(),
       (SELECT oid::bigint FROM pg_database WHERE datname = current_database()),
       m.name, to_char(m.loaded_at AT TIME ZONE 'UTC', 'YYYY-MM-DD"T"HH24:MI:SS.US"Z"')
  FROM lr_model.models m WHERE m.model_id = %s
"""


def terrain_key(conn: psycopg.Connection, model_id: int, version: int) -> TerrainKey | None:
    """The cache key of version ``version`` of LR model ``model_id``; None when the model is
    gone or the role may not read the cluster's identity (``pg_control_system``): no cache then."""
    try:
        with conn.transaction():
            row = conn.execute(KEY_QUERY, (model_id,)).fetchone()
    except psycopg.Error as exc:
        log.debug("terrain cache off: no key for LR model %s (%s)", model_id, exc)
        return None
    if row is None or row[0] is None:
        return None
    system_identifier, database, oid, name, loaded_at = row
    return TerrainKey(system_identifier=system_identifier, database=database, database_oid=int(oid),
                      model_id=int(model_id), model_name=name, loaded_at=loaded_at, version=int(version))


def cache_loaded_terrain(conn: psycopg.Connection, model_id: int, mesh: TriMesh) -> None:
    """After ``collar load lr`` committed: its version 1 into the terrain cache, from the mesh
    it loaded (vertex and face ids are the mesh's indices, as ``_copy_points``/``_copy_faces``
    wrote them: what :func:`collar.db.runs.fetch_lr_arrays` reads back, which a test checks),
    so the first ``collar run --lr-model`` already skips the database read. ~0.3-0.5 s of a
    10 M-face load (300 MB of .npy into the page cache)."""
    root = terrain_cache.cache_root()
    if root is None:
        return
    key = terrain_key(conn, model_id, 1)
    if key is None:
        return
    arrays = TerrainArrays(points=mesh.vertices, faces=mesh.faces,
                           vertex_ids=np.arange(mesh.n_vertices, dtype=np.int32),
                           face_ids=np.arange(mesh.n_faces, dtype=np.int32))
    terrain_cache.write(key, arrays, root)
