-- The HR step-1 selections of a run (issue 7) as one partition per run, like the models' points
-- and faces: queueing a run (model.build_transition) creates model.run_hr_faces_r<id> and
-- model.run_hr_points_r<id> empty and attaches them; step 1 TRUNCATEs and fills them
-- (sql/zone_c.sql, sql/delta_z.sql). Under the embedded cluster's wal_level = minimal a table
-- truncated in the filling transaction is not WAL-logged row by row, and a partition written once needs no primary key maintained row by row:
-- inserting 1.74M collar rows into the shared, logged table with its (run_id, face_id) key was
-- 6.3 s of a 34.5 s step 1 at 1M HR vertices (bench/results.md). Deleting a run drops its
-- partitions (sql/runs.sql) instead of deleting millions of rows.
--
-- run_hr_faces loses its key: a partition holds one run, written in one statement per zone from
-- a single scan of the faces (face ids unique by construction), and every reader scans the run's
-- partition (the worker's fetch by zone, the apply, the integrated layer). run_hr_points keeps
-- it: the worker fetches the collar vertices in vertex order, and the key, built once over the
-- rows inserted in that order, gives them without a sort. Names and columns stay, so readers'
-- queries are unchanged. Rows of existing runs move into partitions of their run.
-- The run layer views that read these tables (model.run_<id>_integrated, sql/layers.sql) are
-- dropped first: a view follows its table through a rename, so it would hold the old table.
-- `collar db migrate` re-makes every finished run's layers over the new tables right after the
-- migrations (model.refresh_layers). A view of someone else's on these tables, or on a layer
-- view, makes this migration fail (and roll back) instead of being dropped with them.
DO $$
DECLARE views text;
BEGIN
  SELECT string_agg(DISTINCT c.oid::regclass::text, ', ') INTO views
    FROM pg_depend d JOIN pg_rewrite r ON r.oid = d.objid JOIN pg_class c ON c.oid = r.ev_class
   WHERE d.classid = 'pg_rewrite'::regclass
     AND d.refobjid IN ('model.run_hr_faces'::regclass, 'model.run_hr_points'::regclass)
     AND c.relkind = 'v' AND c.relnamespace = 'model'::regnamespace AND c.relname ~ '^run_[0-9]+_';
  IF views IS NOT NULL THEN
    EXECUTE 'DROP VIEW ' || views;
  END IF;
END $$;

ALTER TABLE model.run_hr_faces RENAME TO run_hr_faces_unpartitioned;
ALTER TABLE model.run_hr_points RENAME TO run_hr_points_unpartitioned;
ALTER INDEX model.run_hr_faces_pkey RENAME TO run_hr_faces_unpartitioned_pkey;
ALTER INDEX model.run_hr_points_pkey RENAME TO run_hr_points_unpartitioned_pkey;

CREATE TABLE model.run_hr_faces (
  run_id  bigint NOT NULL,
  face_id integer NOT NULL,
  zone    char(1) NOT NULL CONSTRAINT run_hr_faces_zone_check CHECK (zone IN ('A', 'C'))
) PARTITION BY LIST (run_id);
CREATE TABLE model.run_hr_points (
  run_id    bigint NOT NULL,
  vertex_id integer NOT NULL,
  z_low     float8,
  PRIMARY KEY (run_id, vertex_id)
) PARTITION BY LIST (run_id);

DO $$
DECLARE
  t text;
  id bigint;
BEGIN
  FOREACH t IN ARRAY ARRAY['run_hr_faces', 'run_hr_points'] LOOP
    FOR id IN EXECUTE format('SELECT DISTINCT run_id FROM model.%I ORDER BY 1', t || '_unpartitioned') LOOP
      EXECUTE format('CREATE TABLE model.%I (LIKE model.%I INCLUDING DEFAULTS INCLUDING CONSTRAINTS, CHECK (run_id = %s))',
                     t || '_r' || id, t, id);
      EXECUTE format('INSERT INTO model.%I SELECT * FROM model.%I WHERE run_id = %s ORDER BY 2',
                     t || '_r' || id, t || '_unpartitioned', id);
      EXECUTE format('ALTER TABLE model.%I ATTACH PARTITION model.%I FOR VALUES IN (%s)', t, t || '_r' || id, id);
      EXECUTE format('COMMENT ON TABLE model.%I IS %L', t || '_r' || id,
                     format('collar: storage of model.%s for run %s (step 1); query model.%s instead', t, id, t));
    END LOOP;
    EXECUTE format('DROP TABLE model.%I', t || '_unpartitioned');
  END LOOP;
END $$;
