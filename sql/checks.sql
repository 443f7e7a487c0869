-- Input checks shared by loaders and the SQL API.
-- SQLSTATE catalogue (class CL = collar): see docs/errors.md
--   CL001 unknown SRID             (partition CHECK constraints pin each model's SRID)
--   CL010 model not found          CL011 HR and LR SRIDs differ

-- The SRID check of a registry row, callable before the row exists: collar load asks it before
-- its COPY (the row itself is inserted only when the loaded model is published).
CREATE OR REPLACE FUNCTION model._require_srid(p_srid integer, p_name text) RETURNS void
LANGUAGE plpgsql STABLE AS $$
BEGIN
  IF p_srid <> 0 AND NOT EXISTS (SELECT 1 FROM spatial_ref_sys WHERE srid = p_srid) THEN
    RAISE EXCEPTION 'unknown SRID % for model "%"', p_srid, p_name
      USING ERRCODE = 'CL001',
            DETAIL = format('SRID %s is not in spatial_ref_sys.', p_srid),
            HINT = 'Use an EPSG code PostGIS knows (e.g. 25832), 0 for local coordinates, or insert the CRS into spatial_ref_sys first.';
  END IF;
END $$;

CREATE OR REPLACE FUNCTION model._check_srid() RETURNS trigger
LANGUAGE plpgsql AS $$
BEGIN
  PERFORM model._require_srid(NEW.srid, NEW.name);
  RETURN NEW;
END $$;

DO $$
DECLARE s text;
BEGIN
  FOREACH s IN ARRAY ARRAY['hr_model', 'lr_model'] LOOP
    EXECUTE format('CREATE OR REPLACE TRIGGER models_check_srid BEFORE INSERT OR UPDATE OF srid ON %I.models
                    FOR EACH ROW EXECUTE FUNCTION model._check_srid()', s);
  END LOOP;
END $$;

-- Resolve a model name to its id, raising CL010 with a hint when it is missing.
CREATE OR REPLACE FUNCTION model._model_id(kind text, model_name text) RETURNS bigint
LANGUAGE plpgsql STABLE AS $$
DECLARE id bigint;
BEGIN
  IF kind NOT IN ('hr', 'lr') THEN
    RAISE EXCEPTION 'model kind must be hr or lr, got %', kind USING ERRCODE = '22023';
  END IF;
  EXECUTE format('SELECT model_id FROM %I.models WHERE name = $1', kind || '_model') INTO id USING model_name;
  IF id IS NULL AND kind = 'lr' AND model_name ~ '@[0-9]+$' THEN
    RETURN model._lr_version_model_id(model_name);  -- dtm@N: version N of dtm (sql/versions.sql)
  END IF;
  IF id IS NULL THEN
    RAISE EXCEPTION '% model "%" not found', upper(kind), model_name
      USING ERRCODE = 'CL010',
            DETAIL = format('No row in %s_model.models has name %L.', kind, model_name),
            HINT = format('Load it first: collar load %s FILE.ply --name %s', kind, model_name);
  END IF;
  RETURN id;
END $$;

-- Drop a model with its partitions (faster than a cascading DELETE of millions of rows).
-- History is not deleted by accident: a model with runs is refused (CL012, the run ids in
-- DETAIL) unless cascade => true, and never while one of its runs is queued or running (CL013).
-- The model row is locked first, so no run can be queued on it meanwhile, then its runs' rows,
-- so no worker can claim one meanwhile.
DROP FUNCTION IF EXISTS model.drop_model(text, text);
-- The runs of a model that forbid dropping it (CL013: queued or running, even with cascade; CL012:
-- any, without cascade), raised; else its runs' ids (NULL: none). drop_model asks it with lock
-- (the runs' rows locked, so no worker claims one meanwhile); collar load asks it without, before
-- its COPY, so a --replace that would be refused at the end is refused at once.
CREATE OR REPLACE FUNCTION model._runs_in_the_way(kind text, id bigint, model_name text, cascade boolean,
                                                  lock boolean DEFAULT false) RETURNS bigint[]
LANGUAGE plpgsql AS $$
DECLARE all_runs bigint[];
        active bigint[];
BEGIN
  EXECUTE format('SELECT array_agg(run_id ORDER BY run_id), array_agg(run_id ORDER BY run_id) FILTER (WHERE status IN (''queued'', ''running''))
                    FROM (SELECT run_id, status FROM model.runs WHERE %I = $1 ORDER BY run_id %s) r', kind || '_model_id',
                 CASE WHEN lock THEN 'FOR UPDATE' ELSE '' END)
    INTO all_runs, active USING id;
  IF active IS NOT NULL THEN
    RAISE EXCEPTION '% model "%" has % queued or running run(s): %', upper(kind), model_name, cardinality(active),
                    array_to_string(active, ', ')
      USING ERRCODE = 'CL013',
            DETAIL = 'A model cannot be replaced or dropped while a run on it is queued or running, with or without cascade.',
            HINT = format('Wait for the run(s), or cancel them first: SELECT model.cancel_run(%s);', active[1]);
  END IF;
  IF all_runs IS NOT NULL AND NOT cascade THEN
    RAISE EXCEPTION '% model "%" has % run(s) with results: %', upper(kind), model_name, cardinality(all_runs),
                    array_to_string(all_runs, ', ')
      USING ERRCODE = 'CL012',
            DETAIL = 'Replacing or dropping the model would delete these runs, their results and views.',
            HINT = format('To delete them with the model: collar load %s ... --replace --cascade, or SELECT model.drop_model(%L, %L, cascade => true);',
                          kind, kind, model_name);
  END IF;
  RETURN all_runs;
END $$;

CREATE OR REPLACE FUNCTION model.drop_model(kind text, model_name text, cascade boolean DEFAULT false) RETURNS void
LANGUAGE plpgsql AS $$
DECLARE id bigint := model._model_id(kind, model_name);
        s text := kind || '_model';
        all_runs bigint[];
BEGIN
  IF cascade IS NULL THEN
    RAISE EXCEPTION 'cascade must be true or false, not NULL' USING ERRCODE = '22004';
  END IF;
  -- the lock every load of this kind takes to attach (collar.db.meshes._LOAD_LOCK_CLASS):
  -- partitions are dropped and attached in one order
  PERFORM pg_advisory_xact_lock(25452, hashtext(kind || ':*'));  -- 25452 = 0x636C
  EXECUTE format('SELECT 1 FROM %I.models WHERE model_id = $1 FOR UPDATE', s) USING id;
  all_runs := model._runs_in_the_way(kind, id, model_name, cascade, lock => true);
  IF all_runs IS NOT NULL THEN
    DELETE FROM model.runs WHERE run_id = ANY (all_runs);  -- the trigger drops results and views
  END IF;
  EXECUTE format('DROP TABLE IF EXISTS %I.%I, %I.%I', s, 'points_m' || id, s, 'faces_m' || id);
  EXECUTE format('DELETE FROM %I.models WHERE model_id = $1', s) USING id;
END $$;
COMMENT ON FUNCTION model.drop_model(text, text, boolean) IS
  'Remove an HR (kind => ''hr'') or LR (kind => ''lr'') model, its points, faces and borders. A model with runs is refused (CL012) unless cascade => true deletes them too; never while a run on it is queued or running (CL013).';

-- Drop the tables of loads that died between their COPY and their publication (collar.db.meshes:
-- a load fills points_mN / faces_mN unattached and committed, indexes them on two connections,
-- then registers and attaches them in one transaction). A load in progress holds the session
-- advisory lock (25453, hashtext('<kind>:<model_id>')) from before its tables exist until they
-- are attached or dropped (25453 = 0x636D, collar.db.meshes.STAGE_LOCK_CLASS), so a table whose
-- lock is free, that is no partition and has no registry row, belongs to no live load.
CREATE OR REPLACE FUNCTION model.drop_abandoned_loads(kind text) RETURNS integer
LANGUAGE plpgsql SET client_min_messages = warning AS $$
DECLARE s text := kind || '_model'; t record; n integer := 0; registered boolean;
BEGIN
  IF kind NOT IN ('hr', 'lr') THEN
    RAISE EXCEPTION 'model kind must be hr or lr, got %', kind USING ERRCODE = '22023';
  END IF;
  FOR t IN SELECT c.relname, substring(c.relname FROM '_m([0-9]+)$')::bigint AS id
             FROM pg_class c
            WHERE c.relnamespace = s::regnamespace AND c.relkind = 'r' AND NOT c.relispartition
              AND c.relname ~ '^(points|faces)_m[0-9]+$'
            ORDER BY c.relname
  LOOP
    CONTINUE WHEN pg_try_advisory_xact_lock(25453, hashtext(kind || ':' || t.id)) IS NOT TRUE;
    EXECUTE format('SELECT EXISTS (SELECT 1 FROM %I.models WHERE model_id = $1)', s) INTO registered USING t.id;
    CONTINUE WHEN registered;
    EXECUTE format('DROP TABLE %I.%I', s, t.relname);
    n := n + 1;
  END LOOP;
  RETURN n;
END $$;
COMMENT ON FUNCTION model.drop_abandoned_loads(text) IS
  'Drop the unattached points_mN / faces_mN tables a killed collar load left behind (no registry row, no live load holding them); returns how many. Every load calls it first.';
