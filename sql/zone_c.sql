-- Step 1a: borders, the zone C polygon, and the faces of each zone.
-- SQLSTATEs: CL020 border missing or invalid, CL022 border set 'auto' not detected yet, CL021 inner border does not separate object
-- from collar, CL031 collar is not 2.5D.

-- The plan-view polygon (2D, model SRID) of a closed loop of HR vertex ids.
CREATE OR REPLACE FUNCTION model._loop_polygon(hr_id bigint, ids integer[], srid integer) RETURNS geometry
LANGUAGE sql STABLE AS $$
  SELECT ST_SetSRID(ST_MakePolygon(ST_MakeLine(array_agg(ST_MakePoint(p.x, p.y) ORDER BY o.ord))), srid)
    FROM unnest(ids || ids[1]) WITH ORDINALITY AS o(vid, ord)
    JOIN hr_model.points p ON p.model_id = hr_id AND p.vertex_id = o.vid
$$;

-- Zone C in plan: the outer border's polygon minus the inner borders' polygons.
CREATE OR REPLACE FUNCTION model.zone_c(hr_model text, border_set text DEFAULT 'default') RETURNS geometry
LANGUAGE plpgsql STABLE AS $$
DECLARE
  hr_id bigint := model._model_id('hr', hr_model);
  srid integer;
  outer_poly geometry;
  inner_polys geometry;
BEGIN
  SELECT m.srid INTO srid FROM hr_model.models m WHERE m.model_id = hr_id;
  -- border_set => 'auto': detection is Python (collar.detect), run ahead or by the worker at claim
  IF zone_c.border_set = 'auto' AND NOT EXISTS (SELECT 1 FROM hr_model.borders b
       WHERE b.model_id = hr_id AND b.border_set = 'auto') THEN
    RAISE EXCEPTION 'HR model "%" has no detected border set "auto"', hr_model
      USING ERRCODE = 'CL022',
            DETAIL = 'border_set => ''auto'' uses the borders detected from the data, and none were detected for this model yet.',
            HINT = 'Queue the run with model.build_transition (a worker detects them at claim), or detect them first: collar borders detect ' || hr_model || ' --lr LR_NAME.';
  END IF;
  SELECT model._loop_polygon(hr_id, b.vertex_ids, srid) INTO outer_poly
    FROM hr_model.borders b WHERE b.model_id = hr_id AND b.border_set = zone_c.border_set AND b.role = 'outer';
  IF (SELECT count(*) FROM hr_model.borders b
       WHERE b.model_id = hr_id AND b.border_set = zone_c.border_set AND b.role = 'outer') > 1 THEN
    RAISE EXCEPTION 'HR model "%" has more than one outer border in border set "%"', hr_model, border_set
      USING ERRCODE = 'CL020',
            DETAIL = 'A border set has exactly one row with role = ''outer''.',
            HINT = 'Delete the extra outer rows from hr_model.borders, or move them to another border set.';
  END IF;
  IF outer_poly IS NULL THEN
    RAISE EXCEPTION 'HR model "%" has no outer border in border set "%"', hr_model, border_set
      USING ERRCODE = 'CL020',
            DETAIL = 'hr_model.borders has no row with role = ''outer'' for this model and set.',
            HINT = 'Load borders first: collar borders load HR_NAME borders.geojson (use "outer": "auto" for the HR mesh boundary).';
  END IF;
  SELECT ST_Union(model._loop_polygon(hr_id, b.vertex_ids, srid)) INTO inner_polys
    FROM hr_model.borders b WHERE b.model_id = hr_id AND b.border_set = zone_c.border_set AND b.role = 'inner';
  IF inner_polys IS NULL THEN
    RAISE EXCEPTION 'HR model "%" has no inner border in border set "%"', hr_model, border_set
      USING ERRCODE = 'CL020',
            DETAIL = 'hr_model.borders has no row with role = ''inner'' for this model and set.',
            HINT = 'Draw the object outline along HR mesh edges and load it with role "inner".';
  END IF;
  RETURN ST_Difference(outer_poly, inner_polys);
END $$;
COMMENT ON FUNCTION model.zone_c(text, text) IS
  'Zone C (the collar) in plan view: the outer border polygon minus the inner border polygons of an HR model''s border set.';

-- Classify the HR faces of a run: zone C (collar) and zone A (object), found topologically:
-- flood fills over shared edges that never cross a border edge. Seeds are the faces on the
-- inner side of each directed border edge (loops are counter-clockwise, so "inner side" = left).
CREATE OR REPLACE FUNCTION model._classify_hr_faces(p_run_id bigint) RETURNS void
LANGUAGE plpgsql SET jit = off AS $$
DECLARE
  r model.runs;
  n_both bigint;
  n_collar bigint;
  flipped record;
  turns record;
BEGIN
  SELECT * INTO r FROM model.runs WHERE run_id = p_run_id;

  DROP TABLE IF EXISTS _border_edge;
  CREATE TEMP TABLE _border_edge ON COMMIT DROP AS
    SELECT b.role, e.u, e.v, least(e.u, e.v) AS a, greatest(e.u, e.v) AS b
      FROM hr_model.borders b,
           LATERAL (SELECT b.vertex_ids[i] AS u, b.vertex_ids[i % cardinality(b.vertex_ids) + 1] AS v
                      FROM generate_series(1, cardinality(b.vertex_ids)) i) e
     WHERE b.model_id = r.hr_model_id AND b.border_set = r.border_set;
  CREATE INDEX ON _border_edge (a, b);

  -- undirected edges of the HR faces, each with its face and opposite corner
  DROP TABLE IF EXISTS _hr_edge;
  CREATE TEMP TABLE _hr_edge ON COMMIT DROP AS
    SELECT least(e.u, e.v) AS a, greatest(e.u, e.v) AS b, e.u, e.v, e.w, f.face_id, false AS border
      FROM hr_model.faces f,
           LATERAL (VALUES (f.v1, f.v2, f.v3), (f.v2, f.v3, f.v1), (f.v3, f.v1, f.v2)) AS e(u, v, w)
     WHERE f.model_id = r.hr_model_id;
  CREATE INDEX ON _hr_edge (a, b);
  -- the flood fill must not cross border edges: flag them once instead of probing per step
  UPDATE _hr_edge e SET border = true FROM _border_edge be WHERE be.a = e.a AND be.b = e.b;
  ANALYZE _hr_edge;
  ANALYZE _border_edge;

  -- seeds: for each directed border edge u->v, the face u,v,w with w to the left of u->v; on an
  -- inner border also a face with w straight above the edge in plan (the foot of a vertical wall)
  DROP TABLE IF EXISTS _seed;
  CREATE TEMP TABLE _seed ON COMMIT DROP AS
    SELECT DISTINCT CASE WHEN be.role = 'outer' THEN 'C' ELSE 'A' END AS zone, e.face_id
      FROM _border_edge be
      JOIN _hr_edge e ON e.a = be.a AND e.b = be.b
      JOIN hr_model.points pu ON pu.model_id = r.hr_model_id AND pu.vertex_id = be.u
      JOIN hr_model.points pv ON pv.model_id = r.hr_model_id AND pv.vertex_id = be.v
      JOIN hr_model.points pw ON pw.model_id = r.hr_model_id AND pw.vertex_id = e.w
     WHERE (pv.x - pu.x) * (pw.y - pu.y) - (pv.y - pu.y) * (pw.x - pu.x) > 0
        OR (be.role = 'inner' AND (pv.x - pu.x) * (pw.y - pu.y) - (pv.y - pu.y) * (pw.x - pu.x) = 0);
  -- the collar also lies to the right of each inner edge
  INSERT INTO _seed
    SELECT DISTINCT 'C', e.face_id
      FROM _border_edge be
      JOIN _hr_edge e ON e.a = be.a AND e.b = be.b
      JOIN hr_model.points pu ON pu.model_id = r.hr_model_id AND pu.vertex_id = be.u
      JOIN hr_model.points pv ON pv.model_id = r.hr_model_id AND pv.vertex_id = be.v
      JOIN hr_model.points pw ON pw.model_id = r.hr_model_id AND pw.vertex_id = e.w
     WHERE be.role = 'inner' AND (pv.x - pu.x) * (pw.y - pu.y) - (pv.y - pu.y) * (pw.x - pu.x) < 0;

  -- face adjacency across non-border edges, built once set-based: the fill then costs one
  -- index probe per face instead of six
  DROP TABLE IF EXISTS _adj;
  CREATE TEMP TABLE _adj ON COMMIT DROP AS
    SELECT e.face_id, array_agg(n.face_id) AS nbrs
      FROM _hr_edge e JOIN _hr_edge n ON n.a = e.a AND n.b = e.b AND n.face_id <> e.face_id
     WHERE NOT e.border
     GROUP BY e.face_id;
  CREATE INDEX ON _adj (face_id) INCLUDE (nbrs);
  ANALYZE _adj;

  DROP TABLE IF EXISTS _fill;
  CREATE TEMP TABLE _fill ON COMMIT DROP AS
  WITH RECURSIVE fill(zone, face_id) AS (
      SELECT DISTINCT zone, face_id FROM _seed
    UNION
      SELECT fill.zone, unnest(a.nbrs)
        FROM fill JOIN _adj a ON a.face_id = fill.face_id
  )
  SELECT zone, face_id FROM fill;
  ANALYZE _fill;

  -- a face reached from both sides means the borders leak; the primary key of run_hr_faces
  -- detects it during the insert, saving a separate pass over the fill
  BEGIN
    INSERT INTO model.run_hr_faces (run_id, face_id, zone) SELECT p_run_id, face_id, zone FROM _fill;
  EXCEPTION WHEN unique_violation THEN
    SELECT count(*) INTO n_both FROM (SELECT face_id FROM _fill GROUP BY face_id HAVING count(*) > 1) s;
    RAISE EXCEPTION 'the inner borders do not separate the object from the collar'
      USING ERRCODE = 'CL021',
            DETAIL = format('%s HR faces are reachable both from the outer border and from inside an inner border.', n_both),
            HINT = 'Each inner border must be a closed loop of HR mesh edges around the whole object; check for gaps.';
  END;
  -- fresh rows: the lookups below plan well only with statistics (SKIP_LOCKED: see delta_z.sql)
  ANALYZE (SKIP_LOCKED) model.run_hr_faces;
  SELECT count(*) INTO n_collar FROM _fill WHERE zone = 'C';
  IF n_collar = 0 THEN
    RAISE EXCEPTION 'no HR collar faces between the borders'
      USING ERRCODE = 'CL021',
            DETAIL = 'No HR face lies between the outer border and the inner borders.',
            HINT = 'Check that the inner borders lie inside the outer border and that the loops run counter-clockwise.';
  END IF;

  -- a 2.5D collar has every face turning the same way in plan; a flipped or vertical face is a
  -- fold. One pass counts both turns; the location is looked up only when there is a fold.
  SELECT count(*) FILTER (WHERE t > 0) AS ccw, count(*) FILTER (WHERE t < 0) AS cw,
         count(*) FILTER (WHERE t = 0) AS flat INTO turns
    FROM (SELECT (f.bx - f.ax) * (f.cy - f.ay) - (f.by - f.ay) * (f.cx - f.ax) AS t
            FROM _fill z JOIN hr_model.faces f ON f.model_id = r.hr_model_id AND f.face_id = z.face_id
           WHERE z.zone = 'C') a;
  SELECT least(turns.ccw, turns.cw) + turns.flat AS n, NULL::text AS at INTO flipped;
  IF flipped.n > 0 THEN
    SELECT min(ST_AsText(ST_Centroid(f.geom))) INTO flipped.at
      FROM _fill z JOIN hr_model.faces f ON f.model_id = r.hr_model_id AND f.face_id = z.face_id
     WHERE z.zone = 'C' AND sign((f.bx - f.ax) * (f.cy - f.ay) - (f.by - f.ay) * (f.cx - f.ax))
                            <> CASE WHEN turns.ccw >= turns.cw THEN 1 ELSE -1 END;
  END IF;
  IF flipped.n > 0 THEN
    RAISE EXCEPTION 'the HR collar is not 2.5D: % collar faces are folded over or vertical in plan', flipped.n
      USING ERRCODE = 'CL031',
            DETAIL = format('First near %s. The collar must be a height field; only the object inside the inner borders may be 3D.', flipped.at),
            HINT = 'Move the inner border outward so that walls, overhangs and folds lie inside it.';
  END IF;
END $$;
