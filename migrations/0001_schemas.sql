-- The paper's three schemas: high-resolution input, low-resolution input, and the model
-- (runs, results, borders of the transition). PostGIS is required.
CREATE EXTENSION IF NOT EXISTS postgis;
CREATE SCHEMA IF NOT EXISTS hr_model;
CREATE SCHEMA IF NOT EXISTS lr_model;
CREATE SCHEMA IF NOT EXISTS model;
COMMENT ON SCHEMA hr_model IS 'collar: high-resolution meshes (object + collar), one row per model in hr_model.models';
COMMENT ON SCHEMA lr_model IS 'collar: low-resolution terrain TINs, one row per model in lr_model.models';
COMMENT ON SCHEMA model IS 'collar: transition runs and their results';
