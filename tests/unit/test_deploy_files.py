"""docker-compose.yml publishes the database on the loopback only and holds no password."""

from __future__ import annotations

import re
from pathlib import Path

COMPOSE = Path(__file__).resolve().parents[2] / "docker-compose.yml"


def test_compose_binds_loopback_and_takes_credentials_from_the_environment() -> None:
    text = COMPOSE.read_text()
    ports = re.findall(r'^\s*-\s*"([^"]+:5432)"\s*$', text, flags=re.M)
    assert ports == ["${COLLAR_DB_BIND:-127.0.0.1}:${COLLAR_DB_PORT:-5432}:5432"]
    assert "POSTGRES_PASSWORD: ${COLLAR_DB_PASSWORD:?" in text  # no default: compose refuses to start without it
    assert not re.search(r"postgresql://\w+:\w+@", text)  # no literal user:password in a URL
    assert "collar:collar" not in text
