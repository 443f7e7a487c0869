-- The plain GiST on model.transition_faces.geom becomes an index of each run's partition instead
-- of a partitioned index of the parent (issue 7, the write of a run's results). A partitioned
-- index makes ATTACH PARTITION build it inside the writing transaction; per partition, the
-- worker builds it right after its commit with the layers' indexes (model.index_run_layers),
-- where `collar run` overlaps it with its export. Queries see the same indexes: a filter on
-- run_id prunes to the run's partition, which has its own.
--
-- Dropping a partitioned index drops its partitions' indexes too, so those are made again on
-- the partitions there are (same name as before; the sorted GiST build, as the writer made it).
DROP INDEX IF EXISTS model.transition_faces_geom_idx;
DO $$
DECLARE t record;
BEGIN
  FOR t IN SELECT c.relname FROM pg_inherits i JOIN pg_class c ON c.oid = i.inhrelid
            WHERE i.inhparent = 'model.transition_faces'::regclass LOOP
    EXECUTE format('CREATE INDEX IF NOT EXISTS %I ON model.%I USING gist (geom)', t.relname || '_geom_idx', t.relname);
  END LOOP;
END $$;
