-- Per input schema: a registry of models and their points and faces.
-- Coordinates are float8 columns (exact, for arithmetic) and a geometry (for QGIS and indexes).
-- points and faces are partitioned by model: a load fills a fresh table, builds its indexes in
-- one sorted pass and attaches it, and dropping a model drops its partitions. Each partition
-- carries CHECK constraints pinning model_id and the model's SRID.
DO $$
DECLARE s text;
BEGIN
  FOREACH s IN ARRAY ARRAY['hr_model', 'lr_model'] LOOP
    EXECUTE format($f$
      CREATE TABLE %1$I.models (
        model_id    bigint GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
        name        text NOT NULL,
        srid        integer NOT NULL CHECK (srid >= 0),
        source_file text,
        n_points    bigint NOT NULL DEFAULT 0,
        n_faces     bigint NOT NULL DEFAULT 0,
        properties  text[] NOT NULL DEFAULT '{}',
        loaded_at   timestamptz NOT NULL DEFAULT now(),
        CONSTRAINT %1$s_models_name_key UNIQUE (name)
      );
      CREATE TABLE %1$I.points (
        model_id  bigint NOT NULL REFERENCES %1$I.models (model_id) ON DELETE CASCADE,
        vertex_id integer NOT NULL,
        x float8 NOT NULL,
        y float8 NOT NULL,
        z float8 NOT NULL,
        red smallint, green smallint, blue smallint, alpha smallint,
        nx real, ny real, nz real,
        geom geometry(PointZ) NOT NULL,
        PRIMARY KEY (model_id, vertex_id)
      ) PARTITION BY LIST (model_id);
      CREATE TABLE %1$I.faces (
        model_id bigint NOT NULL REFERENCES %1$I.models (model_id) ON DELETE CASCADE,
        face_id  integer NOT NULL,
        v1 integer NOT NULL,
        v2 integer NOT NULL,
        v3 integer NOT NULL,
        red smallint, green smallint, blue smallint, alpha smallint,
        geom geometry(PolygonZ) NOT NULL,
        PRIMARY KEY (model_id, face_id)
      ) PARTITION BY LIST (model_id);
      CREATE INDEX %1$s_faces_geom_idx ON %1$I.faces USING gist (geom);
      COMMENT ON TABLE %1$I.models IS 'collar: one row per loaded mesh';
      COMMENT ON TABLE %1$I.points IS 'collar: mesh vertices; vertex_id is the 0-based PLY index';
      COMMENT ON TABLE %1$I.faces IS 'collar: mesh triangles; v1..v3 are vertex_ids, counter-clockwise seen from above';
    $f$, s);
  END LOOP;
END $$;
