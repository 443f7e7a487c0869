-- Terrain versions keep the name of the object they brought in. model.versions read it through
-- the run (model.runs -> hr_model.models), so once the HR model was replaced or dropped with
-- cascade (collar run names a scan after its file, and every scan of a survey may be called
-- hr.ply) the run was gone and the history showed a blank where the object had been; the
-- terrain's faces were intact. The name is written by model._apply_run from now on.
ALTER TABLE lr_model.versions ADD COLUMN hr_model text;
COMMENT ON COLUMN lr_model.versions.hr_model IS
  'collar: for an apply, the name of the HR model whose object this version brought in (kept when the model or its run is dropped later)';
UPDATE lr_model.versions v SET hr_model = h.name
  FROM model.runs r JOIN hr_model.models h ON h.model_id = r.hr_model_id
 WHERE r.run_id = v.run_id AND v.kind = 'apply';
