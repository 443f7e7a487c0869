-- The public entry point: validate, run step 1, queue the run for a worker, return its id.

CREATE OR REPLACE FUNCTION model.build_transition(
    hr_model      text,
    lr_model      text,
    border_set    text    DEFAULT 'default',
    weight        text    DEFAULT 'spline',
    eps_strategy  text    DEFAULT 'none',
    eps_max       float8  DEFAULT NULL,
    sigma_h       float8  DEFAULT NULL,
    density_floor boolean DEFAULT false
) RETURNS bigint
LANGUAGE plpgsql AS $$
DECLARE
  hr_id bigint := model._model_id('hr', hr_model);
  lr_id bigint := model._model_id('lr', lr_model);
  hr_srid integer;
  lr_srid integer;
  new_run bigint;
  t0 timestamptz := clock_timestamp();
  t1 timestamptz;
BEGIN
  IF border_set IS NULL OR weight IS NULL OR eps_strategy IS NULL OR density_floor IS NULL THEN
    RAISE EXCEPTION 'build_transition: % must not be NULL',
        concat_ws(', ', CASE WHEN border_set IS NULL THEN 'border_set' END, CASE WHEN weight IS NULL THEN 'weight' END,
                  CASE WHEN eps_strategy IS NULL THEN 'eps_strategy' END,
                  CASE WHEN density_floor IS NULL THEN 'density_floor' END)
      USING ERRCODE = '22004',
            DETAIL = 'NULL is no choice: leave the argument out to get its default.',
            HINT = 'Defaults: border_set => ''default'', weight => ''spline'', eps_strategy => ''none'', density_floor => false.';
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

  -- borders first (CL020): without them the face classification below reports a misleading CL021
  PERFORM model.zone_c(hr_model, border_set);

  INSERT INTO model.runs (hr_model_id, lr_model_id, border_set, srid, params, step)
  VALUES (hr_id, lr_id, border_set, hr_srid,
          jsonb_build_object('weight', weight, 'eps_strategy', eps_strategy, 'eps_max', eps_max,
                             'sigma_h', sigma_h, 'density_floor', density_floor),
          'select')
  RETURNING run_id INTO new_run;

  PERFORM model._classify_hr_faces(new_run);
  t1 := clock_timestamp();
  PERFORM model._project_heights(new_run);

  UPDATE model.runs SET
    step = 'queued for triangulation',
    progress = 0.1,
    timings = jsonb_build_object('classify_s', extract(epoch FROM t1 - t0),
                                 'project_s', extract(epoch FROM clock_timestamp() - t1)),
    counts = jsonb_build_object(
      'hr_collar_faces', (SELECT count(*) FROM model.run_hr_faces WHERE run_id = new_run AND zone = 'C'),
      'hr_object_faces', (SELECT count(*) FROM model.run_hr_faces WHERE run_id = new_run AND zone = 'A'),
      'hr_collar_vertices', (SELECT count(*) FROM model.run_hr_points WHERE run_id = new_run),
      'lr_imported_faces', (SELECT count(*) FROM model.run_lr_faces WHERE run_id = new_run AND zone = 'C'),
      'lr_faces_under_object', (SELECT count(*) FROM model.run_lr_faces WHERE run_id = new_run AND zone = 'A'),
      'lr_imported_vertices', (SELECT count(*) FROM model.run_lr_points WHERE run_id = new_run),
      'lr_vertices_in_zone_c', (SELECT count(*) FROM model.run_lr_points WHERE run_id = new_run AND in_zone_c))
  WHERE run_id = new_run;
  PERFORM pg_notify('collar_runs', new_run::text);
  RETURN new_run;
END $$;

COMMENT ON FUNCTION model.build_transition(text, text, text, text, text, float8, float8, boolean) IS
$$Build the transition surface between an HR model and an LR model (Agugiaro & Kolbe 2012).
Validates the inputs, runs step 1 (zone C, collar faces, LR faces, vertical projections) in this
transaction, queues the run for a collar worker and returns its run_id. Follow progress in
model.runs; results land in model.transition_points / model.transition_faces.
Parameters: hr_model, lr_model (names); border_set (hr_model.borders set, default 'default');
weight ('spline' eq. 3, 'linear', 'power:A'); eps_strategy ('none', 'sigma-h', 'lr-irregularity',
'curve', 'value'), eps_max, sigma_h (metres), density_floor (keep edge lengths below a bound
growing from HR to LR spacing).
Example: SELECT model.build_transition(hr_model => 'portal', lr_model => 'dtm');$$;
