-- The worker's claim: the oldest claimable queued run (or the given one), FOR UPDATE SKIP LOCKED
-- so workers never wait for each other. An apply run is claimable only when no other apply run on
-- its terrain is running or queued before it; the per-terrain advisory lock (held for the
-- milliseconds of the claim transaction) makes that check see every committed claim, so apply
-- runs on one terrain are serialised in queue order whatever the number of workers. Step 1
-- follows the claim (model.run_step_one).
CREATE OR REPLACE FUNCTION model.claim_run(worker text, run_id bigint DEFAULT NULL) RETURNS SETOF model.runs
LANGUAGE plpgsql AS $$
DECLARE cand record;
BEGIN
  FOR cand IN SELECT q.run_id, q.apply, q.lr_model_id FROM model.runs q
               WHERE q.status = 'queued' AND (claim_run.run_id IS NULL OR q.run_id = claim_run.run_id)
               ORDER BY q.run_id LOOP
    IF cand.apply THEN
      -- another session is claiming on this terrain right now: not ours to take
      CONTINUE WHEN NOT pg_try_advisory_xact_lock(hashtext('collar.apply'), cand.lr_model_id::integer);
      CONTINUE WHEN EXISTS (
        SELECT 1 FROM model.runs o
         WHERE o.apply AND o.lr_model_id = cand.lr_model_id AND o.run_id <> cand.run_id
           AND (o.status = 'running' OR o.status = 'queued' AND o.run_id < cand.run_id));
    END IF;
    RETURN QUERY
    UPDATE model.runs r
       SET status = 'running', worker = claim_run.worker, started_at = now(), heartbeat_at = now(),
           attempts = r.attempts + 1, step = 'claimed'
     WHERE r.run_id = (SELECT q.run_id FROM model.runs q WHERE q.run_id = cand.run_id AND q.status = 'queued'
                         FOR UPDATE SKIP LOCKED)
    RETURNING r.*;
    IF FOUND THEN
      RETURN;
    END IF;
  END LOOP;
END $$;
COMMENT ON FUNCTION model.claim_run(text, bigint) IS
  'Claim the oldest claimable queued run (or the given one) for a worker; apply runs on one terrain one at a time, in order.';
