-- Least-privilege roles (NOLOGIN groups: grant them to login roles, or connect with
-- options=-c role=collar_worker). Roles are cluster-wide, so a second database of the same
-- cluster finds them already there.
--   collar_reader  SELECT on models, borders, runs and every result relation, present and future
--   collar_writer  reader + load models and borders, queue, cancel and delete runs
--   collar_worker  reader + claim, heartbeat, write results
-- What crosses these lines (attaching partitions to tables the roles do not own, creating the
-- per-run views, dropping a model's or a run's tables) goes through SECURITY DEFINER functions
-- with a pinned search_path (sql/zz_privileges.sql, applied after every other SQL file).
DO $$
DECLARE r text;
BEGIN
  FOREACH r IN ARRAY ARRAY['collar_reader', 'collar_writer', 'collar_worker'] LOOP
    IF NOT EXISTS (SELECT 1 FROM pg_roles WHERE rolname = r) THEN
      EXECUTE format('CREATE ROLE %I NOLOGIN', r);
    END IF;
  END LOOP;
END $$;
GRANT collar_reader TO collar_writer, collar_worker;

-- future relations made by the owner of the schema (migrations, and the SECURITY DEFINER
-- functions, which run as that owner) are readable at once
ALTER DEFAULT PRIVILEGES IN SCHEMA model, hr_model, lr_model GRANT SELECT ON TABLES TO collar_reader;
