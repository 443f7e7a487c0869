# PostGIS + migrations + workers for those who prefer containers.
#   export COLLAR_DB_PASSWORD=$(openssl rand -hex 24)   # required: no default password (hex: URL-safe)
#   docker compose up -d db && docker compose run --rm migrate && docker compose up -d worker
# The database port is published on 127.0.0.1 only; set COLLAR_DB_BIND to expose it elsewhere
# (and then put TLS in front of it).
x-collar-env: &collar-env
  COLLAR_DSN: postgresql://${COLLAR_DB_USER:-collar}:${COLLAR_DB_PASSWORD:?set COLLAR_DB_PASSWORD}@db:5432/${COLLAR_DB_NAME:-collar}

services:
  db:
    image: postgis/postgis:15-3.3
    environment:
      POSTGRES_USER: ${COLLAR_DB_USER:-collar}
      POSTGRES_PASSWORD: ${COLLAR_DB_PASSWORD:?set COLLAR_DB_PASSWORD}
      POSTGRES_DB: ${COLLAR_DB_NAME:-collar}
      POSTGRES_INITDB_ARGS: --auth-host=scram-sha-256 --auth-local=peer
    ports:
      - "${COLLAR_DB_BIND:-127.0.0.1}:${COLLAR_DB_PORT:-5432}:5432"
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U $${POSTGRES_USER} -d $${POSTGRES_DB}"]
      interval: 5s
      timeout: 5s
      retries: 20

  migrate:
    build: .
    command: ["collar", "db", "migrate"]
    environment: *collar-env
    depends_on:
      db:
        condition: service_healthy

  worker:
    build: .
    command: ["collar", "worker"]
    environment: *collar-env
    depends_on:
      migrate:
        condition: service_completed_successfully
    restart: unless-stopped

  cli:
    build: .
    profiles: ["cli"]
    command: ["collar", "--help"]
    environment: *collar-env
    volumes:
      - ./data:/data
    depends_on:
      db:
        condition: service_healthy

volumes:
  pgdata:
