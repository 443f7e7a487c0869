-- Scheduled ETL: queue every HR model that has borders and is not yet in a terrain, as apply
-- runs in load order. Meant to be called from pg_cron every minute, e.g.
--   SELECT cron.schedule_in_database('collar-etl', '* * * * *',
--          $$SELECT * FROM model.queue_pending(lr_model => 'dtm')$$, 'collar');
-- Idempotent: an HR model with an apply run on the terrain that is queued, running or done is
-- skipped, and so is one whose apply run failed since it (or its borders) were last loaded (a
-- scan with bad borders is not retried every minute; reload it or its borders to retry).
CREATE OR REPLACE FUNCTION model.queue_pending(
    lr_model      text,
    border_set    text    DEFAULT 'default',
    hr_like       text    DEFAULT '%',
    weight        text    DEFAULT 'spline',
    eps_strategy  text    DEFAULT 'none',
    eps_max       float8  DEFAULT NULL,
    sigma_h       float8  DEFAULT NULL,
    density_floor boolean DEFAULT false
) RETURNS TABLE (run_id bigint, hr_model text)
LANGUAGE plpgsql AS $$
DECLARE
  lr_id bigint := model._model_id('lr', lr_model);
  m record;
BEGIN
  IF (model._split_version(lr_model)).version IS NOT NULL THEN
    RAISE EXCEPTION 'queue_pending adds versions to the newest version of a terrain, not to %', lr_model
      USING ERRCODE = 'CL050', DETAIL = 'Apply runs always build on the newest version.',
            HINT = format('Pass lr_model => %L.', (model._split_version(lr_model)).name);
  END IF;
  -- two schedulers (or a scheduler and a person) calling at once queue each model once
  PERFORM pg_advisory_xact_lock(hashtext('collar.queue_pending'), lr_id::integer);
  FOR m IN
    SELECT h.model_id, h.name,
           greatest(h.loaded_at, (SELECT max(b.created_at) FROM hr_model.borders b
                                   WHERE b.model_id = h.model_id AND b.border_set = queue_pending.border_set)) AS changed_at
      FROM hr_model.models h
     WHERE h.name LIKE hr_like
       AND EXISTS (SELECT 1 FROM hr_model.borders b WHERE b.model_id = h.model_id AND b.border_set = queue_pending.border_set)
     ORDER BY h.model_id
  LOOP
    CONTINUE WHEN EXISTS (
      SELECT 1 FROM model.runs r
       WHERE r.hr_model_id = m.model_id AND r.lr_model_id = lr_id AND r.apply
         AND (r.status IN ('queued', 'running', 'done') OR r.status = 'failed' AND r.finished_at >= m.changed_at));
    BEGIN  -- one scan refused up front (e.g. CL020, no inner border) must not hold back the others
      run_id := model.build_transition(hr_model => m.name, lr_model => lr_model, border_set => queue_pending.border_set,
                                       weight => weight, eps_strategy => eps_strategy, eps_max => eps_max,
                                       sigma_h => sigma_h, density_floor => density_floor, apply => true);
    EXCEPTION WHEN sqlstate 'CL020' OR sqlstate 'CL011' OR sqlstate 'CL032' THEN  -- CL032: mesh problems in the collar
      RAISE WARNING 'queue_pending: HR model "%" not queued: %', m.name, SQLERRM;
      CONTINUE;
    END;
    hr_model := m.name;
    RETURN NEXT;
  END LOOP;
END $$;
COMMENT ON FUNCTION model.queue_pending(text, text, text, text, text, float8, float8, boolean) IS
$$Queue an apply run (model.build_transition(..., apply => true)) for every HR model with borders
that is not yet applied to terrain lr_model, in load order; returns the runs queued. Idempotent
while runs are queued, running or done; a failed one is retried once the HR model or its borders
are loaded again. hr_like filters HR model names (LIKE pattern). Schedule it with pg_cron.$$;
