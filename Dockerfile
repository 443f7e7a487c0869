# collar worker / CLI image. The database is a separate PostGIS container (docker-compose.yml).
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends postgresql-client && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY src ./src
COPY sql ./sql
COPY migrations ./migrations
RUN pip install --no-cache-dir -e . && python -m collar.jit  # compile the step-4 kernels ahead (numba cache)
ENV COLLAR_SQL_ROOT=/app
# the worker needs no privileges in its container
RUN useradd --system --create-home --home-dir /home/collar collar
USER collar
ENTRYPOINT []
CMD ["collar", "worker"]
