-- Where an HR model's mesh problems are (issue 12): the load records every defect it reports
-- (collar.mesh.mesh_problem_sites) with its element ids and plan location, so a build can refuse
-- the ones in its collar (CL032, sql/mesh_problems.sql) and accept those in the far HR or inside
-- the object, and a user can find them in QGIS.
CREATE TABLE hr_model.mesh_problems (
  model_id   bigint NOT NULL REFERENCES hr_model.models (model_id) ON DELETE CASCADE,
  kind       text NOT NULL CHECK (kind IN ('duplicate_vertex', 'unreferenced_vertex', 'non_manifold_edge', 'face_against_majority')),
  element_id integer NOT NULL,
  other_id   integer NOT NULL DEFAULT -1,
  geom       geometry NOT NULL,
  PRIMARY KEY (model_id, kind, element_id, other_id)
);
CREATE INDEX mesh_problems_geom_idx ON hr_model.mesh_problems USING gist (geom);
COMMENT ON TABLE hr_model.mesh_problems IS
  'collar: defects of an HR mesh found at load (reported, loaded as is); a build refuses those in its collar (SQLSTATE CL032)';
COMMENT ON COLUMN hr_model.mesh_problems.model_id IS 'the HR model (hr_model.models)';
COMMENT ON COLUMN hr_model.mesh_problems.kind IS
  'duplicate_vertex (same x, y, z as other_id), unreferenced_vertex (in no face), non_manifold_edge (edge element_id-other_id in three or more faces), face_against_majority (faces the other way in plan: a fold or overlapping layer)';
COMMENT ON COLUMN hr_model.mesh_problems.element_id IS 'vertex_id (vertex kinds, first vertex of an edge) or face_id (face_against_majority)';
COMMENT ON COLUMN hr_model.mesh_problems.other_id IS 'the earlier vertex a duplicate repeats, the second vertex of an edge; -1 otherwise';
COMMENT ON COLUMN hr_model.mesh_problems.geom IS 'plan location in the model SRID: the vertex (point), the edge (line), the face (polygon)';
