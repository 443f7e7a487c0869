-- GIS clients: QGIS's style table, so collar can ship a default style with every layer it makes.
-- The per-model and per-run layers themselves (typed views, comments) come from sql/layers.sql,
-- which also re-creates them for models and runs that existed before this migration.

-- The table QGIS itself creates on "Save style to database" (QGIS 3.22 column set); a database
-- where QGIS already made it keeps its own.
CREATE TABLE IF NOT EXISTS public.layer_styles (
  id                serial PRIMARY KEY,
  f_table_catalog   varchar,
  f_table_schema    varchar,
  f_table_name      varchar,
  f_geometry_column varchar,
  stylename         text,
  styleqml          xml,
  stylesld          xml,
  useasdefault      boolean,
  description       text,
  owner             varchar(63) DEFAULT CURRENT_USER,
  ui                xml,
  update_time       timestamp DEFAULT CURRENT_TIMESTAMP,
  type              varchar
);
-- older QGIS versions made the table without the geometry type column QGIS 3.22 filters on
ALTER TABLE public.layer_styles ADD COLUMN IF NOT EXISTS type varchar;
COMMENT ON TABLE public.layer_styles IS
  'QGIS layer styles (QGIS reads the row with useasdefault for a layer when it opens it); collar writes one default style per layer it creates';

-- The per-run views of earlier versions had the key column fid (which GDAL does not take as
-- FID); sql/layers.sql re-creates them with ogc_fid.
DO $$
DECLARE v record;
BEGIN
  FOR v IN SELECT c.relname FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace
            WHERE n.nspname = 'model' AND c.relkind = 'v' AND c.relname ~ '^run_[0-9]+_integrated$' LOOP
    EXECUTE format('DROP VIEW model.%I', v.relname);
  END LOOP;
END $$;
