"""An HR model's mesh problems in ``hr_model.mesh_problems``: written at load, read by a build.

The load reports the defects it accepts (duplicate vertices, unreferenced vertices, non-manifold
edges, faces against the majority in plan) and stores where each one is, so that
``model.build_transition`` can refuse those lying in its collar (SQLSTATE CL032,
sql/mesh_problems.sql) while the same defect in the far HR or inside the object stays a report.
"""

from __future__ import annotations

import psycopg

from collar.mesh import ProblemSites

# one INSERT per kind: the ids travel as two int4 arrays, the plan geometry is built from the
# model's own rows (the partitions are attached by then), so coordinates are never sent twice
_VERTEX_ROWS = """
INSERT INTO hr_model.mesh_problems (model_id, kind, element_id, other_id, geom)
SELECT %(m)s, %(kind)s, u.a, u.b, ST_SetSRID(ST_MakePoint(p.x, p.y), %(srid)s)
  FROM unnest(%(a)s::int4[], %(b)s::int4[]) AS u(a, b)
  JOIN hr_model.points p ON p.model_id = %(m)s AND p.vertex_id = u.a
"""
_EDGE_ROWS = """
INSERT INTO hr_model.mesh_problems (model_id, kind, element_id, other_id, geom)
SELECT %(m)s, %(kind)s, u.a, u.b, ST_SetSRID(ST_MakeLine(ST_MakePoint(p.x, p.y), ST_MakePoint(q.x, q.y)), %(srid)s)
  FROM unnest(%(a)s::int4[], %(b)s::int4[]) AS u(a, b)
  JOIN hr_model.points p ON p.model_id = %(m)s AND p.vertex_id = u.a
  JOIN hr_model.points q ON q.model_id = %(m)s AND q.vertex_id = u.b
"""
_FACE_ROWS = """
INSERT INTO hr_model.mesh_problems (model_id, kind, element_id, other_id, geom)
SELECT %(m)s, %(kind)s, u.a, u.b, ST_Force2D(f.geom)
  FROM unnest(%(a)s::int4[], %(b)s::int4[]) AS u(a, b)
  JOIN hr_model.faces f ON f.model_id = %(m)s AND f.face_id = u.a
"""


def store_mesh_problems(conn: psycopg.Connection, model_id: int, srid: int, sites: ProblemSites) -> int:
    """Insert the located problems of HR model ``model_id`` (inside the load's transaction);
    returns the number of rows. Nothing is written for a clean mesh (the common case)."""
    rows = [
        (_VERTEX_ROWS, "duplicate_vertex", sites.duplicate_vertices[:, 0], sites.duplicate_vertices[:, 1]),
        (_VERTEX_ROWS, "unreferenced_vertex", sites.unreferenced_vertices, None),
        (_EDGE_ROWS, "non_manifold_edge", sites.non_manifold_edges[:, 0], sites.non_manifold_edges[:, 1]),
        (_FACE_ROWS, "face_against_majority", sites.faces_against_majority, None),
    ]
    n = 0
    for query, kind, a, b in rows:
        if not len(a):
            continue
        other = [-1] * len(a) if b is None else b.tolist()
        cur = conn.execute(query, {"m": model_id, "kind": kind, "srid": srid, "a": a.tolist(), "b": other})
        n += cur.rowcount
    return n
