#!/usr/bin/env bash
# Install the real GIS clients the client tests drive (tests/gis): QGIS with its Python bindings
# (run headless by /usr/bin/python3), GDAL's command-line tools, headless Chromium.
# A no-op (one dpkg-query) when they are installed.
set -euo pipefail

packages=(qgis python3-qgis gdal-bin chromium)
missing=()
for p in "${packages[@]}"; do
  if [ "$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null)" != "install ok installed" ]; then
    missing+=("$p")
  fi
done
[ ${#missing[@]} -eq 0 ] && exit 0

if [ "$(id -u)" -ne 0 ]; then
  echo "GIS clients missing (${missing[*]}); run as root or: sudo apt-get install ${missing[*]}" >&2
  exit 1
fi
echo "installing ${missing[*]} (for tests/gis)"
export DEBIAN_FRONTEND=noninteractive
# one apt-get at a time on a shared machine
flock /tmp/apt.lock apt-get update -qq
flock /tmp/apt.lock apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
