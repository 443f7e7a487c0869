#!/usr/bin/env bash
# Install PostgreSQL + PostGIS from Debian's packages when they are missing.
# Detects the installed (or default) PostgreSQL major version and installs the matching PostGIS.
set -euo pipefail

has_postgis() {
  for d in /usr/lib/postgresql/*/bin; do
    [ -x "$d/pg_ctl" ] || continue
    major=$(basename "$(dirname "$d")")
    [ -f "/usr/share/postgresql/$major/extension/postgis.control" ] && return 0
  done
  return 1
}

# pg_cron (scheduled ETL, model.queue_pending): the embedded and test clusters preload it
has_cron() {
  ls /usr/share/postgresql/*/extension/pg_cron.control >/dev/null 2>&1
}

if has_postgis && has_cron; then
  exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "PostgreSQL with PostGIS is missing; run as root or: sudo apt-get install postgresql postgresql-<major>-postgis-3" >&2
  exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
if ! ls /usr/lib/postgresql/*/bin/pg_ctl >/dev/null 2>&1; then
  apt-get install -y -qq postgresql postgresql-contrib >/dev/null
fi
major=$(ls /usr/lib/postgresql | sort -n | tail -1)
echo "installing PostGIS and pg_cron for PostgreSQL $major"
apt-get install -y -qq "postgresql-$major-postgis-3" "postgresql-$major-postgis-3-scripts" "postgresql-$major-cron" >/dev/null
# Debian's package starts a default cluster on port 5432; collar runs its own clusters instead
has_postgis && has_cron
