-- Reliability: history is not deleted by accident, and one result set per run.

-- A model's runs are no longer deleted by a cascade from the model row: model.drop_model
-- deletes them explicitly, and only when asked (cascade => true); a plain DELETE of a model
-- with runs is refused by the foreign key.
ALTER TABLE model.runs
  DROP CONSTRAINT runs_hr_model_id_fkey,
  ADD CONSTRAINT runs_hr_model_id_fkey FOREIGN KEY (hr_model_id) REFERENCES hr_model.models (model_id) ON DELETE RESTRICT,
  DROP CONSTRAINT runs_lr_model_id_fkey,
  ADD CONSTRAINT runs_lr_model_id_fkey FOREIGN KEY (lr_model_id) REFERENCES lr_model.models (model_id) ON DELETE RESTRICT;

-- The results of a run are written once: the worker inserts this row in the transaction that
-- writes them, so a second writer for the same run id fails on the primary key (23505) instead
-- of relying on the status check alone.
CREATE TABLE model.run_results (
  run_id     bigint PRIMARY KEY REFERENCES model.runs (run_id) ON DELETE CASCADE,
  worker     text NOT NULL,
  written_at timestamptz NOT NULL DEFAULT now()
);
COMMENT ON TABLE model.run_results IS
  'collar: one row per run whose results were written (by which worker, when); its primary key makes result writing idempotent';
COMMENT ON COLUMN model.run_results.run_id IS 'the run whose transition surface was written (one row per run: a second writer fails on this key)';
COMMENT ON COLUMN model.run_results.worker IS 'the worker (host:pid) that wrote the results';
COMMENT ON COLUMN model.run_results.written_at IS 'when the results were committed';

-- Names are printable one-liners of 1-63 characters (collar/names.py says why), also when given
-- through SQL. NOT VALID: rows stored before keep their names.
ALTER TABLE hr_model.models ADD CONSTRAINT hr_model_models_name_check
  CHECK (name ~ '^[^[:cntrl:]]{1,63}$' AND name = btrim(name)) NOT VALID;
ALTER TABLE lr_model.models ADD CONSTRAINT lr_model_models_name_check
  CHECK (name ~ '^[^[:cntrl:]]{1,63}$' AND name = btrim(name)) NOT VALID;
ALTER TABLE hr_model.borders ADD CONSTRAINT borders_border_set_check
  CHECK (border_set ~ '^[^[:cntrl:]]{1,63}$' AND border_set = btrim(border_set)) NOT VALID;
