-- Step 1b: the imported LR faces and the vertical projections both ways (eq. 1: dz = z_high - z_low).
-- A z lookup finds candidate triangles (by a plan grid for the HR collar vertices, by the HR
-- faces' GiST index for the few LR vertices in zone C) and tests them with barycentric
-- arithmetic on the corner columns (no geometry functions per candidate).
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

-- bitmap scans cost 2x per probe here (one heap page per candidate): plain index scans instead;
-- work_mem: the sort of the z_low candidates (~1M rows) stays in memory (it spilled at 64 MB).
-- Reads _collar_faces, the temp table model._classify_hr_faces leaves in the same transaction.
-- p_lr_version: the terrain version to read (model.run_step_one passes the one it fixed)
DROP FUNCTION IF EXISTS model._project_heights(bigint);
CREATE OR REPLACE FUNCTION model._project_heights(p_run_id bigint, p_lr_version integer DEFAULT NULL) RETURNS void
LANGUAGE plpgsql SET jit = off SET enable_bitmapscan = off SET client_min_messages = warning SET work_mem = '256MB' AS $$
DECLARE
  r model.runs;
  zc geometry := model.zone_c((SELECT name FROM hr_model.models m JOIN model.runs x ON x.hr_model_id = m.model_id WHERE x.run_id = p_run_id),
                              (SELECT border_set FROM model.runs WHERE run_id = p_run_id));
  outer_box geometry;
  missing record;
  grid record;
  n_rows int8;
  n_hr bigint;
  found record;
  part text := 'run_hr_points_r' || p_run_id;  -- this run's partition (model.run_step_one)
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

  -- the imported LR faces with their corners, for the lookups below (temp table: analysed here,
  -- independent of the size of a national TIN)
  DROP TABLE IF EXISTS _lr_imported;
  CREATE TEMP TABLE _lr_imported ON COMMIT DROP AS
    SELECT f.face_id, f.v1, f.v2, f.v3, f.ax, f.ay, f.az, f.bx, f.by, f.bz, f.cx, f.cy, f.cz
      FROM model.run_lr_faces s JOIN lr_model.faces f ON f.model_id = r.lr_model_id AND f.face_id = s.face_id
     WHERE s.run_id = p_run_id AND s.zone = 'C';
  ANALYZE _lr_imported;

  INSERT INTO model.run_lr_points (run_id, vertex_id, in_zone_c)
  SELECT p_run_id, p.vertex_id, ST_Intersects(ST_Force2D(p.geom), zc)
    FROM (SELECT DISTINCT unnest(ARRAY[f.v1, f.v2, f.v3]) AS vertex_id FROM _lr_imported f) v
    JOIN lr_model.points p ON p.model_id = r.lr_model_id AND p.vertex_id = v.vertex_id;

  -- SKIP_LOCKED: another worker's step 1 holding the ANALYZE lock until it commits must not
  -- make this one wait (parallel step 1). The lookups below read temp tables analysed here, so
  -- their plans never depend on whether these statistics were taken.
  ANALYZE (SKIP_LOCKED) model.run_lr_faces;
  ANALYZE (SKIP_LOCKED) model.run_lr_points;
  PERFORM model._step_progress(0.7);

  -- HR collar vertices get z_low from the LR surface below them, in one set-based statement:
  -- the imported LR faces are registered in the cells of a plan grid (cell side = their median
  -- box side, so a typical face covers 1-4 cells) and each vertex is tested, with barycentric
  -- arithmetic, against the faces of its own cell only (a hash join). One GiST probe per
  -- vertex cost 7 us, the whole lookup 20 s at 873k vertices (bench/results.md). A face
  -- spanning more than 64 cells (a huge triangle among small ones) is left out of the grid:
  -- the vertices the grid does not place are looked up through a GiST index afterwards, so a
  -- mixed TIN costs no more than that. A vertex on a shared edge takes the face with the
  -- smallest id. Dynamic SQL with literal ids: a custom plan with partition pruning.
  SELECT min(least(f.ax, f.bx, f.cx)) AS x0, min(least(f.ay, f.by, f.cy)) AS y0,
         max(greatest(f.ay, f.by, f.cy)) AS y1,
         percentile_cont(0.5) WITHIN GROUP (ORDER BY greatest(greatest(f.ax, f.bx, f.cx) - least(f.ax, f.bx, f.cx),
                                                              greatest(f.ay, f.by, f.cy) - least(f.ay, f.by, f.cy))) AS side
    INTO grid
    FROM _lr_imported f;
  grid.side := CASE WHEN grid.side > 0 THEN grid.side ELSE 1.0 END;
  n_rows := floor((grid.y1 - grid.y0) / grid.side)::int8 + 2;
  DROP TABLE IF EXISTS _lr_cell;
  -- cells half-open on the box's upper side (a face whose box ends on a grid line is not in the
  -- next cell: a vertex on that line lies on the face's edge, which the face beyond shares)
  -- Each cell row carries its face's barycentric coefficients, normalised to a positive
  -- determinant ad (model._tri_z's arithmetic, rearranged: the same float results, as a sign
  -- flip is exact), so the test per candidate is two dot products, not _tri_z's repeated
  -- determinant (the candidate tests were 1.6 of the lookup's 1.9 s at 873k vertices).
  CREATE TEMP TABLE _lr_cell ON COMMIT DROP AS
    SELECT i * n_rows + j AS cell, f.face_id, f.cx, f.cy, f.cz,
           sd.s * (f.by - f.cy) AS k1x, sd.s * (f.cx - f.bx) AS k1y, sd.s * (f.cy - f.ay) AS k2x,
           sd.s * (f.ax - f.cx) AS k2y, sd.s * dd.d AS ad, f.az - f.cz AS dza, f.bz - f.cz AS dzb
      FROM _lr_imported f,
           LATERAL (SELECT (f.by - f.cy) * (f.ax - f.cx) + (f.cx - f.bx) * (f.ay - f.cy) AS d) dd,
           LATERAL (SELECT sign(dd.d) AS s) sd,
           LATERAL (SELECT floor((least(f.ax, f.bx, f.cx) - grid.x0) / grid.side)::int8 AS i0,
                           ceil((greatest(f.ax, f.bx, f.cx) - grid.x0) / grid.side)::int8 - 1 AS i1,
                           floor((least(f.ay, f.by, f.cy) - grid.y0) / grid.side)::int8 AS j0,
                           ceil((greatest(f.ay, f.by, f.cy) - grid.y0) / grid.side)::int8 - 1 AS j1) b,
           generate_series(b.i0, greatest(b.i0, b.i1)) i,
           generate_series(b.j0, greatest(b.j0, b.j1)) j
     WHERE dd.d <> 0 AND (greatest(b.i0, b.i1) - b.i0 + 1) * (greatest(b.j0, b.j1) - b.j0 + 1) <= 64;
  ANALYZE _lr_cell;
  -- the collar vertices (the corners of the collar faces) as the complement of what the other
  -- faces hold alone: every face is a collar face or one of _not_c, so a referenced point is a
  -- collar vertex unless all its faces are in _not_c. The corners of _not_c (the object: 254k
  -- faces at 1M HR vertices), less those a collar face holds too (the inner border's vertices:
  -- one probe of a hash of the former per collar corner), and the unreferenced vertices the load
  -- recorded (hr_model.mesh_problems, which the CL032 check trusts the same way) are left out
  -- of one scan of the points. The distinct of the 5.2M collar corners it replaces (as a table,
  -- or a hash semi join of the points with them) cost 2.5-3 s at 873k collar vertices.
  DROP TABLE IF EXISTS _vn;
  CREATE TEMP TABLE _vn ON COMMIT DROP AS
    SELECT DISTINCT c.v FROM _not_c n, LATERAL (VALUES (n.v1), (n.v2), (n.v3)) AS c(v);
  ANALYZE _vn;
  DROP TABLE IF EXISTS _hr_excluded;
  EXECUTE format($q$
  CREATE TEMP TABLE _hr_excluded ON COMMIT DROP AS
    SELECT v FROM _vn
    EXCEPT ALL
    SELECT DISTINCT c.v FROM (SELECT v1 AS v FROM _collar_faces UNION ALL SELECT v2 FROM _collar_faces
                              UNION ALL SELECT v3 FROM _collar_faces) c JOIN _vn USING (v)
    UNION ALL
    SELECT p.element_id FROM hr_model.mesh_problems p WHERE p.model_id = %1$s AND p.kind = 'unreferenced_vertex'
  $q$, r.hr_model_id);
  ANALYZE _hr_excluded;
  -- the collar vertices with their z_low in one statement, each vertex left-joined with the
  -- faces of its grid cell: one no face of the grid holds gets z_low NULL, filled below. Rows
  -- come out in vertex order (the key of the partition is built in that order, and the worker
  -- reads them through it).
  n_rows := coalesce(n_rows, 1);
  EXECUTE format($q$
  WITH ins AS (
    INSERT INTO model.%6$I (run_id, vertex_id, z_low)
    SELECT DISTINCT ON (h.vertex_id) %1$s, h.vertex_id, f.cz + (
             (f.k1x * (h.x - f.cx) + f.k1y * (h.y - f.cy)) * f.dza + (f.k2x * (h.x - f.cx) + f.k2y * (h.y - f.cy)) * f.dzb) / f.ad
      FROM hr_model.points h
      LEFT JOIN _lr_cell f
        ON f.cell = floor((h.x - %2$s) / %3$s)::int8 * %4$s + floor((h.y - %5$s) / %3$s)::int8
       AND f.k1x * (h.x - f.cx) + f.k1y * (h.y - f.cy) >= -1e-12 * f.ad
       AND f.k2x * (h.x - f.cx) + f.k2y * (h.y - f.cy) >= -1e-12 * f.ad
       AND f.ad - (f.k1x * (h.x - f.cx) + f.k1y * (h.y - f.cy)) - (f.k2x * (h.x - f.cx) + f.k2y * (h.y - f.cy)) >= -1e-12 * f.ad
     WHERE h.model_id = %7$s
       AND NOT EXISTS (SELECT 1 FROM _hr_excluded e WHERE e.v = h.vertex_id)
     ORDER BY h.vertex_id, f.face_id
    RETURNING z_low IS NULL AS missing)
  SELECT count(*) AS n, count(*) FILTER (WHERE missing) AS missing FROM ins
  $q$, p_run_id, coalesce(grid.x0, 0), grid.side, n_rows, coalesce(grid.y0, 0), part, r.hr_model_id) INTO found;
  n_hr := found.n;
  DROP TABLE IF EXISTS _hr_collar_count;
  CREATE TEMP TABLE _hr_collar_count ON COMMIT DROP AS SELECT n_hr AS n;
  PERFORM model._step_progress(0.8);
  IF found.missing > 0 THEN  -- vertices under faces left out of the grid (or under no face)
    CREATE INDEX ON _lr_imported USING gist (box(point(least(ax, bx, cx), least(ay, by, cy)),
                                                 point(greatest(ax, bx, cx), greatest(ay, by, cy))));
    EXECUTE format($q$
    UPDATE model.%2$I z SET z_low = lr.z
      FROM hr_model.points h
      CROSS JOIN LATERAL (
        SELECT z FROM (
          SELECT f.face_id, model._tri_z(h.x, h.y, f.ax, f.ay, f.az, f.bx, f.by, f.bz, f.cx, f.cy, f.cz) AS z
            FROM _lr_imported f
           WHERE box(point(least(f.ax, f.bx, f.cx), least(f.ay, f.by, f.cy)),
                     point(greatest(f.ax, f.bx, f.cx), greatest(f.ay, f.by, f.cy))) @> box(point(h.x, h.y), point(h.x, h.y))) c
         WHERE z IS NOT NULL ORDER BY face_id LIMIT 1) lr
     WHERE z.z_low IS NULL AND h.model_id = %1$s AND h.vertex_id = z.vertex_id
    $q$, r.hr_model_id, part);
    EXECUTE format('SELECT count(*) AS n, min(format(''(%%s, %%s)'', h.x, h.y)) AS at
                      FROM model.%I z JOIN hr_model.points h ON h.model_id = %s AND h.vertex_id = z.vertex_id
                     WHERE z.z_low IS NULL', part, r.hr_model_id) INTO missing;
    IF missing.n > 0 THEN
      RAISE EXCEPTION '% HR collar vertices have no LR face below them', missing.n
        USING ERRCODE = 'CL030',
              DETAIL = format('The LR model does not cover the collar; first uncovered vertex at %s.', missing.at),
              HINT = 'Load an LR model that covers the whole outer border, or draw the outer border inside the LR coverage.';
    END IF;
  END IF;
  PERFORM model._step_progress(0.9);

  -- LR vertices inside zone C get z_high from the HR collar above them: candidates from the HR
  -- faces' geometry index, collar membership (not in _not_c, the classification's complement
  -- of zone C) by an index probe per candidate (a scalar subquery, so the planner cannot turn it
  -- into a join driven by all collar faces: such a plan once probed 830k faces per LR vertex)
  EXECUTE format($q$
  UPDATE model.run_lr_points l SET z_high = hr.z
    FROM (SELECT l2.vertex_id,
                 (SELECT z FROM (
                    SELECT model._tri_z(p.x, p.y, f.ax, f.ay, f.az, f.bx, f.by, f.bz, f.cx, f.cy, f.cz) AS z
                      FROM hr_model.faces f
                     WHERE f.model_id = %2$s AND f.geom ~ p.geom
                       AND (SELECT 1 FROM _not_c n WHERE n.face_id = f.face_id LIMIT 1) IS NULL
                     OFFSET 0) c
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
