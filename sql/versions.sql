-- Terrain versions: apply a run to its LR model, list versions, revert, and name@N addressing.
-- Every face of every version lives once in the model's partition with born/died versions
-- (migrations/0009_versions.sql): an apply writes the transition and object faces and stamps
-- died on the faces they replace, a revert writes only the faces that differ. Nothing is ever
-- copied per version, so a version costs what the object changed, not the terrain's size.
-- SQLSTATEs: CL050 apply to an old version, CL051 no such version, CL052 collar on an earlier
-- object, CL053 the terrain changed under a run being applied.

-- 'dtm@3' -> ('dtm', 3); 'dtm' -> ('dtm', NULL). A model literally named 'x@3' keeps its name.
CREATE OR REPLACE FUNCTION model._split_version(model_name text, OUT name text, OUT version integer)
LANGUAGE plpgsql STABLE AS $$
BEGIN
  name := model_name;
  IF model_name ~ '^.+@[0-9]{1,9}$' AND NOT EXISTS (SELECT 1 FROM lr_model.models m WHERE m.name = model_name) THEN
    name := substring(model_name FROM '^(.+)@[0-9]+$');
    version := substring(model_name FROM '@([0-9]+)$')::integer;
  END IF;
END $$;

CREATE OR REPLACE FUNCTION model._newest_version(lr_id bigint) RETURNS integer
LANGUAGE sql STABLE AS $$
  SELECT coalesce(max(version), 1) FROM lr_model.versions WHERE model_id = lr_id
$$;

-- The model id of 'dtm@N', after checking that version N exists (called by model._model_id).
CREATE OR REPLACE FUNCTION model._lr_version_model_id(model_name text) RETURNS bigint
LANGUAGE plpgsql STABLE AS $$
DECLARE
  s record := model._split_version(model_name);
  id bigint;
  newest integer;
BEGIN
  SELECT m.model_id INTO id FROM lr_model.models m WHERE m.name = s.name;
  IF id IS NULL OR s.version IS NULL THEN
    RAISE EXCEPTION 'LR model "%" not found', model_name
      USING ERRCODE = 'CL010',
            DETAIL = format('No row in lr_model.models has name %L.', coalesce(s.name, model_name)),
            HINT = format('Load it first: collar load lr FILE.ply --name %s', coalesce(s.name, model_name));
  END IF;
  newest := model._newest_version(id);
  IF s.version < 1 OR s.version > newest THEN
    RAISE EXCEPTION 'LR model "%" has no version %', s.name, s.version
      USING ERRCODE = 'CL051',
            DETAIL = format('Its versions are 1 to %s (1 is the load; each apply or revert adds one).', newest),
            HINT = format('List them with: collar versions %s (SQL: SELECT * FROM model.versions(%L))', s.name, s.name);
  END IF;
  RETURN id;
END $$;

-- (model id, version) that a name means: 'dtm' is the newest version, 'dtm@N' version N.
CREATE OR REPLACE FUNCTION model.lr_version(lr_model text, OUT model_id bigint, OUT version integer)
LANGUAGE plpgsql STABLE AS $$
BEGIN
  model_id := model._model_id('lr', lr_model);
  version := coalesce((model._split_version(lr_model)).version, model._newest_version(model_id));
END $$;
COMMENT ON FUNCTION model.lr_version(text) IS
  'The model id and version number an LR model name means: ''dtm'' is the newest version, ''dtm@N'' version N.';

-- Faces of version v: born <= v < coalesce(died, infinity). Inlined into the caller's query.
CREATE OR REPLACE FUNCTION model._alive(born integer, died integer, v integer) RETURNS boolean
LANGUAGE sql IMMUTABLE PARALLEL SAFE AS $$
  SELECT born <= v AND (died IS NULL OR died > v)
$$;

-- Faces of version N of an LR model, for QGIS and ad-hoc SQL: SELECT * FROM model.lr_faces('dtm@2').
CREATE OR REPLACE FUNCTION model.lr_faces(lr_model text)
RETURNS TABLE (face_id integer, v1 integer, v2 integer, v3 integer, part smallint, run_id bigint, geom geometry)
LANGUAGE plpgsql STABLE AS $$
DECLARE lv record := model.lr_version(lr_model);
BEGIN
  RETURN QUERY SELECT f.face_id, f.v1, f.v2, f.v3, f.part, f.run_id, f.geom FROM lr_model.faces f
                WHERE f.model_id = lv.model_id AND model._alive(f.born, f.died, lv.version) ORDER BY f.face_id;
END $$;
COMMENT ON FUNCTION model.lr_faces(text) IS
  'The faces of an LR model version (''dtm'' newest, ''dtm@N''), with part (0 LR, 1 transition, 2 HR object) and the applying run.';

-- A load is version 1 (also after collar load --replace: a new model, never a new version).
CREATE OR REPLACE FUNCTION model._version_one() RETURNS trigger
LANGUAGE plpgsql AS $$
BEGIN
  IF TG_OP = 'INSERT' THEN
    INSERT INTO lr_model.versions (model_id, version, kind, n_faces) VALUES (NEW.model_id, 1, 'load', NEW.n_faces);
  ELSE  -- the loader sets n_faces after its COPY
    UPDATE lr_model.versions SET n_faces = NEW.n_faces
     WHERE model_id = NEW.model_id AND version = 1 AND kind = 'load'
       AND NOT EXISTS (SELECT 1 FROM lr_model.versions w WHERE w.model_id = NEW.model_id AND w.version > 1);
  END IF;
  RETURN NULL;
END $$;
CREATE OR REPLACE TRIGGER models_version_one AFTER INSERT OR UPDATE OF n_faces ON lr_model.models
  FOR EACH ROW EXECUTE FUNCTION model._version_one();

CREATE OR REPLACE FUNCTION model.versions(lr_model text)
RETURNS TABLE (version integer, kind text, run_id bigint, hr_model text, reverted_to integer, faces_added bigint,
               faces_removed bigint, points_added bigint, n_faces bigint, seconds float8, created_at timestamptz,
               newest boolean)
LANGUAGE sql STABLE AS $$
  SELECT v.version, v.kind, v.run_id, coalesce(h.name, v.hr_model), v.reverted_to, v.faces_added, v.faces_removed, v.points_added,
         v.n_faces, v.seconds, v.created_at, v.version = max(v.version) OVER ()
    FROM lr_model.versions v
    LEFT JOIN model.runs r ON r.run_id = v.run_id
    LEFT JOIN hr_model.models h ON h.model_id = r.hr_model_id
   WHERE v.model_id = model._model_id('lr', (model._split_version(lr_model)).name)
   ORDER BY v.version
$$;
COMMENT ON FUNCTION model.versions(text) IS
  'The versions of an LR terrain: 1 the load, then one per applied run or revert, with the faces each wrote and removed.';

-- Step 1 refuses a collar (or object) on an earlier object: the earlier object's faces are HR
-- data that a transition would bend. Earlier transition surfaces are terrain and may be reused.
CREATE OR REPLACE FUNCTION model._check_object_overlap(p_run_id bigint) RETURNS void
LANGUAGE plpgsql AS $$
DECLARE
  r model.runs;
  hit record;
BEGIN
  SELECT * INTO r FROM model.runs WHERE run_id = p_run_id;
  SELECT count(*) AS n, min(f.run_id) AS obj_run,
         ST_AsText(ST_Centroid(ST_Collect(f.geom))) AS at,
         ST_AsText(ST_Envelope(ST_Collect(f.geom))) AS box
    INTO hit
    FROM model.run_lr_faces s JOIN lr_model.faces f ON f.model_id = r.lr_model_id AND f.face_id = s.face_id
   WHERE s.run_id = p_run_id AND f.part = 2;
  IF hit.n > 0 THEN
    RAISE EXCEPTION 'the collar of run % overlaps object "%" applied by run % (terrain version %)', p_run_id,
        coalesce((SELECT h.name FROM model.runs o JOIN hr_model.models h ON h.model_id = o.hr_model_id
                   WHERE o.run_id = hit.obj_run),
                 (SELECT w.hr_model FROM lr_model.versions w WHERE w.model_id = r.lr_model_id AND w.run_id = hit.obj_run
                   ORDER BY w.version LIMIT 1), '?'),
        hit.obj_run,
        (SELECT min(f.born) FROM lr_model.faces f WHERE f.model_id = r.lr_model_id AND f.run_id = hit.obj_run)
      USING ERRCODE = 'CL052',
            DETAIL = format('%s faces of that object lie in this run''s zone C or under its object, around %s (extent %s).',
                            hit.n, hit.at, hit.box),
            HINT = 'Draw the outer border so it stays off the earlier object (its transition surface may be covered), or revert the terrain to a version without it: collar revert NAME --to N.';
  END IF;
END $$;

-- Publish a finished apply run as the next version of its LR model (called by the worker in the
-- transaction that marks the run done, so a failed run publishes nothing). Writes only the new
-- faces and points; the replaced faces get died = the new version.
CREATE OR REPLACE FUNCTION model._apply_run(p_run_id bigint) RETURNS integer
LANGUAGE plpgsql SET jit = off AS $$
DECLARE
  r model.runs;
  srid integer;
  newest integer;
  v integer;
  base_vid integer;
  base_fid integer;
  n_sel bigint;
  n_killed bigint;
  n_h bigint;
  n_t bigint;
  n_pts bigint;
  n_new_faces bigint;
  t0 timestamptz := clock_timestamp();
BEGIN
  SELECT * INTO r FROM model.runs WHERE run_id = p_run_id;
  -- one apply or revert at a time per terrain, whatever the number of workers
  SELECT m.srid INTO srid FROM lr_model.models m WHERE m.model_id = r.lr_model_id FOR UPDATE;
  newest := model._newest_version(r.lr_model_id);
  IF r.lr_version IS DISTINCT FROM newest THEN
    RAISE EXCEPTION 'run % was selected on version % of its terrain, which is now at version %', p_run_id, r.lr_version, newest
      USING ERRCODE = 'CL053',
            DETAIL = 'Another apply or a revert changed the terrain while this run was computed; nothing was published.',
            HINT = 'Queue the run again (model.build_transition(..., apply => true)); it will start from the newest version.';
  END IF;
  v := newest + 1;
  EXECUTE format('SELECT coalesce(max(vertex_id), -1) + 1 FROM lr_model.points WHERE model_id = %s', r.lr_model_id) INTO base_vid;
  EXECUTE format('SELECT coalesce(max(face_id), -1) + 1 FROM lr_model.faces WHERE model_id = %s', r.lr_model_id) INTO base_fid;

  -- the object's vertices become terrain vertices (HR coordinates, bit for bit)
  DROP TABLE IF EXISTS _hmap;
  CREATE TEMP TABLE _hmap ON COMMIT DROP AS
    SELECT o.vid, base_vid + (row_number() OVER (ORDER BY o.vid))::integer - 1 AS new_vid, p.x, p.y, p.z
      FROM (SELECT DISTINCT unnest(ARRAY[f.v1, f.v2, f.v3]) AS vid
              FROM model.run_hr_faces s JOIN hr_model.faces f ON f.model_id = r.hr_model_id AND f.face_id = s.face_id
             WHERE s.run_id = p_run_id AND s.zone = 'A') o
      JOIN hr_model.points p ON p.model_id = r.hr_model_id AND p.vertex_id = o.vid;
  CREATE UNIQUE INDEX ON _hmap (vid);
  SELECT count(*) INTO n_h FROM _hmap;
  -- the seam with zone B: LR vertices that a face of the newest version outside the run's
  -- selection still uses. Such a face touches a selected face, so it lies in their extent.
  DROP TABLE IF EXISTS _seam;
  CREATE TEMP TABLE _seam (vid integer PRIMARY KEY) ON COMMIT DROP;
  EXECUTE format($q$
    INSERT INTO _seam
    SELECT DISTINCT unnest(ARRAY[f.v1, f.v2, f.v3])
      FROM lr_model.faces f
     WHERE f.model_id = %1$s AND model._alive(f.born, f.died, %3$s)
       AND f.geom && (SELECT ST_Extent(g.geom)::geometry
                        FROM model.run_lr_faces s JOIN lr_model.faces g ON g.model_id = %1$s AND g.face_id = s.face_id
                       WHERE s.run_id = %2$s)
       AND NOT EXISTS (SELECT 1 FROM model.run_lr_faces s WHERE s.run_id = %2$s AND s.face_id = f.face_id)
  $q$, r.lr_model_id, p_run_id, newest);
  -- transition vertices: HR ones on the object are the object's, LR ones on the seam the
  -- terrain's own (bit for bit: the transition keeps LR z there). Every other LR vertex of the
  -- transition carries a blended height (zone C, measured up to 0.51 m off its LR z in
  -- tests/db/test_versions.py) and is a new point, like the blended collar vertices and the border
  -- crossings: reusing its LR id would leave the version's faces (v1..v3 -> points) at the old
  -- LR heights while their corner columns and geom say the transition's.
  DROP TABLE IF EXISTS _tmap;
  CREATE TEMP TABLE _tmap ON COMMIT DROP AS
    SELECT t.vertex_id AS tvid, t.x, t.y, t.z,
           CASE WHEN t.origin = 1 THEN e.vid WHEN t.origin = 0 THEN h.new_vid END AS new_vid
      FROM model.transition_points t
      LEFT JOIN _hmap h ON t.origin = 0 AND h.vid = t.source_vertex_id
      LEFT JOIN _seam e ON t.origin = 1 AND e.vid = t.source_vertex_id
     WHERE t.run_id = p_run_id;
  UPDATE _tmap u SET new_vid = base_vid + n_h + k.i - 1
    FROM (SELECT tvid, row_number() OVER (ORDER BY tvid) AS i FROM _tmap WHERE new_vid IS NULL) k
   WHERE u.tvid = k.tvid;
  CREATE UNIQUE INDEX ON _tmap (tvid);
  SELECT count(*) INTO n_t FROM _tmap WHERE new_vid >= base_vid + n_h;

  INSERT INTO lr_model.points (model_id, vertex_id, x, y, z, geom, born)
  SELECT r.lr_model_id, new_vid, x, y, z, ST_SetSRID(ST_MakePoint(x, y, z), srid), v FROM _hmap
  UNION ALL
  SELECT r.lr_model_id, new_vid, x, y, z, ST_SetSRID(ST_MakePoint(x, y, z), srid), v FROM _tmap WHERE new_vid >= base_vid + n_h;
  n_pts := n_h + n_t;

  -- the faces the run replaced leave the newest version
  SELECT count(*) INTO n_sel FROM model.run_lr_faces s WHERE s.run_id = p_run_id;
  UPDATE lr_model.faces f SET died = v
    FROM model.run_lr_faces s
   WHERE s.run_id = p_run_id AND f.model_id = r.lr_model_id AND f.face_id = s.face_id AND f.died IS NULL;
  GET DIAGNOSTICS n_killed = ROW_COUNT;
  IF n_killed <> n_sel THEN
    RAISE EXCEPTION 'run %: % of the % LR faces it replaces are no longer in the newest version', p_run_id, n_sel - n_killed, n_sel
      USING ERRCODE = 'CL053',
            DETAIL = 'The terrain changed while this run was computed; nothing was published.',
            HINT = 'Queue the run again with apply => true.';
  END IF;

  INSERT INTO lr_model.faces (model_id, face_id, v1, v2, v3, geom, ax, ay, az, bx, by, bz, cx, cy, cz, born, part, run_id)
  SELECT r.lr_model_id, base_fid + t.face_id, a.new_vid, b.new_vid, c.new_vid, t.geom,
         a.x, a.y, a.z, b.x, b.y, b.z, c.x, c.y, c.z, v, 1, p_run_id
    FROM model.transition_faces t
    JOIN _tmap a ON a.tvid = t.v1 JOIN _tmap b ON b.tvid = t.v2 JOIN _tmap c ON c.tvid = t.v3
   WHERE t.run_id = p_run_id;
  GET DIAGNOSTICS n_new_faces = ROW_COUNT;
  INSERT INTO lr_model.faces (model_id, face_id, v1, v2, v3, red, green, blue, alpha, geom,
                              ax, ay, az, bx, by, bz, cx, cy, cz, born, part, run_id)
  SELECT r.lr_model_id, base_fid + n_new_faces + (row_number() OVER (ORDER BY f.face_id))::integer - 1,
         a.new_vid, b.new_vid, c.new_vid, f.red, f.green, f.blue, f.alpha, f.geom,
         f.ax, f.ay, f.az, f.bx, f.by, f.bz, f.cx, f.cy, f.cz, v, 2, p_run_id
    FROM model.run_hr_faces s JOIN hr_model.faces f ON f.model_id = r.hr_model_id AND f.face_id = s.face_id
    JOIN _hmap a ON a.vid = f.v1 JOIN _hmap b ON b.vid = f.v2 JOIN _hmap c ON c.vid = f.v3
   WHERE s.run_id = p_run_id AND s.zone = 'A';
  GET DIAGNOSTICS n_t = ROW_COUNT;
  n_new_faces := n_new_faces + n_t;

  -- the version row first: the registry update below must not look like a load to models_version_one
  INSERT INTO lr_model.versions (model_id, version, kind, run_id, hr_model, faces_added, faces_removed, points_added,
                                 n_faces, seconds)
  SELECT r.lr_model_id, v, 'apply', p_run_id, (SELECT h.name FROM hr_model.models h WHERE h.model_id = r.hr_model_id),
         n_new_faces, n_killed, n_pts, m.n_faces - n_killed + n_new_faces, extract(epoch FROM clock_timestamp() - t0)
    FROM lr_model.models m WHERE m.model_id = r.lr_model_id;
  UPDATE lr_model.models m SET n_faces = m.n_faces - n_killed + n_new_faces, n_points = m.n_points + n_pts
   WHERE m.model_id = r.lr_model_id;
  UPDATE model.runs x SET counts = x.counts || jsonb_build_object('applied_version', v) WHERE x.run_id = p_run_id;
  PERFORM pg_notify('collar_versions', format('%s:%s', r.lr_model_id, v));
  RETURN v;
END $$;

-- Make version N's content the newest again, as a new version (history is never rewritten).
CREATE OR REPLACE FUNCTION model.revert_model(lr_model text, version integer) RETURNS integer
LANGUAGE plpgsql SET jit = off AS $$
DECLARE
  lr_id bigint := model._model_id('lr', (model._split_version(lr_model)).name);
  target integer := revert_model.version;
  newest integer;
  v integer;
  base_fid integer;
  n_killed bigint;
  n_added bigint;
  t0 timestamptz := clock_timestamp();
BEGIN
  IF target IS NULL THEN
    RAISE EXCEPTION 'revert_model needs a version' USING ERRCODE = '22023',
      DETAIL = 'version => N names the version whose content becomes the newest again.',
      HINT = format('List versions with: collar versions %s (SQL: SELECT * FROM model.versions(%L))', lr_model, lr_model);
  END IF;
  PERFORM 1 FROM lr_model.models m WHERE m.model_id = lr_id FOR UPDATE;
  newest := model._newest_version(lr_id);
  IF target < 1 OR target >= newest THEN
    RAISE EXCEPTION 'cannot revert LR model "%" to version %: its newest version is %', lr_model, target, newest
      USING ERRCODE = 'CL051',
            DETAIL = CASE WHEN target = newest THEN 'That version is already the newest.'
                          ELSE format('Its versions are 1 to %s.', newest) END,
            HINT = format('List versions with: collar versions %s (SQL: SELECT * FROM model.versions(%L))', lr_model, lr_model);
  END IF;
  v := newest + 1;
  EXECUTE format('SELECT coalesce(max(face_id), -1) + 1 FROM lr_model.faces WHERE model_id = %s', lr_id) INTO base_fid;
  -- in the newest version but not in the target: born after it (the partial index holds them)
  UPDATE lr_model.faces f SET died = v
   WHERE f.model_id = lr_id AND (f.born > 1 OR f.died IS NOT NULL) AND f.died IS NULL AND f.born > target;
  GET DIAGNOSTICS n_killed = ROW_COUNT;
  -- in the target but removed since: copied back as faces of the new version
  INSERT INTO lr_model.faces (model_id, face_id, v1, v2, v3, red, green, blue, alpha, geom,
                              ax, ay, az, bx, by, bz, cx, cy, cz, born, part, run_id)
  SELECT f.model_id, base_fid + (row_number() OVER (ORDER BY f.face_id))::integer - 1, f.v1, f.v2, f.v3,
         f.red, f.green, f.blue, f.alpha, f.geom, f.ax, f.ay, f.az, f.bx, f.by, f.bz, f.cx, f.cy, f.cz, v, f.part, f.run_id
    FROM lr_model.faces f
   WHERE f.model_id = lr_id AND (f.born > 1 OR f.died IS NOT NULL) AND f.born <= target AND f.died > target
     AND f.died <= newest;
  GET DIAGNOSTICS n_added = ROW_COUNT;
  INSERT INTO lr_model.versions (model_id, version, kind, reverted_to, faces_added, faces_removed, n_faces, seconds)
  SELECT lr_id, v, 'revert', target, n_added, n_killed, m.n_faces - n_killed + n_added, extract(epoch FROM clock_timestamp() - t0)
    FROM lr_model.models m WHERE m.model_id = lr_id;
  UPDATE lr_model.models m SET n_faces = m.n_faces - n_killed + n_added WHERE m.model_id = lr_id;
  PERFORM pg_notify('collar_versions', format('%s:%s', lr_id, v));
  RETURN v;
END $$;
COMMENT ON FUNCTION model.revert_model(text, integer) IS
  'Make version N of an LR terrain the newest again, as a new version; writes only the faces that differ.';

-- collar apply RUN: publish a finished run as the next version, or mark a queued or running one
-- so that it publishes when it succeeds. Returns the new version, or NULL for a marked run.
CREATE OR REPLACE FUNCTION model.apply_run(run_id bigint) RETURNS integer
LANGUAGE plpgsql AS $$
DECLARE
  r model.runs;
  done_as integer;
BEGIN
  SELECT * INTO r FROM model.runs x WHERE x.run_id = apply_run.run_id FOR UPDATE;
  IF r.run_id IS NULL THEN
    RAISE EXCEPTION 'run % does not exist', run_id
      USING ERRCODE = 'CL040', DETAIL = 'No row in model.runs has this run_id.',
            HINT = 'List runs with: SELECT run_id, status FROM model.runs ORDER BY run_id DESC;';
  END IF;
  SELECT v.version INTO done_as FROM lr_model.versions v WHERE v.run_id = r.run_id AND v.kind = 'apply';
  IF done_as IS NOT NULL THEN
    RAISE EXCEPTION 'run % is already applied as version %', run_id, done_as
      USING ERRCODE = 'CL050', DETAIL = 'A run publishes one version.',
            HINT = 'Revert to an earlier version with model.revert_model(NAME, version => N) to take it out.';
  END IF;
  IF r.status IN ('failed', 'cancelled') THEN
    RAISE EXCEPTION 'run % is %: only a successful run can be applied', run_id, r.status
      USING ERRCODE = 'CL040', DETAIL = 'A failed or cancelled run publishes nothing.',
            HINT = 'Fix its input and queue it again with model.build_transition(..., apply => true).';
  END IF;
  IF r.status = 'done' THEN
    RETURN model._apply_run(r.run_id);
  END IF;
  UPDATE model.runs x SET apply = true WHERE x.run_id = r.run_id;
  RETURN NULL;
END $$;
COMMENT ON FUNCTION model.apply_run(bigint) IS
  'Apply a finished run to its LR terrain as the next version (or mark a queued/running run to apply when it succeeds).';

-- collar versions NAME --check: every version's TIN as stored. Two defects are looked for, in
-- the faces some version added or removed only (the load is taken as loaded):
--  * corner_mismatch: an added face whose corner columns (what step 1 and QGIS read) differ from
--    the points its v1..v3 name (what the export and the worker read). _apply_run before
--    3d69294 ("only seam LR vertices keep their id") wrote such versions: it kept the LR id of
--    the transition's zone C vertices, whose blended heights were 0.51 m off on the two-object
--    test case; the next run on such a version then left the LR by 0.225 m.
--  * open_edges: a crack at a seam. The faces version v added minus the load faces it removed
--    must have the same boundary chain (directed edges cancel in pairs), except on the load's own
--    outer boundary, which a transition may split.
CREATE OR REPLACE FUNCTION model._version_open_edges(lr_id bigint, v integer, OUT n bigint, OUT at text)
LANGUAGE plpgsql STABLE SET jit = off AS $$
BEGIN
  WITH changed AS (  -- +1: added and alive in v; -1: a load face removed by v (the partial index)
    SELECT f.v1, f.v2, f.v3, CASE WHEN f.born > 1 THEN 1 ELSE -1 END AS sign
      FROM lr_model.faces f
     WHERE f.model_id = lr_id AND (f.born > 1 OR f.died IS NOT NULL)
       AND (f.born > 1 AND model._alive(f.born, f.died, v) OR f.born = 1 AND f.died <= v)
  ), net AS (
    SELECT least(e.a, e.b) AS lo, greatest(e.a, e.b) AS hi
      FROM changed c CROSS JOIN LATERAL (VALUES (c.v1, c.v2), (c.v2, c.v3), (c.v3, c.v1)) e(a, b)
     GROUP BY 1, 2 HAVING sum(c.sign * CASE WHEN e.a < e.b THEN 1 ELSE -1 END) <> 0
  ), ends AS (
    SELECT ST_Force2D(p.geom) AS p, ST_Force2D(q.geom) AS q
      FROM net e JOIN lr_model.points p ON p.model_id = lr_id AND p.vertex_id = e.lo
                 JOIN lr_model.points q ON q.model_id = lr_id AND q.vertex_id = e.hi
  ), near AS (  -- load faces around those edges: the load's own boundary there (edges of one face)
    SELECT DISTINCT f.face_id, f.v1, f.v2, f.v3
      FROM ends e JOIN lr_model.faces f ON f.model_id = lr_id AND f.born = 1
                                       AND f.geom && ST_Expand(ST_MakeLine(e.p, e.q), 0.001)
  ), rim AS (
    SELECT ST_MakeLine(ST_Force2D(p.geom), ST_Force2D(q.geom)) AS seg
      FROM (SELECT least(e.a, e.b) AS lo, greatest(e.a, e.b) AS hi
              FROM near c CROSS JOIN LATERAL (VALUES (c.v1, c.v2), (c.v2, c.v3), (c.v3, c.v1)) e(a, b)
             GROUP BY 1, 2 HAVING count(*) = 1) r
      JOIN lr_model.points p ON p.model_id = lr_id AND p.vertex_id = r.lo
      JOIN lr_model.points q ON q.model_id = lr_id AND q.vertex_id = r.hi
  )
  -- 0.001: tol.on_segment (collar.tolerance, 1 mm), as collar.quality.check_seams
  SELECT count(*), min(ST_AsText(e.p)) INTO n, at
    FROM ends e
   WHERE NOT EXISTS (SELECT 1 FROM rim s WHERE ST_DWithin(s.seg, e.p, 0.001) AND ST_DWithin(s.seg, e.q, 0.001));
END $$;

CREATE OR REPLACE FUNCTION model.check_versions(lr_model text)
RETURNS TABLE (version integer, kind text, run_id bigint, n_faces bigint, corner_mismatch bigint, worst_dz float8,
               open_edges bigint, at text, ok boolean, hint text)
LANGUAGE plpgsql STABLE SET jit = off AS $$  -- the planner has no statistics of fresh versions: JIT cost 1.7 s of 1.5 s
#variable_conflict use_column
DECLARE
  name text := (model._split_version(lr_model)).name;
  lr_id bigint := model._model_id('lr', name);
  vr record;
  oe record;
  last_ok integer := 1;
BEGIN
  FOR vr IN
    WITH bad AS (  -- added faces whose corners are not their points: looked up once, counted per version
      SELECT f.born, f.died, greatest(abs(f.az - a.z), abs(f.bz - b.z), abs(f.cz - c.z)) AS dz,
             ST_AsText(ST_Centroid(ST_Force2D(f.geom))) AS at
        FROM lr_model.faces f
        LEFT JOIN lr_model.points a ON a.model_id = f.model_id AND a.vertex_id = f.v1
        LEFT JOIN lr_model.points b ON b.model_id = f.model_id AND b.vertex_id = f.v2
        LEFT JOIN lr_model.points c ON c.model_id = f.model_id AND c.vertex_id = f.v3
       WHERE f.model_id = lr_id AND (f.born > 1 OR f.died IS NOT NULL) AND f.born > 1
         AND (a.vertex_id IS NULL OR b.vertex_id IS NULL OR c.vertex_id IS NULL
              OR greatest(a.born, b.born, c.born) > f.born
              OR (f.ax, f.ay, f.az, f.bx, f.by, f.bz, f.cx, f.cy, f.cz)
                 IS DISTINCT FROM (a.x, a.y, a.z, b.x, b.y, b.z, c.x, c.y, c.z)))
    SELECT w.version, w.kind, w.run_id, w.n_faces, count(x.born) AS n_bad, max(x.dz) AS dz, min(x.at) AS at
      FROM lr_model.versions w LEFT JOIN bad x ON model._alive(x.born, x.died, w.version)
     WHERE w.model_id = lr_id GROUP BY 1, 2, 3, 4 ORDER BY w.version
  LOOP
    version := vr.version; kind := vr.kind; run_id := vr.run_id; n_faces := vr.n_faces;
    corner_mismatch := vr.n_bad; worst_dz := vr.dz;
    oe := model._version_open_edges(lr_id, vr.version);
    open_edges := oe.n;
    at := coalesce(vr.at, oe.at);
    ok := corner_mismatch = 0 AND open_edges = 0;
    hint := CASE WHEN ok THEN NULL ELSE format(
      'version %s is not a valid TIN: %s faces name points that are not at their corners (up to %s m), %s open edges at its seams, around %s. '
      'Versions written by collar before the _apply_run seam fix (2026-12-15) look like this. Repair: make version %s the newest again '
      '(collar revert %s --to %s; SQL: SELECT model.revert_model(%L, version => %s)), then apply the scans of the later versions again '
      '(collar build --hr HR --lr %s --apply, or collar run ... --lr-model %s --apply).',
      version, corner_mismatch, coalesce(round(worst_dz::numeric, 4)::text, '?'), open_edges, coalesce(at, '?'),
      last_ok, name, last_ok, name, last_ok, name, name) END;
    IF ok THEN
      last_ok := version;
    END IF;
    RETURN NEXT;
  END LOOP;
END $$;
COMMENT ON FUNCTION model.check_versions(text) IS
$$Check every version of an LR terrain as stored: faces whose points are not at their corners
(versions written before the _apply_run seam fix) and open edges at the seams. ok = false rows
carry a hint naming the repair (revert to the last good version, apply again).$$;
