# collar worker / CLI image. The database is a separate PostGIS container (docker-compose.yml).
# The wheel carries the SQL functions and migrations (collar/sql, collar/migrations), so the
# runtime image holds no source tree and needs no COLLAR_SQL_ROOT.
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml setup.py README.md ./
COPY src ./src
COPY sql ./sql
COPY migrations ./migrations
RUN pip wheel --no-cache-dir --no-deps -w /dist .

FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends postgresql-client && rm -rf /var/lib/apt/lists/*
COPY --from=build /dist/ /dist/
# compile the step-4 kernels ahead (numba cache)
RUN pip install --no-cache-dir /dist/*.whl && rm -rf /dist && python -m collar.jit
# the worker needs no privileges in its container
RUN useradd --system --create-home --home-dir /home/collar collar
USER collar
ENTRYPOINT []
CMD ["collar", "worker"]
