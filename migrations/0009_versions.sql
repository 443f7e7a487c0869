-- Step 1 at claim, and terrain versions.
--
-- Runs: step 1 now runs under the worker's claim, so build_transition only validates and queues;
-- a step-1 input error (CL021, CL030, ...) fails the run and its SQLSTATE is kept in error_code
-- (the CLI maps it onto the exit code of docs/errors.md). A run may be an apply run: when it
-- succeeds its result becomes the next version of the LR model. lr_version is the version the
-- run reads (NULL in the queue: the newest one, fixed at claim).
ALTER TABLE model.runs
  ADD COLUMN error_code text,
  ADD COLUMN apply boolean NOT NULL DEFAULT false,
  ADD COLUMN lr_version integer;
CREATE INDEX runs_apply_idx ON model.runs (lr_model_id, run_id) WHERE apply AND status IN ('queued', 'running');

-- Terrain versions share their unchanged faces: every face of every version of a model lives in
-- the model's one partition with the version that brought it (born) and the version that removed
-- it (died, NULL while it is in the newest version). Version v is the faces with
-- born <= v < coalesce(died, infinity). An apply writes only the transition and object faces and
-- stamps died on the faces it replaces; the rest of a national TIN is not touched. Adding columns
-- with constant defaults to the partitioned tables rewrites nothing.
ALTER TABLE lr_model.faces
  ADD COLUMN born integer NOT NULL DEFAULT 1,
  ADD COLUMN died integer,
  ADD COLUMN part smallint NOT NULL DEFAULT 0 CHECK (part IN (0, 1, 2)),
  ADD COLUMN run_id bigint;
ALTER TABLE lr_model.points ADD COLUMN born integer NOT NULL DEFAULT 1;
COMMENT ON COLUMN lr_model.faces.born IS 'terrain version that added this face (1: the load)';
COMMENT ON COLUMN lr_model.faces.died IS 'terrain version that removed this face; NULL while it is in the newest version';
COMMENT ON COLUMN lr_model.faces.part IS '0 LR terrain, 1 transition surface, 2 HR object (the run_id that applied it)';

-- Only the faces some version added or removed: what revert and version diffs look up. Tiny
-- next to the terrain (a load has none), so it costs one scan of a new partition at load.
CREATE INDEX lr_model_faces_changed_idx ON lr_model.faces (model_id, born, died)
  WHERE born > 1 OR died IS NOT NULL;

CREATE TABLE lr_model.versions (
  model_id       bigint NOT NULL REFERENCES lr_model.models (model_id) ON DELETE CASCADE,
  version        integer NOT NULL CHECK (version >= 1),
  kind           text NOT NULL CHECK (kind IN ('load', 'apply', 'revert')),
  run_id         bigint,
  reverted_to    integer,
  faces_added    bigint NOT NULL DEFAULT 0,
  faces_removed  bigint NOT NULL DEFAULT 0,
  points_added   bigint NOT NULL DEFAULT 0,
  n_faces        bigint NOT NULL,
  seconds        float8,
  created_at     timestamptz NOT NULL DEFAULT now(),
  PRIMARY KEY (model_id, version)
);
COMMENT ON TABLE lr_model.versions IS
  'collar: versions of an LR terrain; 1 is the load, each apply or revert adds the next; name@N addresses version N';

INSERT INTO lr_model.versions (model_id, version, kind, n_faces)
SELECT model_id, 1, 'load', n_faces FROM lr_model.models;
