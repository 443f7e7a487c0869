-- Automatic borders (collar borders detect, --borders auto): the parameters and thresholds a
-- detection used, kept beside the loops so a user reviewing them in QGIS can see why they lie
-- where they do, edit them, and rerun with other parameters.
ALTER TABLE hr_model.borders ADD COLUMN params jsonb;
COMMENT ON COLUMN hr_model.borders.params IS
  'collar: for source = ''auto'' borders, the detection parameters and the thresholds derived from the data (NULL for drawn borders)';
COMMENT ON COLUMN hr_model.borders.source IS
  'collar: where the border came from: a file name, a table, or ''auto'' (detected from the data)';
