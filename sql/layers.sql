-- Layers for GIS clients: per model and per run, one view per layer a user opens in QGIS or GDAL.
--
-- Why views: hr_model.faces & co. hold every model in one partitioned table with an untyped
-- geometry (models differ in SRID), so QGIS and GDAL see SRID 0 there, and GDAL lists only the
-- partitions. Each view casts geom to geometry(<type>Z, <srid>) (geometry_columns then reports
-- the SRID), starts with an integer column ogc_fid (the column GDAL takes as FID on a view, and
-- the first integer column QGIS's browser and DB Manager offer as key; 1-based, since GDAL's
-- GeoPackage writer does not keep a FID 0) and has a readable name:
--   hr_model.<model>_faces / _points / _borders, lr_model.<model>_faces / _points,
--   model.run_<id>_integrated / _transition_faces / _transition_points / _borders.
-- The cast hides the plain geom index from the planner, so a layer's partition gets a GiST index
-- on the cast expression (model.index_layers) and QGIS's bounding-box filter stays an index scan.
-- It costs what the plain index costs (1 M triangles: 4.8-5.3 s beside 5.0-5.2 s): LR models get
-- it at load (loaded once, drawn by every run), run results always (small), HR models when
-- `collar qgis` first makes a project with them, so the per-object load path does not pay it.
-- Views are made with CREATE OR REPLACE and only ever gain columns at the end, so a later
-- version (or a new column of a base table) re-creates them over existing ones; refresh_layers(),
-- called by migrate after the sql/ files, does that for every model and finished run.
-- Every table, view and column a user sees gets a comment from model._doc below (one text per
-- meaning); QGIS shows them as field tooltips, psql with \d+.

-- Column documentation, one definition per meaning. p_kind names the relation kind
-- (models, points, faces, borders, runs, run_hr_faces, ..., integrated, layer); '*' is the default.
CREATE OR REPLACE FUNCTION model._doc(p_kind text, p_col text) RETURNS text
LANGUAGE sql IMMUTABLE AS $$
  SELECT d.doc FROM (VALUES
    ('*', 'ogc_fid', 'feature id, unique in this layer and >= 1 (GeoPackage keeps it): the key QGIS and GDAL use'),
    ('*', 'model_id', 'model of this row (models.model_id of the same schema)'),
    ('*', 'run_id', 'transition run (model.runs.run_id)'),
    ('*', 'vertex_id', 'vertex number, the 0-based PLY vertex index of its mesh'),
    ('*', 'face_id', 'face number, the 0-based PLY face index of its mesh'),
    ('*', 'v1', 'first corner (vertex_id); corners run counter-clockwise seen from above'),
    ('*', 'v2', 'second corner (vertex_id)'),
    ('*', 'v3', 'third corner (vertex_id)'),
    ('*', 'x', 'easting in the model''s SRID (float8, exact)'),
    ('*', 'y', 'northing in the model''s SRID (float8, exact)'),
    ('*', 'z', 'height (float8, exact)'),
    ('*', 'red', 'colour from the PLY file, 0-255 (NULL when the file has none)'),
    ('*', 'green', 'colour from the PLY file, 0-255 (NULL when the file has none)'),
    ('*', 'blue', 'colour from the PLY file, 0-255 (NULL when the file has none)'),
    ('*', 'alpha', 'opacity from the PLY file, 0-255 (NULL when the file has none)'),
    ('*', 'nx', 'vertex normal from the PLY file, x (NULL when the file has none)'),
    ('*', 'ny', 'vertex normal from the PLY file, y (NULL when the file has none)'),
    ('*', 'nz', 'vertex normal from the PLY file, z (NULL when the file has none)'),
    ('*', 'ax', 'first corner x (copy of the vertex, for the point-in-triangle lookups of step 1)'),
    ('*', 'ay', 'first corner y'), ('*', 'az', 'first corner z'),
    ('*', 'bx', 'second corner x'), ('*', 'by', 'second corner y'), ('*', 'bz', 'second corner z'),
    ('*', 'cx', 'third corner x'), ('*', 'cy', 'third corner y'), ('*', 'cz', 'third corner z'),
    ('points', 'geom', 'the vertex as POINT Z in the model''s SRID'),
    ('faces', 'geom', 'the triangle as POLYGON Z in the model''s SRID'),
    ('faces', 'born', 'terrain version that added this face (1: the load)'),
    ('faces', 'died', 'terrain version that removed this face; NULL while it is in the newest version'),
    ('faces', 'part', '0 LR terrain, 1 transition surface, 2 HR object (the run_id that applied it)'),
    ('faces', 'run_id', 'the apply run that added this face to the terrain (NULL for faces of the load)'),
    ('points', 'born', 'terrain version that added this vertex (1: the load)'),
    ('models', 'name', 'model name, unique per schema; names its layers (<name>_faces, <name>_points)'),
    ('models', 'srid', 'EPSG code of the coordinates (0 = local, no CRS)'),
    ('models', 'source_file', 'PLY file the model was loaded from'),
    ('models', 'n_points', 'number of vertices'),
    ('models', 'n_faces', 'number of triangles'),
    ('models', 'properties', 'extra PLY properties stored with the model (face_* for face properties)'),
    ('models', 'loaded_at', 'when the model was loaded'),
    ('borders', 'border_id', 'border number'),
    ('borders', 'border_set', 'name of the border set (a run uses one set; default ''default'')'),
    ('borders', 'role', 'inner: outline of an object (zone A) against the collar; outer: the collar''s outer limit'),
    ('borders', 'ordinal', 'number of the loop among the loops of the same role'),
    ('borders', 'vertex_ids', 'the closed loop as HR vertex ids, counter-clockwise'),
    ('borders', 'n_vertices', 'number of HR vertices on the loop'),
    ('borders', 'geom', 'the loop as LINESTRING Z through its HR vertices'),
    ('borders', 'source', 'where the border came from (file, table, auto)'),
    ('borders', 'created_at', 'when the border was stored'),
    ('runs', 'hr_model_id', 'HR model (hr_model.models)'),
    ('runs', 'lr_model_id', 'LR model (lr_model.models)'),
    ('runs', 'border_set', 'border set of the HR model used by this run'),
    ('runs', 'srid', 'SRID of both models and of the results'),
    ('runs', 'params', 'parameters of model.build_transition (weight, eps_strategy, eps_max, sigma_h, density_floor)'),
    ('runs', 'status', 'queued, running, done, failed or cancelled'),
    ('runs', 'progress', 'fraction done, 0-1'),
    ('runs', 'step', 'current or last step'),
    ('runs', 'error', 'why the run failed (NULL unless failed)'),
    ('runs', 'counts', 'counts per step (faces, vertices, crossings)'),
    ('runs', 'timings', 'seconds per step'),
    ('runs', 'report', 'the run report: parameters, epsilon choice, every quality check with value and limit'),
    ('runs', 'worker', 'worker that claimed the run (host:pid)'),
    ('runs', 'attempts', 'how many workers have claimed the run'),
    ('runs', 'created_at', 'when the run was queued'),
    ('runs', 'started_at', 'when a worker claimed it'),
    ('runs', 'finished_at', 'when it ended'),
    ('runs', 'heartbeat_at', 'last sign of life of its worker'),
    ('runs', 'error_code', 'SQLSTATE of a step-1 input error that failed the run (docs/errors.md); NULL otherwise'),
    ('runs', 'apply', 'true: when done, the run''s result becomes the next version of its LR terrain'),
    ('runs', 'lr_version', 'the LR terrain version the run reads (NULL while queued: the newest, fixed at claim)'),
    ('versions', 'model_id', 'LR model (lr_model.models)'),
    ('versions', 'version', 'version number: 1 is the load, each apply or revert adds one; name@N addresses it'),
    ('versions', 'kind', 'load, apply or revert'),
    ('versions', 'run_id', 'the run an apply published (NULL for load and revert)'),
    ('versions', 'reverted_to', 'the version a revert restored (NULL otherwise)'),
    ('versions', 'faces_added', 'faces this version added'),
    ('versions', 'faces_removed', 'faces this version removed'),
    ('versions', 'points_added', 'vertices this version added'),
    ('versions', 'n_faces', 'faces in this version of the terrain'),
    ('versions', 'seconds', 'time to publish the version'),
    ('versions', 'created_at', 'when the version was made'),
    ('run_hr_faces', 'face_id', 'HR face (hr_model.faces.face_id of the run''s HR model)'),
    ('run_hr_faces', 'zone', 'A: object face, kept unchanged; C: collar face, replaced by the transition surface'),
    ('run_hr_points', 'vertex_id', 'HR collar vertex (hr_model.points.vertex_id)'),
    ('run_hr_points', 'z_low', 'height of the LR surface under the vertex (step 1)'),
    ('run_lr_faces', 'face_id', 'LR face (lr_model.faces.face_id of the run''s LR model)'),
    ('run_lr_faces', 'zone', 'C: imported into the transition; A: under the object, dropped'),
    ('run_lr_points', 'vertex_id', 'LR vertex of an imported face (lr_model.points.vertex_id)'),
    ('run_lr_points', 'in_zone_c', 'the vertex lies inside zone C (the collar)'),
    ('run_lr_points', 'z_high', 'height of the HR collar surface above the vertex (NULL outside zone C)'),
    ('transition', 'vertex_id', 'vertex number in the transition surface'),
    ('transition', 'face_id', 'face number in the transition surface'),
    ('transition', 'x', 'easting in the run''s SRID (float8, exact)'),
    ('transition', 'y', 'northing in the run''s SRID (float8, exact)'),
    ('transition', 'z', 'height of the transition surface: z_low + lambda * dz (eq. 1)'),
    ('transition', 'z_low', 'height of the LR surface at this point'),
    ('transition', 'z_high', 'height of the HR collar surface at this point (NULL outside zone C)'),
    ('transition', 'dz', 'z_high - z_low in metres (eq. 1): > 0 where the HR collar lies above the LR terrain; NULL outside zone C'),
    ('transition', 'd_n', 'normalised geodesic distance d_out / (d_out + d_in) (eq. 4): 1 on the inner border (HR object), 0 on the outer border and beyond (LR terrain)'),
    ('transition', 'lambda', 'blend weight f(d_n) (eq. 3): 1 = HR height, 0 = LR height'),
    ('transition', 'eps', 'simplification bound at this point in metres (eq. 5): f(1 - d_n) * eps_max, 0 at the inner border (kept exactly), eps_max at the outer; NULL when not simplified'),
    ('transition', 'origin', '0 HR vertex, 1 LR vertex, 2 crossing of an LR edge with the outer border'),
    ('transition', 'origin_name', 'hr, lr or crossing (origin as text)'),
    ('transition', 'source_vertex_id', 'vertex_id in the HR or LR model this vertex comes from (NULL for crossings)'),
    ('transition', 'area', 'plan area of the triangle in square metres'),
    ('transition_faces', 'd_n', 'mean d_n of the three corners: 1 at the inner border (HR object), 0 at the outer border (LR terrain)'),
    ('transition_faces', 'lambda', 'mean blend weight of the corners: 1 = HR height, 0 = LR height'),
    ('transition_faces', 'eps', 'mean simplification bound of the corners in metres: 0 = kept exactly, eps_max at the outer border; NULL when not simplified'),
    ('transition_faces', 'dz', 'mean z_high - z_low of the corners in metres; NULL where a corner lies outside zone C'),
    ('transition_points', 'geom', 'the vertex as POINT Z in the run''s SRID'),
    ('transition_faces', 'geom', 'the triangle as POLYGON Z in the run''s SRID'),
    ('integrated', 'part', 'lr: LR terrain (zone B, unchanged); transition: the transition surface; hr: HR object (zone A, unchanged)'),
    ('integrated', 'part_code', '0 LR, 1 transition, 2 HR (as the part property of integrated.ply)'),
    ('integrated', 'face_id', 'face number in its part''s source: LR model, transition surface or HR model'),
    ('integrated', 'geom', 'the triangle as POLYGON Z in the run''s SRID'),
    ('migrations', 'version', 'migration number (migrations/NNNN_name.sql)'),
    ('migrations', 'name', 'migration name'),
    ('migrations', 'checksum', 'sha256 of the migration file when applied (applied migrations are immutable)'),
    ('migrations', 'applied_at', 'when it was applied'),
    ('sql_state', 'checksum', 'sha256 over the sql/*.sql files last applied')
  ) AS d(kind, col, doc)
  WHERE d.col = p_col AND d.kind IN (p_kind, CASE WHEN p_kind IN ('transition_points', 'transition_faces') THEN 'transition' END, '*')
  ORDER BY d.kind = p_kind DESC, d.kind = 'transition' DESC
  LIMIT 1
$$;

-- Comment every documented column of a relation (undocumented columns keep what they have).
CREATE OR REPLACE FUNCTION model._comment_columns(p_rel regclass, p_kind text) RETURNS void
LANGUAGE plpgsql AS $$
DECLARE c record;
BEGIN
  FOR c IN SELECT a.attname, model._doc(p_kind, a.attname) AS doc FROM pg_attribute a
            WHERE a.attrelid = p_rel AND a.attnum > 0 AND NOT a.attisdropped LOOP
    CONTINUE WHEN c.doc IS NULL;
    EXECUTE format('COMMENT ON COLUMN %s.%I IS %L', p_rel, c.attname, c.doc);
  END LOOP;
END $$;

-- The comments on the base tables (re-applied with this file; a later column added by a
-- migration brings its own comment or gets one here).
CREATE OR REPLACE FUNCTION model._comment_base_tables() RETURNS void
LANGUAGE plpgsql AS $$
DECLARE s text; t record;
BEGIN
  FOREACH s IN ARRAY ARRAY['hr_model', 'lr_model'] LOOP
    PERFORM model._comment_columns(format('%I.models', s)::regclass, 'models');
    PERFORM model._comment_columns(format('%I.points', s)::regclass, 'points');
    PERFORM model._comment_columns(format('%I.faces', s)::regclass, 'faces');
  END LOOP;
  PERFORM model._comment_columns('hr_model.borders', 'borders');
  FOR t IN SELECT * FROM (VALUES ('runs'), ('run_hr_faces'), ('run_hr_points'), ('run_lr_faces'), ('run_lr_points'),
                                 ('transition_points'), ('transition_faces')) v(name) LOOP
    PERFORM model._comment_columns(format('model.%I', t.name)::regclass, t.name);
  END LOOP;
  PERFORM model._comment_columns('model.schema_migrations', 'migrations');
  IF to_regclass('lr_model.versions') IS NOT NULL THEN
    PERFORM model._comment_columns('lr_model.versions', 'versions');
  END IF;
  IF to_regclass('model.sql_functions_state') IS NOT NULL THEN
    PERFORM model._comment_columns('model.sql_functions_state', 'sql_state');
    COMMENT ON TABLE model.sql_functions_state IS 'collar: checksum of the sql/ functions last applied (migrate re-applies them when it changes)';
  END IF;
  COMMENT ON TABLE model.schema_migrations IS 'collar: applied migrations, one row each';
  COMMENT ON TABLE model.run_hr_faces IS 'collar: step 1 of a run, HR faces by zone (A object, C collar)';
  COMMENT ON TABLE model.run_hr_points IS 'collar: step 1 of a run, HR collar vertices with the LR height under them';
  COMMENT ON TABLE model.run_lr_faces IS 'collar: step 1 of a run, LR faces imported into the transition (C) or dropped under the object (A)';
  COMMENT ON TABLE model.run_lr_points IS 'collar: step 1 of a run, LR vertices of the imported faces with the HR height above them';
  COMMENT ON TABLE model.transition_points IS
    'collar: vertices of every run''s transition surface (one partition per run); per run open the layer model.run_<id>_transition_points';
  COMMENT ON TABLE model.transition_faces IS
    'collar: triangles of every run''s transition surface (one partition per run); per run open the layer model.run_<id>_transition_faces';
END $$;

-- A layer's name: "<model>_<what>", or "model_<id>_<what>" where that would pass 63 bytes.
CREATE OR REPLACE FUNCTION model.layer_name(model_name text, what text, model_id bigint) RETURNS text
LANGUAGE sql IMMUTABLE AS $$
  SELECT CASE WHEN octet_length(model_name || '_' || what) <= 63 THEN model_name || '_' || what
              ELSE 'model_' || model_id || '_' || what END
$$;
COMMENT ON FUNCTION model.layer_name(text, text, bigint) IS
  'Name of a model''s layer view: <model name>_<what> (what = faces, points, borders), model_<id>_<what> for names too long for PostgreSQL.';

-- A GiST index on geom cast to the layer's type, on one partition (see the head of this file).
CREATE OR REPLACE FUNCTION model._layer_index(p_schema text, p_table text, p_type text, p_srid integer) RETURNS void
LANGUAGE plpgsql AS $$
BEGIN
  EXECUTE format('CREATE INDEX IF NOT EXISTS %I ON %I.%I USING gist ((geom::geometry(%s, %s)))',
                 p_table || '_layer_geom_idx', p_schema, p_table, p_type, p_srid);
END $$;

CREATE OR REPLACE FUNCTION model._layer_view(p_schema text, p_view text, p_kind text, p_select text, p_comment text)
RETURNS void LANGUAGE plpgsql AS $$
BEGIN
  BEGIN
    EXECUTE format('CREATE OR REPLACE VIEW %I.%I AS %s', p_schema, p_view, p_select);
  EXCEPTION WHEN invalid_table_definition THEN  -- columns renamed or reordered by an upgrade
    EXECUTE format('DROP VIEW %I.%I', p_schema, p_view);  -- fails, naming them, if user views depend on it
    EXECUTE format('CREATE VIEW %I.%I AS %s', p_schema, p_view, p_select);
  END;
  EXECUTE format('COMMENT ON VIEW %I.%I IS %L', p_schema, p_view, p_comment);
  PERFORM model._comment_columns(format('%I.%I', p_schema, p_view)::regclass, p_kind);
END $$;

-- The GiST index a model's faces layer filters on (see the head of this file); a no-op when built.
CREATE OR REPLACE FUNCTION model.index_layers(kind text, model_id bigint) RETURNS void
LANGUAGE plpgsql SET client_min_messages = warning AS $$
DECLARE srid integer;
BEGIN
  IF kind NOT IN ('hr', 'lr') THEN
    RAISE EXCEPTION 'model kind must be hr or lr, got %', kind USING ERRCODE = '22023';
  END IF;
  EXECUTE format('SELECT srid FROM %I.models WHERE model_id = $1', kind || '_model') INTO srid USING model_id;
  IF srid IS NOT NULL AND to_regclass(format('%I.%I', kind || '_model', 'faces_m' || model_id)) IS NOT NULL THEN
    PERFORM model._index_faces_layer(kind, model_id, srid);
  END IF;
END $$;

-- The faces layer's index on the table of a model not registered yet: collar load builds it on
-- the table it filled, beside the other index builds, before the model is published.
CREATE OR REPLACE FUNCTION model._index_faces_layer(kind text, model_id bigint, srid integer) RETURNS void
LANGUAGE plpgsql SET client_min_messages = warning AS $$
BEGIN
  PERFORM model._layer_index(kind || '_model', 'faces_m' || model_id, 'PolygonZ', srid);
END $$;
COMMENT ON FUNCTION model.index_layers(text, bigint) IS
  'Build the spatial index the faces layer (and the run layers) of a model draw through; collar load does it for LR models, collar qgis for the models of its run.';

-- The layers of one model: <name>_faces, <name>_points and, for HR models, <name>_borders.
CREATE OR REPLACE FUNCTION model.create_model_layers(kind text, model_id bigint) RETURNS text[]
LANGUAGE plpgsql SET client_min_messages = warning AS $$
DECLARE
  s text := kind || '_model';
  m record;
  made text[] := '{}';
  v text;
BEGIN
  IF kind NOT IN ('hr', 'lr') THEN
    RAISE EXCEPTION 'model kind must be hr or lr, got %', kind USING ERRCODE = '22023';
  END IF;
  EXECUTE format('SELECT name, srid, n_faces, n_points FROM %I.models WHERE model_id = $1', s) INTO m USING model_id;
  IF m IS NULL THEN
    RAISE EXCEPTION '% model % does not exist', upper(kind), model_id USING ERRCODE = 'CL010',
      DETAIL = format('No row in %s.models has model_id %s.', s, model_id), HINT = 'List models with: collar models';
  END IF;
  IF to_regclass(format('%I.%I', s, 'faces_m' || model_id)) IS NOT NULL THEN
    EXECUTE format('COMMENT ON TABLE %I.%I IS %L', s, 'faces_m' || model_id,
      format('collar: storage of %s.faces for model %L; open the layer %s.%s instead', s, m.name, s,
             model.layer_name(m.name, 'faces', model_id)));
  END IF;
  IF to_regclass(format('%I.%I', s, 'points_m' || model_id)) IS NOT NULL THEN
    EXECUTE format('COMMENT ON TABLE %I.%I IS %L', s, 'points_m' || model_id,
      format('collar: storage of %s.points for model %L; open the layer %s.%s instead', s, m.name, s,
             model.layer_name(m.name, 'points', model_id)));
  END IF;

  -- an LR terrain shows its newest version (the faces of version N: SELECT * FROM model.lr_faces('name@N'))
  v := model.layer_name(m.name, 'faces', model_id);
  PERFORM model._layer_view(s, v, 'faces', CASE kind WHEN 'hr' THEN format(
    'SELECT f.face_id + 1 AS ogc_fid, f.face_id, f.v1, f.v2, f.v3, f.red, f.green, f.blue,
            f.geom::geometry(PolygonZ, %s) AS geom
       FROM hr_model.faces f WHERE f.model_id = %s', m.srid, model_id) ELSE format(
    'SELECT f.face_id + 1 AS ogc_fid, f.face_id, f.v1, f.v2, f.v3, f.red, f.green, f.blue, f.part, f.run_id, f.born,
            f.geom::geometry(PolygonZ, %s) AS geom
       FROM lr_model.faces f
      WHERE f.model_id = %s AND model._alive(f.born, f.died, model._newest_version(%s::bigint))', m.srid, model_id, model_id) END,
    format('collar: triangles of %s model %L (SRID %s%s) as a QGIS/GDAL layer', upper(kind), m.name, m.srid,
           CASE kind WHEN 'lr' THEN ', its newest version' ELSE '' END));
  made := made || format('%s.%s', s, v);

  v := model.layer_name(m.name, 'points', model_id);
  PERFORM model._layer_view(s, v, 'points', format(
    'SELECT p.vertex_id + 1 AS ogc_fid, p.vertex_id, p.x, p.y, p.z, p.geom::geometry(PointZ, %s) AS geom
       FROM %I.points p WHERE p.model_id = %s', m.srid, s, model_id)
    || CASE kind WHEN 'lr' THEN format(' AND p.born <= model._newest_version(%s::bigint)', model_id) ELSE '' END,
    format('collar: vertices of %s model %L (SRID %s%s) as a QGIS/GDAL layer', upper(kind), m.name, m.srid,
           CASE kind WHEN 'lr' THEN ', its newest version' ELSE '' END));
  made := made || format('%s.%s', s, v);

  IF kind = 'hr' THEN
    v := model.layer_name(m.name, 'borders', model_id);
    PERFORM model._layer_view(s, v, 'borders', format(
      'SELECT b.border_id AS ogc_fid, b.border_id, b.border_set, b.role, b.ordinal,
              cardinality(b.vertex_ids) AS n_vertices, b.source, b.created_at,
              b.geom::geometry(LineStringZ, %s) AS geom
         FROM hr_model.borders b WHERE b.model_id = %s', m.srid, model_id),
      format('collar: inner and outer borders of HR model %L (all border sets, SRID %s); role inner = object outline, outer = collar limit', m.name, m.srid));
    made := made || format('%s.%s', s, v);
  END IF;
  RETURN made;
END $$;
COMMENT ON FUNCTION model.create_model_layers(text, bigint) IS
  'Create (or re-create) the QGIS/GDAL layer views of a model: <name>_faces, <name>_points and, for HR, <name>_borders; returns their names. collar load calls it.';

-- The layers of one finished run.
-- The layer views of a run are made where its results are written (model._run_layer_views, in
-- the worker's transaction); the GiST indexes of its results, on geom and on the layers' cast
-- geometries (model.index_run_layers), come right after the commit: three index builds were
-- ~1/3 of the write at 100 k collar vertices, and `collar run` builds them while it exports.
-- model.create_run_layers does both.
CREATE OR REPLACE FUNCTION model.create_run_layers(run_id bigint) RETURNS text[]
LANGUAGE plpgsql SET client_min_messages = warning AS $$
DECLARE names text[];
BEGIN
  names := model._run_layer_views(run_id);  -- checks the run and its results first
  PERFORM model.index_run_layers(run_id);
  RETURN names;
END $$;

CREATE OR REPLACE FUNCTION model.index_run_layers(run_id bigint) RETURNS void
LANGUAGE plpgsql SET client_min_messages = warning AS $$
DECLARE srid integer;
BEGIN
  SELECT x.srid INTO srid FROM model.runs x WHERE x.run_id = index_run_layers.run_id;
  IF srid IS NULL THEN
    RAISE EXCEPTION 'run % does not exist', run_id
      USING ERRCODE = 'CL040', DETAIL = 'No row in model.runs has this run_id.',
            HINT = 'List runs with: SELECT run_id, status FROM model.runs ORDER BY run_id DESC;';
  END IF;
  IF to_regclass(format('model.%I', 'transition_faces_r' || run_id)) IS NULL THEN
    RAISE EXCEPTION 'run % has no results yet', run_id
      USING ERRCODE = 'CL041', DETAIL = 'Layers are made from the transition surface a worker writes when the run is done.',
            HINT = format('Wait for the run: SELECT * FROM model.run_status(%s);', run_id);
  END IF;
  -- the plain one for queries of model.transition_faces (migration 0023), then the layers' own
  EXECUTE format('CREATE INDEX IF NOT EXISTS %I ON model.%I USING gist (geom)',
                 'transition_faces_r' || run_id || '_geom_idx', 'transition_faces_r' || run_id);
  PERFORM model._layer_index('model', 'transition_faces_r' || run_id, 'PolygonZ', srid);
  PERFORM model._layer_index('model', 'transition_points_r' || run_id, 'PointZ', srid);
END $$;
COMMENT ON FUNCTION model.index_run_layers(bigint) IS
  'Build the spatial indexes of a run''s results: on transition_faces.geom and those its layers draw through (a no-op when built); the worker builds them right after it commits the results, model.create_run_layers with the views.';

CREATE OR REPLACE FUNCTION model._run_layer_views(run_id bigint) RETURNS text[]
LANGUAGE plpgsql SET client_min_messages = warning AS $$
DECLARE
  r record;
  p text := 'run_' || run_id;
BEGIN
  SELECT x.*, h.name AS hr_name, l.name AS lr_name INTO r
    FROM model.runs x JOIN hr_model.models h ON h.model_id = x.hr_model_id JOIN lr_model.models l ON l.model_id = x.lr_model_id
   WHERE x.run_id = _run_layer_views.run_id;
  IF r IS NULL THEN
    RAISE EXCEPTION 'run % does not exist', run_id
      USING ERRCODE = 'CL040', DETAIL = 'No row in model.runs has this run_id.',
            HINT = 'List runs with: SELECT run_id, status FROM model.runs ORDER BY run_id DESC;';
  END IF;
  IF to_regclass(format('model.%I', 'transition_faces_r' || run_id)) IS NULL THEN
    RAISE EXCEPTION 'run % has no results yet (status %)', run_id, r.status
      USING ERRCODE = 'CL041', DETAIL = 'Layers are made from the transition surface a worker writes when the run is done.',
            HINT = format('Wait for the run: SELECT * FROM model.run_status(%s);', run_id);
  END IF;
  EXECUTE format('COMMENT ON TABLE model.%I IS %L', 'transition_faces_r' || run_id,
                 format('collar: storage of model.transition_faces for run %s; open the layer model.%s_transition_faces instead', run_id, p));
  EXECUTE format('COMMENT ON TABLE model.%I IS %L', 'transition_points_r' || run_id,
                 format('collar: storage of model.transition_points for run %s; open the layer model.%s_transition_points instead', run_id, p));

  -- zone B (LR faces the run did not import) + transition + HR object (zone A)
  PERFORM model._layer_view('model', p || '_integrated', 'integrated', format($v$
      SELECT f.face_id::bigint * 4 + 1 AS ogc_fid, 'lr'::text AS part, 0::smallint AS part_code, f.face_id,
             f.geom::geometry(PolygonZ, %1$s) AS geom
        FROM lr_model.faces f
       WHERE f.model_id = %3$s AND model._alive(f.born, f.died, %5$s)
         AND NOT EXISTS (SELECT 1 FROM model.run_lr_faces s WHERE s.run_id = %2$s AND s.face_id = f.face_id)
      UNION ALL
      SELECT t.face_id::bigint * 4 + 2, 'transition', 1::smallint, t.face_id, t.geom::geometry(PolygonZ, %1$s)
        FROM model.transition_faces t WHERE t.run_id = %2$s
      UNION ALL
      SELECT f.face_id::bigint * 4 + 3, 'hr', 2::smallint, f.face_id, f.geom::geometry(PolygonZ, %1$s)
        FROM hr_model.faces f JOIN model.run_hr_faces s ON s.run_id = %2$s AND s.face_id = f.face_id AND s.zone = 'A'
       WHERE f.model_id = %4$s$v$, r.srid, run_id, r.lr_model_id, r.hr_model_id,
       coalesce(r.lr_version, model._newest_version(r.lr_model_id))),
    format('collar run %s: integrated model of LR %L (version %s) and HR %L (SRID %s): LR terrain (zone B), transition surface, HR object (zone A); style by part',
           run_id, r.lr_name, coalesce(r.lr_version, model._newest_version(r.lr_model_id)), r.hr_name, r.srid));

  PERFORM model._layer_view('model', p || '_transition_faces', 'transition_faces', format($v$
      SELECT t.face_id + 1 AS ogc_fid, t.face_id, t.v1, t.v2, t.v3,
             (a.d_n + b.d_n + c.d_n) / 3 AS d_n, (a.lambda + b.lambda + c.lambda) / 3 AS lambda,
             (a.eps + b.eps + c.eps) / 3 AS eps, (a.dz + b.dz + c.dz) / 3 AS dz,
             ST_Area(t.geom) AS area, t.geom::geometry(PolygonZ, %1$s) AS geom
        FROM model.transition_faces t
        JOIN model.transition_points a ON a.run_id = %2$s AND a.vertex_id = t.v1
        JOIN model.transition_points b ON b.run_id = %2$s AND b.vertex_id = t.v2
        JOIN model.transition_points c ON c.run_id = %2$s AND c.vertex_id = t.v3
       WHERE t.run_id = %2$s$v$, r.srid, run_id),
    format('collar run %s: triangles of the transition surface between LR %L and HR %L with the mean d_n, lambda, eps, dz of their corners',
           run_id, r.lr_name, r.hr_name));

  PERFORM model._layer_view('model', p || '_transition_points', 'transition_points', format($v$
      SELECT v.vertex_id + 1 AS ogc_fid, v.vertex_id, v.x, v.y, v.z, v.z_low, v.z_high, v.dz, v.d_n, v.lambda, v.eps,
             v.origin, (ARRAY['hr', 'lr', 'crossing'])[v.origin + 1] AS origin_name, v.source_vertex_id,
             v.geom::geometry(PointZ, %1$s) AS geom
        FROM model.transition_points v WHERE v.run_id = %2$s$v$, r.srid, run_id),
    format('collar run %s: vertices of the transition surface with z_low, z_high, dz, d_n, lambda, eps', run_id));

  PERFORM model._layer_view('model', p || '_borders', 'borders', format($v$
      SELECT b.border_id AS ogc_fid, b.border_id, b.border_set, b.role, b.ordinal,
             cardinality(b.vertex_ids) AS n_vertices, b.source, b.created_at,
             b.geom::geometry(LineStringZ, %1$s) AS geom
        FROM hr_model.borders b WHERE b.model_id = %2$s AND b.border_set = %3$L$v$, r.srid, r.hr_model_id, r.border_set),
    format('collar run %s: the borders it used (HR %L, border set %L); role inner = object outline, outer = collar limit',
           run_id, r.hr_name, r.border_set));
  RETURN ARRAY[p || '_integrated', p || '_transition_faces', p || '_transition_points', p || '_borders'];
END $$;
COMMENT ON FUNCTION model.create_run_layers(bigint) IS
  'Create (or re-create) the QGIS/GDAL layer views of a finished run: model.run_<id>_integrated, _transition_faces, _transition_points, _borders, with their spatial indexes; returns their names. The worker makes the views when it writes the results and the indexes right after its commit (model.index_run_layers).';

-- Layers go with their model or run, however it is deleted, and so do their QGIS styles.
CREATE OR REPLACE FUNCTION model._drop_model_layers() RETURNS trigger
LANGUAGE plpgsql SET client_min_messages = warning AS $$
DECLARE m record; w text; v text;
BEGIN
  FOR m IN SELECT model_id, name FROM old_models LOOP
    FOREACH w IN ARRAY ARRAY['faces', 'points', 'borders'] LOOP
      v := model.layer_name(m.name, w, m.model_id);
      EXECUTE format('DROP VIEW IF EXISTS %I.%I', TG_TABLE_SCHEMA, v);
      DELETE FROM public.layer_styles WHERE f_table_schema = TG_TABLE_SCHEMA AND f_table_name = v;
    END LOOP;
  END LOOP;
  RETURN NULL;
END $$;

CREATE OR REPLACE FUNCTION model._drop_run_layers() RETURNS trigger
LANGUAGE plpgsql SET client_min_messages = warning AS $$
DECLARE rid bigint; w text;
BEGIN
  FOR rid IN SELECT run_id FROM old_runs LOOP
    FOREACH w IN ARRAY ARRAY['integrated', 'transition_faces', 'transition_points', 'borders'] LOOP
      EXECUTE format('DROP VIEW IF EXISTS model.%I', 'run_' || rid || '_' || w);
      DELETE FROM public.layer_styles WHERE f_table_schema = 'model' AND f_table_name = 'run_' || rid || '_' || w;
    END LOOP;
  END LOOP;
  RETURN NULL;
END $$;

DO $$
DECLARE s text;
BEGIN
  FOREACH s IN ARRAY ARRAY['hr_model', 'lr_model'] LOOP
    EXECUTE format('CREATE OR REPLACE TRIGGER models_drop_layers AFTER DELETE ON %I.models
                    REFERENCING OLD TABLE AS old_models FOR EACH STATEMENT EXECUTE FUNCTION model._drop_model_layers()', s);
  END LOOP;
END $$;
CREATE OR REPLACE TRIGGER runs_drop_layers AFTER DELETE ON model.runs
  REFERENCING OLD TABLE AS old_runs FOR EACH STATEMENT EXECUTE FUNCTION model._drop_run_layers();

-- Every model's and finished run's layers, re-made (after an upgrade of this file).
CREATE OR REPLACE FUNCTION model.refresh_layers() RETURNS integer
LANGUAGE plpgsql SET client_min_messages = warning AS $$
DECLARE n integer := 0; k text; id bigint;
BEGIN
  PERFORM model._comment_base_tables();
  FOREACH k IN ARRAY ARRAY['hr', 'lr'] LOOP
    FOR id IN EXECUTE format('SELECT model_id FROM %I.models ORDER BY model_id', k || '_model') LOOP
      n := n + cardinality(model.create_model_layers(k, id));
    END LOOP;
  END LOOP;
  FOR id IN SELECT r.run_id FROM model.runs r
             WHERE r.status = 'done' AND to_regclass(format('model.%I', 'transition_faces_r' || r.run_id)) IS NOT NULL
             ORDER BY r.run_id LOOP
    n := n + cardinality(model.create_run_layers(id));
  END LOOP;
  RETURN n;
END $$;
COMMENT ON FUNCTION model.refresh_layers() IS
  'Re-create the layer views of every model and finished run and the column comments (collar db migrate does it when the SQL changes); returns how many views.';

-- collar db migrate calls model.refresh_layers() once every sql/ file is in (the views use
-- functions of later files, e.g. versions.sql).
