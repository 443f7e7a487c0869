-- The LR faces' GiST index on box(geom) is no longer probed: step 1 builds a box index over the
-- imported LR faces only (sql/delta_z.sql, _lr_imported), and the selection of the imported
-- faces uses the geometry index. Building it cost ~5 s per million faces of every LR load (the
-- box opclass has no sortsupport, so it is built by repeated insertion, unlike the sorted build
-- of gist_geometry_ops_2d).
DROP INDEX IF EXISTS lr_model.lr_model_faces_box_idx;
