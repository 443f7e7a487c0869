-- The public entry point: validate, queue the run for a worker, return its id. Step 1 runs in
-- the database under the worker's claim (model.run_step_one), so queueing takes milliseconds and
-- workers select in parallel (issue 12 item 7: 20 calls took 85.7 s while step 1 ran here).

CREATE OR REPLACE FUNCTION model.build_transition(
    hr_model      text,
    lr_model      text,
    border_set    text    DEFAULT 'default',
    weight        text    DEFAULT 'spline',
    eps_strategy  text    DEFAULT 'none',
    eps_max       float8  DEFAULT NULL,
    sigma_h       float8  DEFAULT NULL,
    density_floor boolean DEFAULT false,
    apply         boolean DEFAULT false
) RETURNS bigint
LANGUAGE plpgsql AS $$
DECLARE
  hr_id bigint := model._model_id('hr', hr_model);
  lr_id bigint := model._model_id('lr', lr_model);
  lr_name text := (model._split_version(lr_model)).name;
  lr_ver integer := (model._split_version(lr_model)).version;
  hr_srid integer;
  lr_srid integer;
  new_run bigint;
  t0 timestamptz := clock_timestamp();
BEGIN
  IF apply IS NULL OR density_floor IS NULL OR weight IS NULL OR eps_strategy IS NULL OR border_set IS NULL THEN
    RAISE EXCEPTION 'build_transition parameters must not be NULL'
      USING ERRCODE = '22023',
            DETAIL = 'border_set, weight, eps_strategy, density_floor and apply have defaults; NULL is not one of them.',
            HINT = 'Leave a parameter out to get its default.';
  END IF;
  SELECT srid INTO hr_srid FROM hr_model.models WHERE model_id = hr_id;
  SELECT srid INTO lr_srid FROM lr_model.models WHERE model_id = lr_id;
  IF hr_srid <> lr_srid THEN
    RAISE EXCEPTION 'HR model "%" (SRID %) and LR model "%" (SRID %) are in different coordinate systems',
        hr_model, hr_srid, lr_model, lr_srid
      USING ERRCODE = 'CL011',
            DETAIL = 'The transition is built in one coordinate system; collar does not reproject.',
            HINT = 'Reproject one model (e.g. with PDAL or QGIS) and load it again with the matching --srid.';
  END IF;
  IF (CASE WHEN weight ~ '^power:[0-9]*\.?[0-9]+$' THEN substr(weight, 7)::float8 <= 0
           ELSE weight NOT IN ('spline', 'linear') END) THEN
    RAISE EXCEPTION 'unknown weight "%"', weight
      USING ERRCODE = '22023',
            DETAIL = 'weight must be spline (eq. 3 of the paper), linear, or power:A with A > 0.',
            HINT = 'Use weight => ''spline'' unless you want to compare weight functions.';
  END IF;
  IF eps_strategy NOT IN ('none', 'sigma-h', 'lr-irregularity', 'curve', 'value') THEN
    RAISE EXCEPTION 'unknown eps_strategy "%"', eps_strategy
      USING ERRCODE = '22023',
            DETAIL = 'eps_strategy must be none, sigma-h, lr-irregularity, curve or value.',
            HINT = 'Pass eps_max => 0.1 with eps_strategy => ''value'' for a fixed bound.';
  END IF;
  IF eps_strategy = 'sigma-h' AND sigma_h IS NULL OR eps_strategy = 'value' AND eps_max IS NULL
     OR coalesce(eps_max, 0) < 0 OR coalesce(sigma_h, 0) < 0
     OR eps_max IN ('NaN', 'Infinity') OR sigma_h IN ('NaN', 'Infinity') THEN
    RAISE EXCEPTION 'eps_strategy "%" needs a finite non-negative %', eps_strategy,
        CASE WHEN eps_strategy = 'sigma-h' THEN 'sigma_h' ELSE 'eps_max' END
      USING ERRCODE = '22023',
            DETAIL = 'sigma-h uses the LR height accuracy as the bound; value uses eps_max directly.',
            HINT = 'Pass sigma_h => 0.15 (metres) or eps_max => 0.1.';
  END IF;

  -- borders first (CL020): cheap, and the commonest mistake; the rest of the input checks need
  -- step 1 and run under the worker's claim (model.run_step_one)
  -- border_set 'auto' not detected yet: the worker detects it at claim (collar.detect), then checks
  -- and the mesh problems the load recorded that touch the collar (CL032, sql/mesh_problems.sql)
  IF border_set <> 'auto' OR EXISTS (SELECT 1 FROM hr_model.borders b
                                      WHERE b.model_id = hr_id AND b.border_set = 'auto') THEN
    PERFORM model._check_collar_problems(hr_id, model.zone_c(hr_model, border_set), border_set);
  END IF;
  IF apply AND lr_ver IS NOT NULL THEN
    RAISE EXCEPTION 'cannot apply a run to version % of LR model "%": versions are added to the newest one', lr_ver, lr_name
      USING ERRCODE = 'CL050',
            DETAIL = 'An apply publishes the next version on top of the newest; an older version is read-only.',
            HINT = format('Name the terrain without @N (lr_model => %L), or first make version %s the newest: SELECT model.revert_model(%L, version => %s);',
                          lr_name, lr_ver, lr_name, lr_ver);
  END IF;

  INSERT INTO model.runs (hr_model_id, lr_model_id, border_set, srid, params, step, apply, lr_version)
  VALUES (hr_id, lr_id, border_set, hr_srid,
          jsonb_build_object('weight', weight, 'eps_strategy', eps_strategy, 'eps_max', eps_max,
                             'sigma_h', sigma_h, 'density_floor', density_floor),
          'queued', apply, lr_ver)
  RETURNING run_id INTO new_run;
  PERFORM model._prepare_run_selection(new_run);
  UPDATE model.runs SET timings = jsonb_build_object('queue_s', extract(epoch FROM clock_timestamp() - t0))
   WHERE run_id = new_run;
  PERFORM pg_notify('collar_runs', new_run::text);
  RETURN new_run;
END $$;

DROP FUNCTION IF EXISTS model.build_transition(text, text, text, text, text, float8, float8, boolean);
DROP FUNCTION IF EXISTS model._new_run_partition(text, bigint);
COMMENT ON FUNCTION model.build_transition(text, text, text, text, text, float8, float8, boolean, boolean) IS
$$Build the transition surface between an HR model and an LR model (Agugiaro & Kolbe 2012).
Validates the parameters and borders, queues the run for a collar worker and returns its run_id;
the worker runs step 1 (zone C, collar faces, LR faces, vertical projections) in the database
under its claim, then steps 2-4. Follow progress in model.runs; results land in
model.transition_points / model.transition_faces. With apply => true a successful run publishes
the next version of the LR model (model.versions('dtm')); lr_model => 'dtm@N' reads version N.
Parameters: hr_model, lr_model (names); border_set (hr_model.borders set, default 'default');
weight ('spline' eq. 3, 'linear', 'power:A'); eps_strategy ('none', 'sigma-h', 'lr-irregularity',
'curve', 'value'), eps_max, sigma_h (metres), density_floor (keep edge lengths below a bound
growing from HR to LR spacing), apply.
Example: SELECT model.build_transition(hr_model => 'portal', lr_model => 'dtm', apply => true);$$;

-- Progress of step 1 (fraction 0..1 of the step) as a NOTICE 'collar step 1: 0.42': step 1 is
-- one transaction, so an UPDATE of model.runs from inside it stays invisible until commit (and
-- would hold the run row's lock); the worker relays these notices onto its heartbeat
-- connection instead (collar.db.runs.step_one). Its own client_min_messages, so that the
-- functions which silence their DROP TABLE IF EXISTS notices still report.
CREATE OR REPLACE FUNCTION model._step_progress(frac float8) RETURNS void
LANGUAGE plpgsql SET client_min_messages = notice AS $$
BEGIN
  RAISE NOTICE 'collar step 1: %', round(frac::numeric, 3);
END $$;

-- The run's own partitions of model.run_hr_faces / run_hr_points (migrations/0021), empty.
-- Made and attached when the run is queued (model.build_transition): ATTACH holds SHARE UPDATE
-- EXCLUSIVE on the parent until its transaction ends, so attaching in step 1 let a worker stalled
-- before its commit block every other worker's step 1 (tests/db/test_faults.py). Step 1 then only
-- empties its own partitions with TRUNCATE (a lock on them, none on the parent): the table's new
-- file is, under wal_level = minimal, filled without WAL and synced once at commit. Each partition
-- has a CHECK on run_id, so ATTACH does not scan it. Returns whether it attached anything.
CREATE OR REPLACE FUNCTION model._prepare_run_selection(p_run_id bigint) RETURNS boolean
LANGUAGE plpgsql SET client_min_messages = warning AS $$
DECLARE
  parent text;
  made boolean := false;
BEGIN
  FOREACH parent IN ARRAY ARRAY['run_hr_faces', 'run_hr_points'] LOOP
    IF to_regclass(format('model.%I', parent || '_r' || p_run_id)) IS NOT NULL
       AND NOT EXISTS (SELECT 1 FROM pg_inherits i WHERE i.inhrelid = to_regclass(format('model.%I', parent || '_r' || p_run_id))) THEN
      EXECUTE format('DROP TABLE model.%I', parent || '_r' || p_run_id);  -- left unattached by an older step 1
    END IF;
    IF to_regclass(format('model.%I', parent || '_r' || p_run_id)) IS NULL THEN
      EXECUTE format('CREATE TABLE model.%I (LIKE model.%I INCLUDING DEFAULTS INCLUDING CONSTRAINTS, CHECK (run_id = %s))',
                     parent || '_r' || p_run_id, parent, p_run_id);
      PERFORM model.attach_partition(format('model.%I', parent)::regclass,
                                     format('model.%I', parent || '_r' || p_run_id)::regclass, p_run_id);
      EXECUTE format('COMMENT ON TABLE model.%I IS %L', parent || '_r' || p_run_id,
                     format('collar: storage of model.%s for run %s (step 1); query model.%s instead', parent, p_run_id, parent));
      made := true;
    END IF;
  END LOOP;
  RETURN made;
END $$;

-- Step 1 of a run, under the worker's claim: zone C, the faces of each zone, the LR faces to
-- import and the vertical projections, with their counts on the run row. Idempotent: a run
-- requeued after its worker died starts from a clean selection. A run against the newest
-- version fixes that version here, so what it reads and what an apply replaces are the same.
-- Its ANALYZEs skip tables another step 1 is analysing (ANALYZE holds its lock until commit:
-- waiting would make parallel workers select one at a time).
CREATE OR REPLACE FUNCTION model.run_step_one(run_id bigint) RETURNS jsonb
LANGUAGE plpgsql AS $$
DECLARE
  r model.runs;
  t0 timestamptz := clock_timestamp();
  t1 timestamptz;
  c jsonb;
BEGIN
  SELECT * INTO r FROM model.runs x WHERE x.run_id = run_step_one.run_id FOR KEY SHARE;
  IF r.run_id IS NULL THEN
    RAISE EXCEPTION 'run % does not exist', run_id
      USING ERRCODE = 'CL040', DETAIL = 'No row in model.runs has this run_id.',
            HINT = 'List runs with: SELECT run_id, status FROM model.runs ORDER BY run_id DESC;';
  END IF;
  IF r.status NOT IN ('queued', 'running') THEN
    RAISE EXCEPTION 'run % is %: step 1 runs only for queued or running runs', run_id, r.status
      USING ERRCODE = 'CL040', DETAIL = 'A finished run keeps the selection it was computed from.',
            HINT = 'Queue a new run with model.build_transition(...).';
  END IF;
  -- the borders may have been edited (or detected: 'auto') since the run was queued: the clear
  -- CL020 first, then the mesh problems in the collar (CL032)
  PERFORM model._check_collar_problems(
      r.hr_model_id, model.zone_c((SELECT m.name FROM hr_model.models m WHERE m.model_id = r.hr_model_id), r.border_set),
      r.border_set);
  -- the HR selections are the run's own partitions, attached when it was queued (a run queued
  -- before migration 0021 gets them here), emptied here; the LR selections (hundreds of rows)
  -- stay rows of shared tables
  PERFORM model._prepare_run_selection(r.run_id);
  EXECUTE format('TRUNCATE model.%I, model.%I', 'run_hr_faces_r' || r.run_id, 'run_hr_points_r' || r.run_id);
  DELETE FROM model.run_lr_faces s WHERE s.run_id = r.run_id;
  DELETE FROM model.run_lr_points s WHERE s.run_id = r.run_id;

  -- an apply run always reads the newest version (a requeued one too: the terrain may have moved
  -- on). The run row is written once, at the end: an UPDATE here would hold its lock through
  -- step 1 and stall the worker's heartbeats and any cancel.
  IF r.lr_version IS NULL OR r.apply THEN
    r.lr_version := model._newest_version(r.lr_model_id);
  END IF;

  -- step 1's temp tables hold ~2M rows each at 1M HR vertices: with the default temp_buffers
  -- (8MB) every page of them went through the OS as it was evicted (collar faces 9.4 -> 4.8 s,
  -- fill 5.7 -> 2.4 s with 1GB, bench/results.md). The setting can only change before a session
  -- first touches a temp table; a session that did keeps its size (a worker's step 1 is usually
  -- its connection's first).
  BEGIN
    PERFORM set_config('temp_buffers', '512MB', true);
  EXCEPTION WHEN invalid_parameter_value THEN
    NULL;
  END;
  PERFORM model._step_progress(0.0);
  PERFORM model._classify_hr_faces(r.run_id);
  t1 := clock_timestamp();
  PERFORM model._project_heights(r.run_id, r.lr_version);
  PERFORM model._check_object_overlap(r.run_id);
  PERFORM model._step_progress(1.0);

  -- the counts of the big selections from the step's own temp tables (the same rows: counting
  -- them in model.run_hr_faces / run_hr_points took 1.8 s at 1.7M collar faces)
  c := jsonb_build_object(
      'hr_collar_faces', (SELECT count(*) FROM _collar_faces),
      'hr_object_faces', (SELECT count(*) FROM _fill),
      'hr_collar_vertices', (SELECT n FROM _hr_collar_count),
      'lr_imported_faces', (SELECT count(*) FROM model.run_lr_faces s WHERE s.run_id = r.run_id AND zone = 'C'),
      'lr_faces_under_object', (SELECT count(*) FROM model.run_lr_faces s WHERE s.run_id = r.run_id AND zone = 'A'),
      'lr_imported_vertices', (SELECT count(*) FROM model.run_lr_points s WHERE s.run_id = r.run_id),
      'lr_vertices_in_zone_c', (SELECT count(*) FROM model.run_lr_points s WHERE s.run_id = r.run_id AND in_zone_c));
  UPDATE model.runs x SET
    lr_version = r.lr_version, step = 'selected', progress = greatest(x.progress, 0.1),
    timings = x.timings || jsonb_build_object('classify_s', extract(epoch FROM t1 - t0),
                                              'project_s', extract(epoch FROM clock_timestamp() - t1)),
    counts = x.counts || c
  WHERE x.run_id = r.run_id;
  RETURN c;
END $$;
COMMENT ON FUNCTION model.run_step_one(bigint) IS
$$Step 1 of a queued or running transition run (the worker calls it right after its claim):
zone C, collar and object faces, the LR faces to import and the vertical projections both ways.
Raises the input errors CL021, CL030, CL031, CL032 (mesh problems in the collar) and CL052 (collar on an earlier object). Call it by
hand inside a transaction you roll back to see those errors before a worker takes the run.$$;
