# PostGIS + migrations + workers for those who prefer containers.
#   docker compose up -d db && docker compose run --rm migrate && docker compose up -d worker
services:
  db:
    image: postgis/postgis:15-3.3
    environment:
      POSTGRES_USER: collar
      POSTGRES_PASSWORD: collar
      POSTGRES_DB: collar
    ports:
      - "5432:5432"
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U collar -d collar"]
      interval: 5s
      timeout: 5s
      retries: 20

  migrate:
    build: .
    command: ["collar", "db", "migrate"]
    environment:
      COLLAR_DSN: postgresql://collar:collar@db:5432/collar
    depends_on:
      db:
        condition: service_healthy

  worker:
    build: .
    command: ["collar", "worker"]
    environment:
      COLLAR_DSN: postgresql://collar:collar@db:5432/collar
    depends_on:
      migrate:
        condition: service_completed_successfully
    restart: unless-stopped

  cli:
    build: .
    profiles: ["cli"]
    command: ["collar", "--help"]
    environment:
      COLLAR_DSN: postgresql://collar:collar@db:5432/collar
    volumes:
      - ./data:/data
    depends_on:
      db:
        condition: service_healthy

volumes:
  pgdata:
