-- Quality indicators that failed in a run (issue 8): a count beside the status, so a list of runs
-- shows which ones to look at; the indicators themselves are in report->'warnings'.
ALTER TABLE model.runs ADD COLUMN warnings integer NOT NULL DEFAULT 0 CHECK (warnings >= 0);
COMMENT ON COLUMN model.runs.warnings IS
  'collar: number of failed quality indicators (report->warnings); a failed invariant fails the run instead';
