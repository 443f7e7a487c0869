-- Run status, cancellation, and the queue a worker reads.
-- SQLSTATE CL040: no such run / run not cancellable.

CREATE OR REPLACE FUNCTION model.cancel_run(run_id bigint) RETURNS text
LANGUAGE plpgsql AS $$
DECLARE s text;
BEGIN
  -- NO KEY UPDATE: a running step 1 holds the row FOR KEY SHARE, which FOR UPDATE would wait for
  SELECT status INTO s FROM model.runs r WHERE r.run_id = cancel_run.run_id FOR NO KEY UPDATE;
  IF s IS NULL THEN
    RAISE EXCEPTION 'run % does not exist', run_id
      USING ERRCODE = 'CL040', DETAIL = 'No row in model.runs has this run_id.',
            HINT = 'List runs with: SELECT run_id, status FROM model.runs ORDER BY run_id DESC;';
  END IF;
  IF s IN ('done', 'failed', 'cancelled') THEN
    RAISE EXCEPTION 'run % is already %', run_id, s
      USING ERRCODE = 'CL040', DETAIL = 'Only queued or running runs can be cancelled.',
            HINT = format('Delete a finished run with its results and view: SELECT model.delete_run(%s);', run_id);
  END IF;
  UPDATE model.runs r SET status = 'cancelled', finished_at = now(), step = 'cancelled by user'
   WHERE r.run_id = cancel_run.run_id;
  PERFORM pg_notify('collar_runs', 'cancel:' || run_id);
  RETURN 'cancelled';
END $$;
COMMENT ON FUNCTION model.cancel_run(bigint) IS
  'Cancel a queued or running transition run. A running worker notices at its next heartbeat, stops the statement it is running (step 1 included; it rolls back) and writes no results.';

CREATE OR REPLACE FUNCTION model.run_status(run_id bigint)
RETURNS TABLE (status text, progress real, step text, error text, worker text, heartbeat_at timestamptz)
LANGUAGE plpgsql STABLE AS $$
BEGIN
  RETURN QUERY SELECT r.status, r.progress, r.step, r.error, r.worker, r.heartbeat_at FROM model.runs r WHERE r.run_id = run_status.run_id;
  IF NOT FOUND THEN  -- the same error as cancel_run and delete_run, not an empty answer
    RAISE EXCEPTION 'run % does not exist', run_id
      USING ERRCODE = 'CL040', DETAIL = 'No row in model.runs has this run_id.',
            HINT = 'List runs with: SELECT run_id, status FROM model.runs ORDER BY run_id DESC;';
  END IF;
END $$;
COMMENT ON FUNCTION model.run_status(bigint) IS 'Status, progress (0-1), current step, error text and worker of a transition run.';

-- Runs whose worker stopped heartbeating go back to the queue (called by every worker); a run
-- that has already killed max_attempts workers is failed instead of being retried forever.
DROP FUNCTION IF EXISTS model.requeue_stale_runs(interval);
CREATE OR REPLACE FUNCTION model.requeue_stale_runs(stale_after interval DEFAULT '2 minutes',
                                                    max_attempts integer DEFAULT 3) RETURNS integer
LANGUAGE sql AS $$
  -- a locked row is a run being finished (or cancelled) right now: skip it, never wait for it
  WITH stale AS (
    SELECT run_id FROM model.runs
     WHERE status = 'running' AND heartbeat_at < now() - stale_after
       FOR UPDATE SKIP LOCKED),
  s AS (
    UPDATE model.runs r
       SET status = CASE WHEN attempts >= max_attempts THEN 'failed' ELSE 'queued' END,
           error = CASE WHEN attempts >= max_attempts
                        THEN format('%s workers stopped heartbeating while working this run', attempts) END,
           finished_at = CASE WHEN attempts >= max_attempts THEN now() END,
           worker = NULL,
           step = CASE WHEN attempts >= max_attempts THEN 'failed: workers died' ELSE 'requeued: worker stopped heartbeating' END
      FROM stale WHERE r.run_id = stale.run_id
    RETURNING r.run_id)
  SELECT count(*)::integer FROM s
$$;
COMMENT ON FUNCTION model.requeue_stale_runs(interval, integer) IS
  'Put running runs whose worker has not sent a heartbeat for stale_after back in the queue (or fail them after max_attempts); returns how many.';

-- The per-run layer views (model.run_<id>_integrated & co.) are made by sql/layers.sql.
DROP FUNCTION IF EXISTS model._create_run_views(bigint);  -- replaced by model.create_run_layers

CREATE OR REPLACE FUNCTION model.delete_run(run_id bigint) RETURNS void
LANGUAGE plpgsql AS $$
BEGIN
  IF NOT EXISTS (SELECT 1 FROM model.runs r WHERE r.run_id = delete_run.run_id) THEN
    RAISE EXCEPTION 'run % does not exist', run_id
      USING ERRCODE = 'CL040', DETAIL = 'No row in model.runs has this run_id.',
            HINT = 'List runs with: SELECT run_id, status FROM model.runs ORDER BY run_id DESC;';
  END IF;
  DELETE FROM model.runs r WHERE r.run_id = delete_run.run_id;  -- the trigger drops results and view
END $$;
COMMENT ON FUNCTION model.delete_run(bigint) IS 'Delete a run with its step-1 selections, results and view.';

-- The step-1 selections and the result partitions have no foreign key (speed, and no lock on
-- model.runs while results are attached); they go with their run, however it is deleted: the
-- per-run partitions (HR selections, results) are dropped, the small LR selections deleted.
CREATE OR REPLACE FUNCTION model._delete_run_selections() RETURNS trigger
LANGUAGE plpgsql SET client_min_messages = warning AS $$
DECLARE id bigint;
BEGIN
  FOR id IN SELECT run_id FROM old_runs LOOP
    EXECUTE format('DROP TABLE IF EXISTS model.%I, model.%I, model.%I, model.%I', 'transition_points_r' || id,
                   'transition_faces_r' || id, 'run_hr_faces_r' || id, 'run_hr_points_r' || id);
  END LOOP;
  DELETE FROM model.run_lr_faces WHERE run_id IN (SELECT run_id FROM old_runs);
  DELETE FROM model.run_lr_points WHERE run_id IN (SELECT run_id FROM old_runs);
  RETURN NULL;
END $$;
CREATE OR REPLACE TRIGGER runs_delete_selections AFTER DELETE ON model.runs
  REFERENCING OLD TABLE AS old_runs FOR EACH STATEMENT EXECUTE FUNCTION model._delete_run_selections();
