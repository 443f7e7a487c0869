-- Input checks shared by loaders and the SQL API.
-- SQLSTATE catalogue (class CL = collar): see docs/errors.md
--   CL001 unknown SRID             (partition CHECK constraints pin each model's SRID)
--   CL010 model not found          CL011 HR and LR SRIDs differ

CREATE OR REPLACE FUNCTION model._check_srid() RETURNS trigger
LANGUAGE plpgsql AS $$
BEGIN
  IF NEW.srid <> 0 AND NOT EXISTS (SELECT 1 FROM spatial_ref_sys WHERE srid = NEW.srid) THEN
    RAISE EXCEPTION 'unknown SRID % for model "%"', NEW.srid, NEW.name
      USING ERRCODE = 'CL001',
            DETAIL = format('SRID %s is not in spatial_ref_sys.', NEW.srid),
            HINT = 'Use an EPSG code PostGIS knows (e.g. 25832), 0 for local coordinates, or insert the CRS into spatial_ref_sys first.';
  END IF;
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
CREATE OR REPLACE FUNCTION model.drop_model(kind text, model_name text) RETURNS void
LANGUAGE plpgsql AS $$
DECLARE id bigint := model._model_id(kind, model_name);
        s text := kind || '_model';
BEGIN
  EXECUTE format('DROP TABLE IF EXISTS %I.%I, %I.%I', s, 'points_m' || id, s, 'faces_m' || id);
  EXECUTE format('DELETE FROM %I.models WHERE model_id = $1', s) USING id;
END $$;
COMMENT ON FUNCTION model.drop_model(text, text) IS
  'Remove an HR (kind => ''hr'') or LR (kind => ''lr'') model, its points and its faces.';
