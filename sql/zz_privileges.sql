-- Privileges of the collar roles (migrations/0015_roles.sql). Applied after every other SQL file
-- (the name sorts last) because CREATE OR REPLACE FUNCTION resets SECURITY DEFINER: the
-- functions that must cross role lines are switched to it here, by name, whatever their
-- argument lists, with search_path pinned so a caller's schemas cannot stand in for ours.

-- Attach a freshly filled partition (owned by the loading writer or the writing worker) to its
-- parent, which only the owner may alter; then let readers see it. Only collar's own parents,
-- only a table named for the registry row it holds, only for a row that exists.
CREATE OR REPLACE FUNCTION model.attach_partition(parent regclass, part regclass, value bigint) RETURNS void
LANGUAGE plpgsql AS $$
DECLARE p_schema text; p_name text; c_schema text; c_name text; expected text; ok boolean;
BEGIN
  SELECT n.nspname, c.relname INTO p_schema, p_name FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace WHERE c.oid = parent;
  SELECT n.nspname, c.relname INTO c_schema, c_name FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace WHERE c.oid = part;
  expected := p_name || (CASE WHEN p_schema = 'model' THEN '_r' ELSE '_m' END) || value;
  IF (p_schema, p_name) NOT IN (('hr_model', 'points'), ('hr_model', 'faces'), ('lr_model', 'points'), ('lr_model', 'faces'),
                                ('model', 'transition_points'), ('model', 'transition_faces'),
                                ('model', 'run_hr_faces'), ('model', 'run_hr_points'))
     OR c_schema IS DISTINCT FROM p_schema
     OR c_name IS DISTINCT FROM expected THEN
    RAISE EXCEPTION 'permission denied to attach % to %', part, parent
      USING ERRCODE = '42501', HINT = 'Only collar''s per-model and per-run partitions can be attached.';
  END IF;
  IF p_schema = 'model' THEN
    ok := EXISTS (SELECT 1 FROM model.runs WHERE run_id = value);
  ELSE
    EXECUTE format('SELECT EXISTS (SELECT 1 FROM %I.models WHERE model_id = $1)', p_schema) INTO ok USING value;
  END IF;
  IF NOT ok THEN
    RAISE EXCEPTION 'no registry row % for partition %', value, part USING ERRCODE = '42501';
  END IF;
  EXECUTE format('ALTER TABLE %s ATTACH PARTITION %s FOR VALUES IN (%s)', parent, part, value);
  EXECUTE format('GRANT SELECT ON %s TO collar_reader', part);
END $$;
COMMENT ON FUNCTION model.attach_partition(regclass, regclass, bigint) IS
  'Attach a per-model (hr_model/lr_model points_mN, faces_mN) or per-run (model.transition_*_rN, model.run_hr_*_rN) partition to its parent and make it readable by collar_reader. SECURITY DEFINER: loads and workers do not own the parents.';

DO $$
DECLARE f regprocedure;
BEGIN
  FOR f IN SELECT p.oid::regprocedure FROM pg_proc p
            WHERE p.pronamespace = 'model'::regnamespace
              AND p.proname IN ('attach_partition', 'build_transition', 'cancel_run', 'delete_run', 'drop_model',
                                'drop_abandoned_loads', 'create_run_layers', 'create_model_layers', 'index_layers', 'run_step_one',
                                '_run_layer_views', 'index_run_layers',
                                '_apply_run', 'apply_run', 'revert_model', '_version_one')
  LOOP
    EXECUTE format('ALTER FUNCTION %s SECURITY DEFINER SET search_path = pg_catalog, public, pg_temp', f);
    EXECUTE format('REVOKE ALL ON FUNCTION %s FROM PUBLIC', f);
  END LOOP;
  FOR f IN SELECT p.oid::regprocedure FROM pg_proc p
            WHERE p.pronamespace = 'model'::regnamespace
              AND p.proname IN ('attach_partition', 'build_transition', 'cancel_run', 'delete_run', 'drop_model',
                                'drop_abandoned_loads', 'apply_run', 'revert_model', 'create_model_layers', 'index_layers', 'index_run_layers')
  LOOP
    EXECUTE format('GRANT EXECUTE ON FUNCTION %s TO collar_writer', f);
  END LOOP;
  FOR f IN SELECT p.oid::regprocedure FROM pg_proc p
            WHERE p.pronamespace = 'model'::regnamespace
              AND p.proname IN ('attach_partition', 'create_run_layers', '_run_layer_views', 'index_run_layers',
                                'run_step_one', '_apply_run')
  LOOP
    EXECUTE format('GRANT EXECUTE ON FUNCTION %s TO collar_worker', f);
  END LOOP;
END $$;

-- reader: everything there is to see, present (future: default privileges of 0015)
GRANT USAGE ON SCHEMA model, hr_model, lr_model TO collar_reader;
GRANT SELECT ON ALL TABLES IN SCHEMA model, hr_model, lr_model TO collar_reader;
-- writer: models and borders; tables of its own in the model schemas (the partitions it fills)
GRANT INSERT, UPDATE ON hr_model.models, lr_model.models TO collar_writer;
GRANT INSERT, UPDATE, DELETE ON hr_model.borders TO collar_writer;
GRANT INSERT ON hr_model.mesh_problems TO collar_writer;  -- a load records where its mesh problems are
GRANT CREATE ON SCHEMA hr_model, lr_model TO collar_writer;
-- a load reserves its model id before its COPY and registers the model with it at the end
-- (collar.db.meshes): nextval on the registries' identity sequences
DO $$
DECLARE s text;
BEGIN
  FOREACH s IN ARRAY ARRAY['hr_model', 'lr_model'] LOOP
    EXECUTE format('GRANT USAGE ON SEQUENCE %s TO collar_writer', pg_get_serial_sequence(s || '.models', 'model_id'));
  END LOOP;
END $$;
-- worker: the run rows (claim, heartbeat, finish, requeue), the result slot, its result
-- partitions; the step-1 selections (step 1 runs under the worker's claim)
GRANT UPDATE ON model.runs TO collar_worker;
GRANT INSERT ON model.run_results TO collar_worker;
GRANT INSERT, UPDATE, DELETE ON model.run_hr_faces, model.run_hr_points, model.run_lr_faces, model.run_lr_points
  TO collar_worker;
GRANT CREATE ON SCHEMA model TO collar_worker;
-- QGIS's default styles (migrations/0011): readers open them, loads and workers write those of
-- the layers they create (collar.db.layers)
GRANT SELECT ON public.layer_styles TO collar_reader;
GRANT SELECT, INSERT, UPDATE, DELETE ON public.layer_styles TO collar_writer, collar_worker;
DO $$
DECLARE s text := pg_get_serial_sequence('public.layer_styles', 'id');
BEGIN
  IF s IS NOT NULL THEN
    EXECUTE format('GRANT USAGE ON SEQUENCE %s TO collar_writer, collar_worker', s);
  END IF;
END $$;
-- the per-run views of runs done before the roles existed
DO $$
DECLARE v regclass;
BEGIN
  FOR v IN SELECT c.oid::regclass FROM pg_class c WHERE c.relnamespace = 'model'::regnamespace AND c.relname ~ '^run_\d+_integrated$'
  LOOP
    EXECUTE format('GRANT SELECT ON %s TO collar_reader', v);
  END LOOP;
END $$;
