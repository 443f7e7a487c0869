-- Step 1a: borders, the zone C polygon, and the faces of each zone.
-- SQLSTATEs: CL020 border missing or invalid, CL022 border set 'auto' not detected yet, CL021 inner border does not separate object
-- from collar, CL031 collar is not 2.5D, CL033 HR faces across the outer border.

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

-- Side of corner (id, x, y) of a triangle relative to the line through border edge u -> v in plan:
-- 0 when the corner is u or v, 1 / -1 when it lies left / right of the line by more than a margin
-- far above the float error of the cross product (coordinates relative to u), NULL when too close
-- to tell. Arithmetic only, so PostgreSQL inlines it.
CREATE OR REPLACE FUNCTION model._side_of_edge(id integer, x float8, y float8,
    u integer, ux float8, uy float8, v integer, vx float8, vy float8) RETURNS integer
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
  SELECT CASE WHEN id = u OR id = v THEN 0
              WHEN (vx - ux) * (y - uy) - (vy - uy) * (x - ux)
                   > 1e-9 * (abs(vx - ux) + abs(vy - uy)) * (abs(x - ux) + abs(y - uy)) THEN 1
              WHEN (vx - ux) * (y - uy) - (vy - uy) * (x - ux)
                   < -1e-9 * (abs(vx - ux) + abs(vy - uy)) * (abs(x - ux) + abs(y - uy)) THEN -1 END
$$;

-- A triangle (non-degenerate in plan) whose corners all lie on one closed side of the line
-- through u -> v, those on the line being u or v themselves, has its interior strictly on that
-- side: it cannot cross the segment. The exact test (ST_Relate, GEOS) is left for the rest; at
-- 1M HR vertices it had run on ~10 candidate faces per outer border edge, 6 s under load.
CREATE OR REPLACE FUNCTION model._beside_segment(a integer, ax float8, ay float8, b integer, bx float8, by float8,
    c integer, cx float8, cy float8, u integer, ux float8, uy float8, v integer, vx float8, vy float8) RETURNS boolean
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
  SELECT coalesce((model._side_of_edge(a, ax, ay, u, ux, uy, v, vx, vy) >= 0 AND model._side_of_edge(b, bx, by, u, ux, uy, v, vx, vy) >= 0
                   AND model._side_of_edge(c, cx, cy, u, ux, uy, v, vx, vy) >= 0)
                  OR (model._side_of_edge(a, ax, ay, u, ux, uy, v, vx, vy) <= 0 AND model._side_of_edge(b, bx, by, u, ux, uy, v, vx, vy) <= 0
                      AND model._side_of_edge(c, cx, cy, u, ux, uy, v, vx, vy) <= 0), false)
$$;

-- Refuse HR faces lying across the outer border in plan (CL033), the object's fill (_fill) aside.
-- The outer border runs along HR mesh edges, so no face of the mesh it was drawn on crosses it;
-- a face that does belongs to another HR component over it (typically an island of scan debris
-- straddling the border). Classified by its centroid such a face would put HR vertices outside
-- the outer border into zone C (or cut the island along no mesh edge), so the input is refused
-- rather than guessed. Faces vertical in plan are left to the 2.5D check (a wall standing on
-- the border edge meets its segment, but crosses nothing). One index probe per outer border
-- edge (like the seeds), not a pass over the faces. The index's boxes are float4: at
-- georeferenced y ~ 5,150,000 m a step of 0.5 m, so a 5 cm border edge drew ~117 candidate faces
-- (a band of rows of the mesh) where ~6 overlap it; the exact float8 box test on the corner
-- columns drops the rest before the side tests (CL033 1.35/0.92 -> 0.36/0.57 s at 1M HR vertices,
-- interleaved runs at load 3.5).
CREATE OR REPLACE FUNCTION model._refuse_faces_over_outer_border(hr_id bigint) RETURNS void
LANGUAGE plpgsql AS $$
DECLARE
  hit record;
BEGIN
  EXECUTE format($q$
  WITH crossing AS (
    SELECT DISTINCT f.face_id, f.geom
      FROM _border_edge be
      JOIN hr_model.points pu ON pu.model_id = %1$s AND pu.vertex_id = be.u
      JOIN hr_model.points pv ON pv.model_id = %1$s AND pv.vertex_id = be.v
      CROSS JOIN LATERAL (SELECT ST_MakeLine(ST_Force2D(pu.geom), ST_Force2D(pv.geom)) AS seg) s
      JOIN hr_model.faces f ON f.model_id = %1$s AND f.geom && s.seg
     WHERE be.role = 'outer'
       AND greatest(f.ax, f.bx, f.cx) >= least(pu.x, pv.x) AND least(f.ax, f.bx, f.cx) <= greatest(pu.x, pv.x)
       AND greatest(f.ay, f.by, f.cy) >= least(pu.y, pv.y) AND least(f.ay, f.by, f.cy) <= greatest(pu.y, pv.y)
       AND NOT EXISTS (SELECT 1 FROM _fill x WHERE x.face_id = f.face_id)
       AND (f.bx - f.ax) * (f.cy - f.ay) - (f.by - f.ay) * (f.cx - f.ax) <> 0
       AND CASE WHEN model._beside_segment(f.v1, f.ax, f.ay, f.v2, f.bx, f.by, f.v3, f.cx, f.cy, be.u, pu.x, pu.y, be.v, pv.x, pv.y)
                THEN false ELSE ST_Relate(ST_Force2D(f.geom), s.seg, 'T********') END)
  SELECT count(*) AS n,
         (SELECT ST_AsText(ST_Centroid(ST_Force2D(c.geom))) FROM crossing c ORDER BY c.face_id LIMIT 1) AS at
    FROM crossing
  $q$, hr_id) INTO hit;
  IF hit.n > 0 THEN
    RAISE EXCEPTION 'HR faces cross the outer border in plan: % faces', hit.n
      USING ERRCODE = 'CL033',
            DETAIL = format('First near %s. The outer border runs along HR mesh edges, so a face across it belongs to another part of the HR mesh lying over the border (for example scan debris straddling it): it is neither wholly in zone C nor wholly outside.', hit.at),
            HINT = 'Delete the stray faces from the HR mesh (collar load hr FILE --replace), or draw the outer border so that it passes clear of them.';
  END IF;
END $$;

-- Classify the HR faces of a run: zone A (object) topologically, zone C (collar) set-based.
--
-- The object is flood-filled from the inner side of its borders over shared non-border edges
-- (faces inside an inner border, and any overhang joined to them). Only the faces near the
-- object take part: a window around the inner borders, doubled while the fill touches its
-- rim, so the cost follows the object (thousands of faces), not the scan (millions). Zone C
-- is then every other face whose centroid lies inside the outer border in plan, in one pass
-- that also counts the faces' turns for the 2.5D check. Faces outside the outer border are far
-- HR: the mesh beyond a drawn border, and separate HR islands (scan debris) also when the outer
-- border is the HR boundary. An island inside the ring is collar data by plan position (the
-- paper's annular domain A) and meets the 2.5D check; one across the outer border is refused
-- (CL033). Faces inside an inner border that the fill did not reach (loose fragments under the
-- object) belong to neither zone.
-- A leak (the inner borders do not close the object off) shows as the fill reaching a face on
-- the collar side of a border edge. Measured at 1M HR vertices (2M faces): 35 s for the former
-- fill over all faces, see bench/results.md for this one.
-- work_mem: the sorts of the window's 910k half-edges (the shared-edge pairs, then the neighbour arrays:
-- 67-74 MB each at 1M HR vertices) stay in memory;
-- parallel_tuple_cost / parallel_setup_cost: see zone C's pass below.
CREATE OR REPLACE FUNCTION model._classify_hr_faces(p_run_id bigint) RETURNS void
LANGUAGE plpgsql SET jit = off SET client_min_messages = warning SET work_mem = '256MB' SET parallel_tuple_cost = 0.001 SET parallel_setup_cost = 10 AS $$
DECLARE
  r model.runs;
  hr_srid integer;
  n_both bigint;
  n_collar bigint;
  n_rim bigint;
  win record;
  margin float8;
  attempt integer := 0;
  inner_polys geometry;
  outer_poly geometry;
  padded geometry;
  cell float8;
  flipped record;
  turns record;
  hashagg text;
BEGIN
  SELECT * INTO r FROM model.runs WHERE run_id = p_run_id;
  SELECT m.srid INTO hr_srid FROM hr_model.models m WHERE m.model_id = r.hr_model_id;

  DROP TABLE IF EXISTS _border_edge;
  CREATE TEMP TABLE _border_edge ON COMMIT DROP AS
    SELECT b.role, e.u, e.v, least(e.u, e.v)::int8 * 2654435761 + greatest(e.u, e.v) AS key
      FROM hr_model.borders b,
           LATERAL (SELECT b.vertex_ids[i] AS u, b.vertex_ids[i % cardinality(b.vertex_ids) + 1] AS v
                      FROM generate_series(1, cardinality(b.vertex_ids)) i) e
     WHERE b.model_id = r.hr_model_id AND b.border_set = r.border_set;
  CREATE INDEX ON _border_edge (key);
  ANALYZE _border_edge;

  PERFORM model._step_progress(0.05);

  -- the window: the inner borders' plan box plus a margin. The object's faces lie in that box
  -- unless they overhang the border, so any margin keeps them off the rim; 2 % leaves room for
  -- eaves and the like before the window has to grow. (The former 10 % made the window 427k
  -- faces for an object of 254k at 1M HR vertices: 304k with 2 %, and every statement up to
  -- the fill scales with it.)
  EXECUTE format($q$
  SELECT min(p.x) AS x0, min(p.y) AS y0, max(p.x) AS x1, max(p.y) AS y1
    FROM (SELECT DISTINCT u FROM _border_edge WHERE role = 'inner') be
    JOIN hr_model.points p ON p.model_id = %1$s AND p.vertex_id = be.u
  $q$, r.hr_model_id) INTO win;
  margin := 0.02 * greatest(win.x1 - win.x0, win.y1 - win.y0) + 1e-6;
  LOOP
    attempt := attempt + 1;
    DROP TABLE IF EXISTS _k;
    DROP TABLE IF EXISTS _adj;
    DROP TABLE IF EXISTS _fill;
    -- after four doublings the window is the whole model (no rim)
    EXECUTE format($q$
    CREATE TEMP TABLE _k ON COMMIT DROP AS
      SELECT f.face_id, f.v1, f.v2, f.v3,
             least(f.v1, f.v2)::int8 * 2654435761 + greatest(f.v1, f.v2) AS k1,
             least(f.v2, f.v3)::int8 * 2654435761 + greatest(f.v2, f.v3) AS k2,
             least(f.v3, f.v1)::int8 * 2654435761 + greatest(f.v3, f.v1) AS k3,
             (f.ax + f.bx + f.cx) / 3 AS gx, (f.ay + f.by + f.cy) / 3 AS gy,
             %6$s AND NOT (least(f.ax, f.bx, f.cx) > %2$s AND greatest(f.ax, f.bx, f.cx) < %4$s
                           AND least(f.ay, f.by, f.cy) > %3$s AND greatest(f.ay, f.by, f.cy) < %5$s) AS rim
        FROM hr_model.faces f
       WHERE f.model_id = %1$s AND (NOT %6$s OR f.geom && ST_MakeEnvelope(%2$s, %3$s, %4$s, %5$s, %7$s))
    $q$, r.hr_model_id, win.x0 - margin, win.y0 - margin, win.x1 + margin, win.y1 + margin, (attempt <= 4)::text, hr_srid);
    -- face adjacency across non-border edges inside the window, built once set-based (one
    -- index probe per face in the fill instead of six); an edge is one int8 key, a Knuth
    -- multiplier keeping it unique and its hash spread (int8 hashing folds the two 32-bit
    -- halves together: a key a << 32 | b collided for neighbouring ids, 11 s for 130k edges).
    -- The window's half-edges are a stream over _k's three keys, read twice (seeds, pairs),
    -- not a table of their own (writing 1.28M rows cost 0.7 s at 1M HR vertices).
    -- seeds: for each directed border edge u->v the face u,v,w with w to its left is on the
    -- loop's inside (loops run counter-clockwise); on an inner border a face with w straight
    -- above the edge (the foot of a vertical wall) is the object's too. A: inside an inner
    -- border; C: outside an inner border or inside the outer one; O: outside the outer border.
    -- The faces holding a border edge are found by its key among the window's edges: every
    -- face on an inner border lies in the window, and the seeds on the outer border serve only
    -- to tell whether the fill, which never leaves the window, reached one. (One GiST probe per
    -- border edge had read ~120 candidate faces each where walls stand on the border: 1.6-3.7 s
    -- at 1M HR vertices.)
    DROP TABLE IF EXISTS _seed;
    EXECUTE format($q$
    CREATE TEMP TABLE _seed ON COMMIT DROP AS
      SELECT DISTINCT CASE WHEN be.role = 'inner' AND t.turn >= 0 THEN 'A'
                           WHEN be.role = 'outer' AND t.turn < 0 THEN 'O' ELSE 'C' END AS zone, f.face_id
        FROM _border_edge be
        JOIN (SELECT k.face_id, e.key FROM _k k, LATERAL (VALUES (k.k1), (k.k2), (k.k3)) AS e(key)) e ON e.key = be.key
        JOIN hr_model.faces f ON f.model_id = %1$s AND f.face_id = e.face_id
        JOIN hr_model.points pu ON pu.model_id = %1$s AND pu.vertex_id = be.u
        JOIN hr_model.points pv ON pv.model_id = %1$s AND pv.vertex_id = be.v
        CROSS JOIN LATERAL (SELECT CASE WHEN f.v1 NOT IN (be.u, be.v) THEN f.ax
                                        WHEN f.v2 NOT IN (be.u, be.v) THEN f.bx ELSE f.cx END AS x,
                                   CASE WHEN f.v1 NOT IN (be.u, be.v) THEN f.ay
                                        WHEN f.v2 NOT IN (be.u, be.v) THEN f.by ELSE f.cy END AS y) w
        CROSS JOIN LATERAL (SELECT (pv.x - pu.x) * (w.y - pu.y) - (pv.y - pu.y) * (w.x - pu.x) AS turn) t
       WHERE t.turn <> 0 OR be.role = 'inner'
    $q$, r.hr_model_id);
    -- the edges two window faces share (an edge of three or more faces joins none of them)
    DROP TABLE IF EXISTS _pair;
    CREATE TEMP TABLE _pair ON COMMIT DROP AS
      SELECT e.key, min(k.face_id) AS f1, max(k.face_id) AS f2
        FROM _k k, LATERAL (VALUES (k.k1), (k.k2), (k.k3)) AS e(key)
       WHERE NOT EXISTS (SELECT 1 FROM _border_edge be WHERE be.key = e.key)
       GROUP BY e.key HAVING count(*) = 2;
    ANALYZE _pair;
    -- one row per face with its neighbours as an array: the fill probes the index once per face
    -- and reads one heap tuple (a row per neighbour pair read three, the temp table's visibility
    -- map being unset; the fill was 4.7-10 s of step 1 at 1M that way). Grouped by sorting, not
    -- hashing: a hash aggregate of array_agg spilled to disk (5 batches at work_mem 64MB and
    -- 256MB alike, the planner estimating 200 groups) and took 2.2 s at 1M HR vertices (910k
    -- rows); three hash joins of each face's keys with the pairs took 1.8-1.9 s, the sort
    -- 0.5-1.1 s (interleaved runs at load 4.8).
    hashagg := current_setting('enable_hashagg');
    PERFORM set_config('enable_hashagg', 'off', true);
    CREATE TEMP TABLE _adj ON COMMIT DROP AS
      SELECT x.face_id, array_agg(x.nbr) AS nbrs
        FROM (SELECT f1 AS face_id, f2 AS nbr FROM _pair UNION ALL SELECT f2, f1 FROM _pair) x
       GROUP BY x.face_id;
    PERFORM set_config('enable_hashagg', hashagg, true);
    CREATE INDEX ON _adj (face_id);
    ANALYZE _adj;
    CREATE TEMP TABLE _fill ON COMMIT DROP AS
    WITH RECURSIVE fill(face_id) AS (
        SELECT face_id FROM _seed WHERE zone = 'A'
      UNION
        SELECT unnest(a.nbrs) FROM fill JOIN _adj a ON a.face_id = fill.face_id
    )
    SELECT face_id FROM fill;
    CREATE INDEX ON _fill (face_id);
    ANALYZE _fill;

    -- reaching the collar side of a border edge means the borders leak (fail at once: a leaking
    -- fill would otherwise grow the window over the whole scan)
    SELECT count(*) INTO n_both FROM _fill f WHERE EXISTS (SELECT 1 FROM _seed s WHERE s.zone IN ('C', 'O') AND s.face_id = f.face_id);
    IF n_both > 0 THEN
      RAISE EXCEPTION 'the inner borders do not separate the object from the collar'
        USING ERRCODE = 'CL021',
              DETAIL = format('%s HR faces are reachable both from inside an inner border and from the collar side of a border.', n_both),
              HINT = 'Each inner border must be a closed counter-clockwise loop of HR mesh edges around the whole object; check for gaps.';
    END IF;
    SELECT count(*) INTO n_rim FROM _fill f JOIN _k k ON k.face_id = f.face_id WHERE k.rim;
    PERFORM model._step_progress(0.35);
    EXIT WHEN n_rim = 0;
    margin := 2 * margin + greatest(win.x1 - win.x0, win.y1 - win.y0);
  END LOOP;

  -- not zone C: the object (the fill); faces not reached by the fill but lying inside an inner
  -- border (loose fragments under the object, in neither zone); faces outside the outer border
  -- with their corners: the projection (model._project_heights) takes the collar vertices as the
  -- points but those that only these faces hold
  SELECT ST_Union(model._loop_polygon(r.hr_model_id, b.vertex_ids, hr_srid)) INTO inner_polys
    FROM hr_model.borders b WHERE b.model_id = r.hr_model_id AND b.border_set = r.border_set AND b.role = 'inner';
  -- the outer border in plan bounds zone C always: when it runs along the HR boundary no seed
  -- lies outside it, yet a separate HR island (scan debris) can (the former test skipped this
  -- filter then, and took such an island as collar)
  SELECT model._loop_polygon(r.hr_model_id, b.vertex_ids, hr_srid) INTO outer_poly
    FROM hr_model.borders b WHERE b.model_id = r.hr_model_id AND b.border_set = r.border_set AND b.role = 'outer';
  padded := ST_Expand(ST_Envelope(outer_poly), 0.1 * greatest(ST_XMax(outer_poly) - ST_XMin(outer_poly), ST_YMax(outer_poly) - ST_YMin(outer_poly)) + 1.0);
  cell := greatest(ST_XMax(padded) - ST_XMin(padded), ST_YMax(padded) - ST_YMin(padded)) / 64;
  PERFORM model._refuse_faces_over_outer_border(r.hr_model_id);
  DROP TABLE IF EXISTS _not_c;
  EXECUTE format($q$
  CREATE TEMP TABLE _not_c ON COMMIT DROP AS
    -- the fill, and the faces the fill left out whose centroid lies inside an inner border, in
    -- one pass over the window (which holds every face with its centroid in the inner borders'
    -- box); the point-in-polygon test only for the faces not filled (50k of 304k at 1M HR
    -- vertices; the former bitmap scan of the inner borders' box in hr_model.faces read 284k
    -- rows of the big table again)
    SELECT k.face_id, k.v1, k.v2, k.v3
      FROM _k k LEFT JOIN _fill x ON x.face_id = k.face_id
     WHERE CASE WHEN x.face_id IS NOT NULL THEN true
                WHEN k.gx < ST_XMin($1) OR k.gx > ST_XMax($1) OR k.gy < ST_YMin($1) OR k.gy > ST_YMax($1) THEN false
                ELSE ST_Intersects($1, ST_SetSRID(ST_Point(k.gx, k.gy), %2$s)) END
    UNION ALL
    -- faces outside the outer border, through the geometry index: inside the outer border's box
    -- padded by a tenth, the centroids of the faces in the cells (64 x 64) that meet the band
    -- between box and border are tested against that band exactly; beyond the padded box every
    -- face is outside. Only a face vertical in plan has its centroid on the border: it counts as
    -- outside, far HR. (A point-in-polygon test of every face's centroid cost 3.3 s per 2M faces
    -- against a 4,000-vertex border; the former pieces of the plane minus the border, from
    -- ST_Subdivide by vertex count, each spanned the whole model when the border is a simple
    -- shape, and tested every face: 5-8 s at 2M faces.)
    SELECT f.face_id, f.v1, f.v2, f.v3
      FROM (SELECT g.geom, ST_XMin(g.geom) AS x0, ST_YMin(g.geom) AS y0, ST_XMax(g.geom) AS x1, ST_YMax(g.geom) AS y1
              FROM ST_SquareGrid($4, $3) g WHERE ST_Intersects(g.geom, $5) OFFSET 0) c
      JOIN hr_model.faces f ON f.model_id = %1$s AND f.geom && c.geom
     WHERE (f.ax + f.bx + f.cx) / 3 BETWEEN c.x0 AND c.x1 AND (f.ay + f.by + f.cy) / 3 BETWEEN c.y0 AND c.y1
       AND ST_Intersects($5, ST_SetSRID(ST_Point((f.ax + f.bx + f.cx) / 3, (f.ay + f.by + f.cy) / 3), %2$s))
    UNION ALL
    SELECT f.face_id, f.v1, f.v2, f.v3
      FROM (VALUES (ST_MakeEnvelope(ST_XMin($3) - 1e9, ST_YMin($3) - 1e9, ST_XMin($3), ST_YMax($3) + 1e9, %2$s)),
                   (ST_MakeEnvelope(ST_XMax($3), ST_YMin($3) - 1e9, ST_XMax($3) + 1e9, ST_YMax($3) + 1e9, %2$s)),
                   (ST_MakeEnvelope(ST_XMin($3) - 1e9, ST_YMin($3) - 1e9, ST_XMax($3) + 1e9, ST_YMin($3), %2$s)),
                   (ST_MakeEnvelope(ST_XMin($3) - 1e9, ST_YMax($3), ST_XMax($3) + 1e9, ST_YMax($3) + 1e9, %2$s))) AS far(box)
      JOIN hr_model.faces f ON f.model_id = %1$s AND f.geom && far.box
     WHERE (f.ax + f.bx + f.cx) / 3 < ST_XMin($3) OR (f.ax + f.bx + f.cx) / 3 > ST_XMax($3)
        OR (f.ay + f.by + f.cy) / 3 < ST_YMin($3) OR (f.ay + f.by + f.cy) / 3 > ST_YMax($3)
  $q$, r.hr_model_id, hr_srid) USING inner_polys, outer_poly, padded, cell, ST_Difference(padded, outer_poly);
  CREATE INDEX ON _not_c (face_id);
  ANALYZE _not_c;
  PERFORM model._step_progress(0.4);

  -- zone C in one pass over the faces, kept as a temp table for the projection
  -- (model._project_heights reads _collar_faces: going back from model.run_hr_faces to the
  -- faces cost one primary-key probe per collar face, 5 s at 1.7M faces). The faces left out
  -- are one array constant (a hashed <> ALL) rather than an anti-join with _not_c: a temp
  -- table is parallel-restricted, a constant is not, so the scan of the 2M faces runs in
  -- parallel workers (the function's parallel_tuple_cost lets the planner pass the 1.74M rows
  -- through the Gather): 3.7/4.5 -> 1.7/1.8 s at 1M HR vertices, interleaved runs at load 4.7.
  DROP TABLE IF EXISTS _collar_faces;
  EXECUTE format($q$
  CREATE TEMP TABLE _collar_faces ON COMMIT DROP AS
    SELECT f.face_id, f.v1, f.v2, f.v3, (f.bx - f.ax) * (f.cy - f.ay) - (f.by - f.ay) * (f.cx - f.ax) AS t
      FROM hr_model.faces f
     WHERE f.model_id = %1$s AND f.face_id <> ALL ($1)
  $q$, r.hr_model_id) USING (SELECT coalesce(array_agg(n.face_id), '{}') FROM _not_c n);  -- (<> ALL (NULL) is NULL)
  PERFORM model._step_progress(0.55);
  -- the turns of the collar faces in plan: a 2.5D collar has every face turning the same way;
  -- a flipped or vertical face is a fold
  SELECT count(*) FILTER (WHERE t > 0) AS ccw, count(*) FILTER (WHERE t < 0) AS cw,
         count(*) FILTER (WHERE t = 0) AS flat, count(*) AS n INTO turns FROM _collar_faces;
  n_collar := turns.n;
  IF n_collar = 0 THEN
    RAISE EXCEPTION 'no HR collar faces between the borders'
      USING ERRCODE = 'CL021',
            DETAIL = 'No HR face lies between the outer border and the inner borders.',
            HINT = 'Check that the inner borders lie inside the outer border and that the loops run counter-clockwise.';
  END IF;

  SELECT least(turns.ccw, turns.cw) + turns.flat AS n, NULL::text AS at INTO flipped;
  IF flipped.n > 0 THEN
    SELECT min(ST_AsText(ST_Centroid(f.geom))) INTO flipped.at
      FROM _collar_faces z JOIN hr_model.faces f ON f.model_id = r.hr_model_id AND f.face_id = z.face_id
     WHERE sign(z.t) <> CASE WHEN turns.ccw >= turns.cw THEN 1 ELSE -1 END;
    RAISE EXCEPTION 'the HR collar is not 2.5D: % collar faces are folded over or vertical in plan', flipped.n
      USING ERRCODE = 'CL031',
            DETAIL = format('First near %s. The collar must be a height field; only the object inside the inner borders may be 3D.', flipped.at),
            HINT = 'Move the inner border outward so that walls, overhangs and folds lie inside it.';
  END IF;

  -- the selection, once the input passed its checks, into the run's own partition
  -- (model.run_step_one made it in this transaction and attaches it at its end)
  EXECUTE format('INSERT INTO model.%I (run_id, face_id, zone) SELECT %s, face_id, ''A'' FROM _fill ORDER BY face_id',
                 'run_hr_faces_r' || p_run_id, p_run_id);
  EXECUTE format('INSERT INTO model.%I (run_id, face_id, zone) SELECT %s, face_id, ''C'' FROM _collar_faces',
                 'run_hr_faces_r' || p_run_id, p_run_id);
  PERFORM model._step_progress(0.65);
END $$;
