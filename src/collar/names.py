"""Names users give to models and border sets: one rule, checked before anything is stored.

A name is shown in logs, one-line errors, QGIS layer lists and SQL examples, so it must be
printable on one line and short: 1-63 characters (PostgreSQL's identifier length, so a name
also fits wherever a user turns it into one), no control characters (newlines, tabs), no
leading or trailing blanks. The database enforces the same rule by CHECK constraints
(migrations/0010_reliability.sql) for names given through SQL.
"""

from __future__ import annotations

import re

from collar.errors import InputError

MAX_NAME_LENGTH = 63
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


def check_name(what: str, name: object) -> str:
    """Return ``name`` if it is a usable name for ``what`` ("HR model", "border set"), else raise."""
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"{what} name is empty", hint="give a name such as portal_2024 (--name)")
    shown = name if len(name) <= 40 else name[:40] + "..."
    if len(name) > MAX_NAME_LENGTH:
        raise InputError(f"{what} name is {len(name)} characters long; at most {MAX_NAME_LENGTH} are allowed",
                         hint=f"choose a shorter name than {shown!r}")
    if _CONTROL.search(name):
        raise InputError(f"{what} name {shown!r} contains control characters (newline, tab, ...)",
                         hint="use letters, digits, '_', '-', '.' or spaces")
    if name != name.strip():
        raise InputError(f"{what} name {shown!r} begins or ends with blanks", hint=f"use {name.strip()!r}")
    return name
