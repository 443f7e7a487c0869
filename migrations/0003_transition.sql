-- Borders, runs, step-1 selections and results of the transition surface.

-- Triangle corners as plain columns: the point-in-triangle z lookup of step 1 is arithmetic
-- on these. LR faces, where every HR collar vertex is looked up, also get a GiST index on
-- PostgreSQL's own box type (measured 3x faster per lookup than the geometry index); HR faces
-- serve only the few LR vertices inside zone C, so they keep just the geometry index (a box
-- index cost 10 s of a 1M-vertex load).
DO $$
DECLARE s text;
BEGIN
  FOREACH s IN ARRAY ARRAY['hr_model', 'lr_model'] LOOP
    EXECUTE format($f$
      ALTER TABLE %1$I.faces
        ADD COLUMN ax float8, ADD COLUMN ay float8, ADD COLUMN az float8,
        ADD COLUMN bx float8, ADD COLUMN by float8, ADD COLUMN bz float8,
        ADD COLUMN cx float8, ADD COLUMN cy float8, ADD COLUMN cz float8;
      UPDATE %1$I.faces f SET ax = a.x, ay = a.y, az = a.z, bx = b.x, by = b.y, bz = b.z, cx = c.x, cy = c.y, cz = c.z
        FROM %1$I.points a, %1$I.points b, %1$I.points c
       WHERE a.model_id = f.model_id AND a.vertex_id = f.v1 AND b.model_id = f.model_id AND b.vertex_id = f.v2
         AND c.model_id = f.model_id AND c.vertex_id = f.v3;
    $f$, s);
  END LOOP;
END $$;

CREATE INDEX lr_model_faces_box_idx ON lr_model.faces USING gist (box(geom));

CREATE TABLE hr_model.borders (
  border_id  bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
  model_id   bigint NOT NULL REFERENCES hr_model.models (model_id) ON DELETE CASCADE,
  border_set text NOT NULL DEFAULT 'default',
  role       text NOT NULL CHECK (role IN ('inner', 'outer')),
  ordinal    integer NOT NULL DEFAULT 0,
  vertex_ids integer[] NOT NULL CHECK (cardinality(vertex_ids) >= 3),
  geom       geometry(LineStringZ) NOT NULL,
  source     text,
  created_at timestamptz NOT NULL DEFAULT now(),
  UNIQUE (model_id, border_set, role, ordinal)
);
CREATE INDEX hr_model_borders_geom_idx ON hr_model.borders USING gist (geom);
COMMENT ON TABLE hr_model.borders IS
  'collar: inner/outer borders of an HR model as closed loops of HR vertex ids (counter-clockwise); geom for QGIS';

CREATE TABLE model.runs (
  run_id       bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
  hr_model_id  bigint NOT NULL REFERENCES hr_model.models (model_id) ON DELETE CASCADE,
  lr_model_id  bigint NOT NULL REFERENCES lr_model.models (model_id) ON DELETE CASCADE,
  border_set   text NOT NULL,
  srid         integer NOT NULL,
  params       jsonb NOT NULL DEFAULT '{}',
  status       text NOT NULL DEFAULT 'queued'
               CHECK (status IN ('queued', 'running', 'done', 'failed', 'cancelled')),
  progress     real NOT NULL DEFAULT 0 CHECK (progress BETWEEN 0 AND 1),
  step         text,
  error        text,
  counts       jsonb NOT NULL DEFAULT '{}',
  timings      jsonb NOT NULL DEFAULT '{}',
  report       jsonb,
  worker       text,
  attempts     integer NOT NULL DEFAULT 0,
  created_at   timestamptz NOT NULL DEFAULT now(),
  started_at   timestamptz,
  finished_at  timestamptz,
  heartbeat_at timestamptz
);
CREATE INDEX runs_queued_idx ON model.runs (run_id) WHERE status = 'queued';
COMMENT ON TABLE model.runs IS 'collar: one row per transition run; workers claim queued rows with FOR UPDATE SKIP LOCKED';

-- Step 1 selections, per run (read by the worker). No foreign keys: a per-row check costs more
-- than the insert itself on million-row selections; sql/runs.sql deletes them with their run.
CREATE TABLE model.run_hr_faces (
  run_id  bigint NOT NULL,
  face_id integer NOT NULL,
  zone    char(1) NOT NULL CHECK (zone IN ('A', 'C')),
  PRIMARY KEY (run_id, face_id)
);
CREATE TABLE model.run_hr_points (
  run_id    bigint NOT NULL,
  vertex_id integer NOT NULL,
  z_low     float8,
  PRIMARY KEY (run_id, vertex_id)
);
CREATE TABLE model.run_lr_faces (
  run_id  bigint NOT NULL,
  face_id integer NOT NULL,
  zone    char(1) NOT NULL CHECK (zone IN ('A', 'C')),  -- C: imported for the transition; A: under the object, dropped
  PRIMARY KEY (run_id, face_id)
);
CREATE TABLE model.run_lr_points (
  run_id    bigint NOT NULL,
  vertex_id integer NOT NULL,
  in_zone_c boolean NOT NULL,
  z_high    float8,
  PRIMARY KEY (run_id, vertex_id)
);

-- Results: the transition surface, partitioned by run like the models. No foreign key to runs:
-- attaching a partition would then lock model.runs against every heartbeat and claim; the
-- partitions are dropped with their run (sql/runs.sql).
CREATE TABLE model.transition_points (
  run_id    bigint NOT NULL,
  vertex_id integer NOT NULL,
  x float8 NOT NULL, y float8 NOT NULL, z float8 NOT NULL,
  z_low float8, z_high float8, dz float8,
  d_n float8 NOT NULL, lambda float8 NOT NULL, eps float8,
  origin smallint NOT NULL CHECK (origin IN (0, 1, 2)),
  source_vertex_id integer,
  geom geometry(PointZ) NOT NULL,
  PRIMARY KEY (run_id, vertex_id)
) PARTITION BY LIST (run_id);
COMMENT ON COLUMN model.transition_points.origin IS '0 HR vertex, 1 LR vertex, 2 crossing of an LR edge with the outer border';
CREATE TABLE model.transition_faces (
  run_id  bigint NOT NULL,
  face_id integer NOT NULL,
  v1 integer NOT NULL, v2 integer NOT NULL, v3 integer NOT NULL,
  geom geometry(PolygonZ) NOT NULL,
  PRIMARY KEY (run_id, face_id)
) PARTITION BY LIST (run_id);
CREATE INDEX transition_faces_geom_idx ON model.transition_faces USING gist (geom);
