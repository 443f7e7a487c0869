-- Step 1b: the imported LR faces and the vertical projections both ways (eq. 1: dz = z_high - z_low).
-- A z lookup finds candidate triangles through the GiST index on box(geom) and tests them
-- with barycentric arithmetic on the corner columns (no geometry functions per candidate).
-- SQLSTATE CL030: a vertex with no face of the other model under / over it.

-- Height at (x, y) of the triangle with corners a, b, c, or NULL when (x, y) is outside it.
-- Coordinates are taken relative to c so georeferenced values keep their precision. One
-- expression without FROM, so PostgreSQL inlines it into the lookup query (a function call per
-- candidate triangle cost 4x the index probe).
CREATE OR REPLACE FUNCTION model._tri_z(x float8, y float8,
    ax float8, ay float8, az float8, bx float8, by float8, bz float8, cx float8, cy float8, cz float8)
RETURNS float8 LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
  SELECT CASE
    WHEN ((by - cy) * (ax - cx) + (cx - bx) * (ay - cy)) = 0 THEN NULL
    WHEN sign((by - cy) * (ax - cx) + (cx - bx) * (ay - cy)) * ((by - cy) * (x - cx) + (cx - bx) * (y - cy))
           >= -1e-12 * abs((by - cy) * (ax - cx) + (cx - bx) * (ay - cy))
     AND sign((by - cy) * (ax - cx) + (cx - bx) * (ay - cy)) * ((cy - ay) * (x - cx) + (ax - cx) * (y - cy))
           >= -1e-12 * abs((by - cy) * (ax - cx) + (cx - bx) * (ay - cy))
     AND sign((by - cy) * (ax - cx) + (cx - bx) * (ay - cy)) * (((by - cy) * (ax - cx) + (cx - bx) * (ay - cy))
           - ((by - cy) * (x - cx) + (cx - bx) * (y - cy)) - ((cy - ay) * (x - cx) + (ax - cx) * (y - cy)))
           >= -1e-12 * abs((by - cy) * (ax - cx) + (cx - bx) * (ay - cy))
    THEN cz + (((by - cy) * (x - cx) + (cx - bx) * (y - cy)) * (az - cz)
             + ((cy - ay) * (x - cx) + (ax - cx) * (y - cy)) * (bz - cz))
             / ((by - cy) * (ax - cx) + (cx - bx) * (ay - cy))
  END
$$;

-- bitmap scans cost 2x per probe here (one heap page per candidate): plain index scans instead
-- p_lr_version: the terrain version to read (model.run_step_one passes the one it fixed)
DROP FUNCTION IF EXISTS model._project_heights(bigint);
CREATE OR REPLACE FUNCTION model._project_heights(p_run_id bigint, p_lr_version integer DEFAULT NULL) RETURNS void
LANGUAGE plpgsql SET jit = off SET enable_bitmapscan = off SET client_min_messages = warning AS $$
DECLARE
  r model.runs;
  zc geometry := model.zone_c((SELECT name FROM hr_model.models m JOIN model.runs x ON x.hr_model_id = m.model_id WHERE x.run_id = p_run_id),
                              (SELECT border_set FROM model.runs WHERE run_id = p_run_id));
  outer_box geometry;
  missing record;
BEGIN
  SELECT * INTO r FROM model.runs WHERE run_id = p_run_id;
  outer_box := ST_Envelope(zc);

  -- LR faces intersecting zone C or a border (the closure of zone C holds both borders) are
  -- imported (C); those inside an inner border only are under the object and dropped (A);
  -- all others are zone B.
  -- "Intersects" is taken with a margin of tol.merge + tol.on_segment (collar.tolerance, 2 mm):
  -- step 2 merges points that close, so a face that near zone C must be imported too.
  INSERT INTO model.run_lr_faces (run_id, face_id, zone)
  SELECT p_run_id, f.face_id, CASE WHEN ST_DWithin(f.geom, zc, 0.002) THEN 'C' ELSE 'A' END
    FROM lr_model.faces f
   WHERE f.model_id = r.lr_model_id AND f.geom && ST_Expand(outer_box, 0.002)
     AND model._alive(f.born, f.died, coalesce(p_lr_version, r.lr_version, model._newest_version(r.lr_model_id)))
     AND ST_DWithin(f.geom, ST_MakePolygon(ST_ExteriorRing(zc)), 0.002);

  INSERT INTO model.run_lr_points (run_id, vertex_id, in_zone_c)
  SELECT p_run_id, p.vertex_id, ST_Intersects(ST_Force2D(p.geom), zc)
    FROM (SELECT DISTINCT unnest(ARRAY[f.v1, f.v2, f.v3]) AS vertex_id
            FROM model.run_lr_faces s JOIN lr_model.faces f ON f.model_id = r.lr_model_id AND f.face_id = s.face_id
           WHERE s.run_id = p_run_id AND s.zone = 'C') v
    JOIN lr_model.points p ON p.model_id = r.lr_model_id AND p.vertex_id = v.vertex_id;

  -- SKIP_LOCKED: another worker's step 1 holding the ANALYZE lock until it commits must not
  -- make this one wait (parallel step 1); the planner then reads the PK index's actual range
  ANALYZE (SKIP_LOCKED) model.run_lr_faces;
  ANALYZE (SKIP_LOCKED) model.run_lr_points;
  -- the imported LR faces with their own small box index: probing it is 1.7x faster than the
  -- model's index (measured at 873k HR points), and independent of the size of a national TIN
  DROP TABLE IF EXISTS _lr_imported;
  CREATE TEMP TABLE _lr_imported ON COMMIT DROP AS
    SELECT f.face_id, f.ax, f.ay, f.az, f.bx, f.by, f.bz, f.cx, f.cy, f.cz, box(f.geom) AS bbox
      FROM model.run_lr_faces s JOIN lr_model.faces f ON f.model_id = r.lr_model_id AND f.face_id = s.face_id
     WHERE s.run_id = p_run_id AND s.zone = 'C';
  CREATE INDEX ON _lr_imported USING gist (bbox);
  ANALYZE _lr_imported;
  -- HR collar vertices get z_low from the LR surface below them. Dynamic SQL with literal ids
  -- gives a custom plan with partition pruning (a generic plan probed every partition).
  EXECUTE format($q$
  INSERT INTO model.run_hr_points (run_id, vertex_id, z_low)
  SELECT %1$s, p.vertex_id, lr.z
    FROM (SELECT DISTINCT unnest(ARRAY[f.v1, f.v2, f.v3]) AS vertex_id
            FROM model.run_hr_faces s JOIN hr_model.faces f ON f.model_id = %2$s AND f.face_id = s.face_id
           WHERE s.run_id = %1$s AND s.zone = 'C') v
    JOIN hr_model.points p ON p.model_id = %2$s AND p.vertex_id = v.vertex_id
    LEFT JOIN LATERAL (
      SELECT z FROM (
        SELECT model._tri_z(p.x, p.y, f.ax, f.ay, f.az, f.bx, f.by, f.bz, f.cx, f.cy, f.cz) AS z
          FROM _lr_imported f
         WHERE f.bbox @> box(point(p.x, p.y))) c
       WHERE z IS NOT NULL LIMIT 1) lr ON true
  $q$, p_run_id, r.hr_model_id, r.lr_model_id);

  SELECT count(*) AS n, min(format('(%s, %s)', p.x, p.y)) AS at INTO missing
    FROM model.run_hr_points h JOIN hr_model.points p ON p.model_id = r.hr_model_id AND p.vertex_id = h.vertex_id
   WHERE h.run_id = p_run_id AND h.z_low IS NULL;
  IF missing.n > 0 THEN
    RAISE EXCEPTION '% HR collar vertices have no LR face below them', missing.n
      USING ERRCODE = 'CL030',
            DETAIL = format('The LR model does not cover the collar; first uncovered vertex at %s.', missing.at),
            HINT = 'Load an LR model that covers the whole outer border, or draw the outer border inside the LR coverage.';
  END IF;

  -- LR vertices inside zone C get z_high from the HR collar above them (the zone C points are
  -- selected first: letting the planner drive the lookup from all LR points cost 40x)
  EXECUTE format($q$
  UPDATE model.run_lr_points l SET z_high = hr.z
    FROM (SELECT l2.vertex_id,
                 (SELECT z FROM (
                    SELECT model._tri_z(p.x, p.y, f.ax, f.ay, f.az, f.bx, f.by, f.bz, f.cx, f.cy, f.cz) AS z
                      FROM hr_model.faces f
                     WHERE f.model_id = %2$s AND f.geom ~ p.geom
                       AND EXISTS (SELECT 1 FROM model.run_hr_faces s
                                    WHERE s.run_id = %1$s AND s.face_id = f.face_id AND s.zone = 'C')) c
                   WHERE z IS NOT NULL LIMIT 1) AS z
            FROM model.run_lr_points l2
            JOIN lr_model.points p ON p.model_id = %3$s AND p.vertex_id = l2.vertex_id
           WHERE l2.run_id = %1$s AND l2.in_zone_c) hr
   WHERE l.run_id = %1$s AND l.vertex_id = hr.vertex_id
  $q$, p_run_id, r.hr_model_id, r.lr_model_id);

  SELECT count(*) AS n, min(format('(%s, %s)', p.x, p.y)) AS at INTO missing
    FROM model.run_lr_points l JOIN lr_model.points p ON p.model_id = r.lr_model_id AND p.vertex_id = l.vertex_id
   WHERE l.run_id = p_run_id AND l.in_zone_c AND l.z_high IS NULL;
  IF missing.n > 0 THEN
    RAISE EXCEPTION '% LR vertices inside zone C have no HR collar face above them', missing.n
      USING ERRCODE = 'CL030',
            DETAIL = format('The HR collar has a hole; first uncovered LR vertex at %s.', missing.at),
            HINT = 'Fill the hole in the HR mesh, or put it inside an inner border.';
  END IF;
END $$;
