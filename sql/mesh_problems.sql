-- Mesh problems in the collar (issue 12): the load records where an HR mesh's defects are
-- (hr_model.mesh_problems, migrations/0020); a build refuses those that touch its collar
-- (SQLSTATE CL032) and accepts the same defects in the far HR or inside the object.
--
-- "Touch" per kind, on the closed zone C polygon (the borders themselves belong to the collar):
--   duplicate_vertex       the vertex lies in it: two collar points at one position split the
--                          collar's topology and give the triangulation a zero-length edge
--   non_manifold_edge      the edge meets it: a fin breaks the collar's manifold seams
--   face_against_majority  not decided here: an object's eave or balcony faces down over the
--                          collar in plan and is legitimate; only step 1's topological collar tells,
--                          and it refuses folded collar faces itself (CL031, sql/zone_c.sql)
--   unreferenced_vertex    accepted: step 1 takes the collar's vertices from its faces, so a loose
--                          vertex never enters a run, and the hole it may signal (a deleted face)
--                          is refused by CL030 when it matters; real scans carry them (the MeshLab
--                          range scan in ../shared/data: 667)
-- A check is one indexed query over the few problem rows of the model: milliseconds.

CREATE OR REPLACE FUNCTION model._check_collar_problems(hr_id bigint, zone geometry, border_set text)
RETURNS void
LANGUAGE plpgsql STABLE AS $$
DECLARE
  hit record;
  kinds text;
  outside bigint;
  hr_name text := (SELECT m.name FROM hr_model.models m WHERE m.model_id = hr_id);
BEGIN
  SELECT p.kind, count(*) OVER (PARTITION BY p.kind) AS n, p.element_id, p.other_id,
         ST_AsText(ST_PointOnSurface(p.geom)) AS at
    INTO hit
    FROM hr_model.mesh_problems p
   WHERE p.model_id = hr_id AND p.kind IN ('duplicate_vertex', 'non_manifold_edge')
     AND ST_Intersects(p.geom, zone)
   ORDER BY p.kind, p.element_id, p.other_id
   LIMIT 1;
  IF hit.kind IS NULL THEN
    RETURN;
  END IF;
  SELECT string_agg(format('%s %s', n, CASE kind WHEN 'duplicate_vertex' THEN 'duplicate vertices'
                                                             ELSE 'non-manifold edges' END), ', ' ORDER BY kind) INTO kinds
    FROM (SELECT p.kind, count(*) AS n FROM hr_model.mesh_problems p
           WHERE p.model_id = hr_id AND p.kind IN ('duplicate_vertex', 'non_manifold_edge')
             AND ST_Intersects(p.geom, zone) GROUP BY p.kind) k;
  SELECT count(*) INTO outside FROM hr_model.mesh_problems p
   WHERE p.model_id = hr_id AND NOT ST_Intersects(p.geom, zone);
  RAISE EXCEPTION 'HR model "%" has mesh problems in the collar of border set "%": %', hr_name, border_set, kinds
    USING ERRCODE = 'CL032',
          DETAIL = format('First %s at %s (%s). %s problem(s) outside the collar are only reported; all are listed in hr_model.mesh_problems (model_id %s).',
                          CASE hit.kind WHEN 'duplicate_vertex' THEN 'duplicate vertex' ELSE 'non-manifold edge' END, hit.at,
                          CASE hit.kind WHEN 'duplicate_vertex' THEN format('vertex %s repeats vertex %s', hit.element_id, hit.other_id)
                                        ELSE format('edge %s-%s is shared by three or more faces', hit.element_id, hit.other_id) END,
                          outside, hr_id),
          HINT = CASE hit.kind
                   WHEN 'duplicate_vertex' THEN 'Merge the duplicates (collar load hr FILE --name ' || hr_name
                     || ' --replace --merge-duplicates, or MeshLab: Merge Close Vertices), or move the borders so the collar avoids them.'
                   ELSE 'Repair the mesh (MeshLab: Repair non Manifold Edges) and load it again with --replace, or move the borders so the collar avoids the edge.'
                 END;
END $$;
COMMENT ON FUNCTION model._check_collar_problems(bigint, geometry, text) IS
  'Refuse (CL032) an HR model''s duplicate vertices and non-manifold edges (hr_model.mesh_problems) that touch zone C; called by model.build_transition and step 1.';
