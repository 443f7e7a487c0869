"""The shape rules of the code base that can regress silently, enforced (issue 13, STYLE.md).

Each rule is a small checker over source text (``ast`` / ``tokenize``, nothing imported), run
once over the repository and once over a snippet that breaks it, so each test is seen to fail:

* **long functions**: a function or method longer than ``MAX_LINES`` lines (``def`` line to last
  line inclusive, decorators excluded) in ``src/``, ``tests/support/`` or ``bench/`` says why at its
  head: the first paragraph of its docstring contains ``"Long because"``. Functions being split in
  other branches are listed in ``PENDING_IN_OTHER_BRANCHES``, a list that must not go stale.
* **private names stay private**: no module imports another first-party module's private
  ``_name`` (``from m import _n``, ``m._n``). A private *module* (``collar._kernels``: a name
  with a leading underscore in the dotted path) is a room shared on purpose inside its package, as
  shapely's ``_geometry`` is: modules of that package (``collar.*``) may import its public names;
  modules outside it (tests, bench, ``collar_testing``) may not, they use the public modules
  built on it. Private names *inside* a private module stay private to it. Third-party modules'
  privates are their own business and are not checked.
* **noqa / type: ignore name what they silence**: ``# noqa`` and ``# type: ignore`` without a
  code silence everything on the line, now and for every later mistake on it.
* **the worker holds no SQL**: ``collar/worker.py`` has no SQL string literals (docstrings aside)
  and sends no statement itself (``execute`` / ``executemany`` / ``psycopg.sql``);
  queries live in ``collar/db/`` (procrastinate's worker, likewise, calls its manager).
* **the geometry core knows no database**: only ``collar.db.*`` and the modules that join the
  steps to it (``DATABASE_AWARE``: worker, api, cli, oneshot) import ``collar.db``, psycopg,
  SQLAlchemy or GeoAlchemy2, at module level or inside a function.
* **design citations resolve**: every ``docs/design.md §N`` in code, SQL and docs names a section
  that exists, and no comment cites a design document the repository does not hold (``DESIGN §N``).
"""

from __future__ import annotations

import ast
import functools
import io
import re
import textwrap
import tokenize
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
MAX_LINES = 80
REASON = "Long because"
#: where the function-length rule applies (the tests themselves are exempt: a test reads as a story)
LENGTH_ROOTS = ("src", "tests/support", "bench")
#: where the import, noqa and type-ignore rules apply
SOURCE_ROOTS = ("src", "tests", "bench")
WORKER = "src/collar/worker.py"

#: (file, function) still over MAX_LINES on this branch, being split in the branch named beside
#: each; the lead empties this list at integration as those branches land. An entry that is no
#: longer long (or now states its reason) fails ``test_pending_long_functions_are_still_pending``.
PENDING_IN_OTHER_BRANCHES: dict[tuple[str, str], str] = {
}
#: (file, private use) still on this branch because the module it reaches into belongs to another
#: branch: the lead makes the name public there at integration and empties this list; an entry
#: whose use is gone fails ``test_pending_private_uses_are_still_pending``.
PENDING_PRIVATE_USES: dict[tuple[str, str], str] = {
}


# ------------------------------------------------------------------------------------------------
# the files
# ------------------------------------------------------------------------------------------------
def _py_files(*roots: str) -> list[Path]:
    out: list[Path] = []
    for root in roots:
        for p in sorted((REPO / root).rglob("*.py")):
            rel = p.relative_to(REPO).parts
            if any(part.startswith(".") or part.endswith(".egg-info") or part == "__pycache__" for part in rel):
                continue
            if rel[:3] == ("src", "collar", "samples"):  # bundled sample data, not code
                continue
            out.append(p)
    return out


def _rel(p: Path) -> str:
    return p.relative_to(REPO).as_posix()


def module_name(rel: str) -> str:
    """Dotted import name of a repository file: ``src/collar/db/runs.py`` -> ``collar.db.runs``,
    ``tests/support/collar_testing/cases.py`` -> ``collar_testing.cases``, ``bench/benchdb.py`` ->
    ``benchdb`` (the bench scripts import each other from their folder), tests by their path."""
    parts = list(Path(rel).with_suffix("").parts)
    for prefix in (["src"], ["tests", "support"], ["bench"]):
        if parts[: len(prefix)] == prefix:
            parts = parts[len(prefix):]
            break
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _first_party() -> tuple[set[str], set[str]]:
    """(all first-party module names, their top-level names)."""
    mods = {module_name(_rel(p)) for p in _py_files("src", "tests/support", "bench")}
    return mods, {m.split(".")[0] for m in mods}


# ------------------------------------------------------------------------------------------------
# rule 1: long functions say why
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Function:
    qualname: str  # Class.method, outer.inner
    line: int
    length: int  # def line to last line inclusive
    reason: bool  # first docstring paragraph contains REASON


def functions(source: str) -> list[Function]:
    """Every function and method of a module, nested ones included, with its length."""
    out: list[Function] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                q = prefix + child.name
                first = (ast.get_docstring(child) or "").split("\n\n")[0]
                assert child.end_lineno is not None
                out.append(Function(q, child.lineno, child.end_lineno - child.lineno + 1, REASON in first))
                visit(child, q + ".")
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".")
            else:
                visit(child, prefix)

    visit(ast.parse(source), "")
    return out


def unexplained_long(source: str) -> list[Function]:
    return [f for f in functions(source) if f.length > MAX_LINES and not f.reason]


def test_long_functions_state_why():
    offenders = []
    for p in _py_files(*LENGTH_ROOTS):
        for f in unexplained_long(p.read_text(encoding="utf-8")):
            if (_rel(p), f.qualname) not in PENDING_IN_OTHER_BRANCHES:
                offenders.append(f"{_rel(p)}:{f.line} {f.qualname} ({f.length} lines)")
    assert not offenders, (
        f"functions over {MAX_LINES} lines without a reason: split them into steps named as the recipe, "
        f"or start the docstring's first paragraph with '{REASON} ...':\n  " + "\n  ".join(offenders)
    )


def test_pending_long_functions_are_still_pending():
    """The allow-list cannot go stale: each entry names a function that exists and is still long
    without a reason; once its branch lands and it is split (or explained), the entry must go."""
    stale = []
    for (rel, qualname), branch in sorted(PENDING_IN_OTHER_BRANCHES.items()):
        path = REPO / rel
        found = [f for f in functions(path.read_text(encoding="utf-8"))] if path.exists() else []
        match = [f for f in found if f.qualname == qualname]
        if not match:
            stale.append(f"{rel}::{qualname} ({branch}): no such function any more")
        elif match[0].length <= MAX_LINES:
            stale.append(f"{rel}::{qualname} ({branch}): now {match[0].length} lines")
        elif match[0].reason:
            stale.append(f"{rel}::{qualname} ({branch}): now says why it is long")
    assert not stale, "remove from PENDING_IN_OTHER_BRANCHES (tests/unit/test_code_shape.py):\n  " + "\n  ".join(stale)


def test_long_function_rule_catches_a_long_function():
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_LINES))
    long_fn = f"class C:\n    def m(self):\n{textwrap.indent(body, '    ')}"
    assert [f.qualname for f in unexplained_long(long_fn)] == ["C.m"]
    assert functions(long_fn)[0].length == MAX_LINES + 1
    explained = f'def f():\n    """{REASON} it is one table."""\n{body}'
    assert unexplained_long(explained) == []
    reason_too_late = f'def f():\n    """Sums.\n\n    {REASON} of X."""\n{body}'
    assert [f.qualname for f in unexplained_long(reason_too_late)] == ["f"]
    nested = f"def outer():\n    def inner():\n{textwrap.indent(body, '    ')}    return inner\n"
    assert [f.qualname for f in unexplained_long(nested)] == ["outer", "outer.inner"]
    decorated = "@a\n@b\n" + "def f():\n" + "".join(f"    x{i} = {i}\n" for i in range(MAX_LINES - 1))
    assert unexplained_long(decorated) == []  # decorators are not counted: exactly MAX_LINES


# ------------------------------------------------------------------------------------------------
# rule 2: no module imports another's private names
# ------------------------------------------------------------------------------------------------
def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _private_module_home(module: str) -> str | None:
    """The package a private module belongs to (``collar._kernels`` -> ``collar``), or None if no
    part of the dotted name is private."""
    parts = module.split(".")
    for i, part in enumerate(parts):
        if _private(part):
            return ".".join(parts[:i])
    return None


def private_imports(source: str, importer: str, modules: set[str], tops: set[str]) -> list[str]:
    """Imports (and attribute uses) of first-party private names by module ``importer``."""
    out: list[str] = []
    is_package = any(m.startswith(importer + ".") for m in modules)
    bound: dict[str, str] = {}  # local name -> first-party module it refers to

    def first_party(mod: str) -> bool:
        return mod.split(".")[0] in tops

    def module_use(mod: str, line: int) -> None:
        home = _private_module_home(mod)
        if home is not None and not (importer == home or importer.startswith(home + ".")):
            out.append(f"line {line}: private module {mod} used outside its package {home}")

    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if first_party(a.name):
                    module_use(a.name, node.lineno)
                    if a.asname:
                        bound[a.asname] = a.name
                    else:
                        bound[a.name.split(".")[0]] = a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = importer.split(".") if is_package else importer.split(".")[:-1]
                pkg = pkg[: len(pkg) - (node.level - 1)]
                base = ".".join([*pkg, base] if base else pkg)
            if not first_party(base):
                continue
            module_use(base, node.lineno)
            for a in node.names:
                full = f"{base}.{a.name}"
                if full in modules:  # a submodule
                    module_use(full, node.lineno)
                    bound[a.asname or a.name] = full
                elif _private(a.name):
                    out.append(f"line {node.lineno}: from {base} import {a.name}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            chain, v = [], node.value
            while isinstance(v, ast.Attribute):
                chain.append(v.attr)
                v = v.value
            if isinstance(v, ast.Name) and v.id in bound:
                mod = ".".join([bound[v.id], *reversed(chain)])
                if f"{mod}.{node.attr}" in modules:  # a private submodule, reached as an attribute
                    module_use(f"{mod}.{node.attr}", node.lineno)
                elif mod in modules and mod != importer:
                    out.append(f"line {node.lineno}: {mod}.{node.attr}")
    return out


@functools.cache
def _all_private_uses() -> list[tuple[str, str]]:
    """(file, "line N: what") of every private use in the repository."""
    modules, tops = _first_party()
    return [(_rel(p), hit) for p in _py_files(*SOURCE_ROOTS)
            for hit in private_imports(p.read_text(encoding="utf-8"), module_name(_rel(p)), modules, tops)]


def _what(hit: str) -> str:
    return hit.split(": ", 1)[1]


def test_no_private_cross_imports():
    offenders = [f"{rel} {hit}" for rel, hit in _all_private_uses() if (rel, _what(hit)) not in PENDING_PRIVATE_USES]
    assert not offenders, (
        "private names used across modules: make what is shared public (or move it into a private "
        "module of the package, or into collar_testing for tests):\n  " + "\n  ".join(offenders)
    )


def test_pending_private_uses_are_still_pending():
    found = {(rel, _what(hit)) for rel, hit in _all_private_uses()}
    stale = [f"{rel}: {what} ({why})" for (rel, what), why in sorted(PENDING_PRIVATE_USES.items())
             if (rel, what) not in found]
    assert not stale, "remove from PENDING_PRIVATE_USES (tests/unit/test_code_shape.py):\n  " + "\n  ".join(stale)


def test_private_import_rule_catches_offences():
    modules = {"collar", "collar.simplify", "collar._kernels", "collar.db", "collar.db.runs", "collar_testing"}
    tops = {"collar", "collar_testing"}

    def check(src: str, importer: str = "collar.epsilon") -> list[str]:
        return private_imports(textwrap.dedent(src), importer, modules, tops)

    assert check("from collar.simplify import _fan, ring\n") == ["line 1: from collar.simplify import _fan"]
    assert check("import collar.db.runs as q\nq._claim_sql\n") == ["line 2: collar.db.runs._claim_sql"]
    assert check("from collar.db import runs\nruns._x\n") == ["line 2: collar.db.runs._x"]
    assert check("import collar.db.runs\ncollar.db.runs._x()\n") == ["line 2: collar.db.runs._x"]
    assert check("from . import _helpers\n", "collar.db.runs") == ["line 1: from collar.db import _helpers"]
    # a private module: shared inside its package, not outside; its private names stay private
    assert check("from collar._kernels import walk\nfrom collar import _kernels\n") == []
    assert check("from collar._kernels import walk\n", "tests.unit.test_x") == [
        "line 1: private module collar._kernels used outside its package collar"]
    assert check("import collar\ncollar._kernels.walk\n") == []
    assert check("import collar\ncollar._kernels.walk\n", "bench_x") == [
        "line 2: private module collar._kernels used outside its package collar"]
    assert check("from collar._kernels import _inner\n") == ["line 1: from collar._kernels import _inner"]
    # what is allowed: public names, dunders, own privates, third-party privates, private aliases
    assert check("from collar.simplify import ring, __doc__\nimport numpy._core\nimport triangle as _t\n"
                 "from numpy import _x\n_t._private\nself._y\n") == []


# ------------------------------------------------------------------------------------------------
# rule 3: noqa and type: ignore name the code they silence
# ------------------------------------------------------------------------------------------------
_NOQA = re.compile(r"#\s*noqa\b(?P<rest>[^#]*)", re.IGNORECASE)
_NOQA_CODES = re.compile(r":\s*[A-Z]+[0-9]+(\s*,\s*[A-Z]+[0-9]+)*")
_IGNORE = re.compile(r"#\s*type:\s*ignore\b(?P<rest>\S*)")


def blanket_suppressions(source: str) -> list[str]:
    """Comments (not strings) with a ``noqa`` or ``type: ignore`` that names no code."""
    out = []
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type != tokenize.COMMENT:
            continue
        m = _NOQA.search(tok.string)
        if m and not _NOQA_CODES.match(m.group("rest").strip()):
            out.append(f"line {tok.start[0]}: {tok.string.strip()}")
        m = _IGNORE.search(tok.string)
        if m and not m.group("rest").startswith("["):
            out.append(f"line {tok.start[0]}: {tok.string.strip()}")
    return out


def test_suppressions_name_their_code():
    offenders = [f"{_rel(p)} {hit}" for p in _py_files(*SOURCE_ROOTS)
                 for hit in blanket_suppressions(p.read_text(encoding="utf-8"))]
    assert not offenders, (
        "blanket suppressions: name the code (# noqa: F401, # type: ignore[arg-type]) or fix the line:\n  "
        + "\n  ".join(offenders)
    )


def test_suppression_rule_catches_blanket_ones():
    src = textwrap.dedent("""\
        import os  # noqa
        import re  # NOQA:
        import io  # noqa: F401
        import sys  # noqa:E402,F401
        x = 1  # type: ignore
        y = 2  # type: ignore[assignment]
        s = "# noqa in a string is not a comment"
    """)
    assert blanket_suppressions(src) == ["line 1: # noqa", "line 2: # NOQA:", "line 5: # type: ignore"]


# ------------------------------------------------------------------------------------------------
# rule 4: the worker holds no SQL
# ------------------------------------------------------------------------------------------------
_SQL_KEYWORD = re.compile(r"\b(SELECT|INSERT|UPDATE|DELETE|COPY)\b")
_SQL_STATEMENT = re.compile(r"\b(insert\s+into|delete\s+from|update\s+[\w.\"]+\s+set|select\s.+\sfrom)\b",
                            re.IGNORECASE | re.DOTALL)
_SENDS = {"execute", "executemany"}  # (``copy`` is numpy's too: a COPY statement is caught as a literal)


def sql_in(source: str) -> list[str]:
    """SQL string literals (docstrings aside) and statements sent directly, in a module."""
    tree = ast.parse(source)
    docstrings = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                docstrings.add(id(first.value))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            if _SQL_KEYWORD.search(node.value) or _SQL_STATEMENT.search(node.value):
                out.append(f"line {node.lineno}: {node.value.strip()[:60]!r}")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in _SENDS:
            out.append(f"line {node.lineno}: .{node.func.attr}(...)")
        elif isinstance(node, ast.ImportFrom) and node.module == "psycopg" and any(a.name == "sql" for a in node.names):
            out.append(f"line {node.lineno}: from psycopg import sql")
        elif isinstance(node, ast.Import | ast.ImportFrom) and any(
                (getattr(node, "module", None) or a.name).startswith("psycopg.sql") for a in node.names):
            out.append(f"line {node.lineno}: psycopg.sql")
    return sorted(out, key=lambda hit: int(hit.split(":")[0].split()[1]))


def test_worker_holds_no_sql():
    hits = sql_in((REPO / WORKER).read_text(encoding="utf-8"))
    assert not hits, f"SQL in {WORKER}: move it to a function of collar/db/ and call that:\n  " + "\n  ".join(hits)


def test_worker_sql_rule_catches_sql():
    src = textwrap.dedent('''\
        """Claims use SELECT ... FOR UPDATE SKIP LOCKED (prose in a docstring is fine)."""
        from psycopg import sql
        STAGES = {"select": 0.1}
        def f(conn, run_id):
            """Updates the run."""
            conn.execute("UPDATE model.runs SET status = 'done' WHERE id = %s", (run_id,))
            q = f"delete from model.runs where id = {run_id}"
            return "select id from model.runs"
        def g(cur, xyz):
            cur.copy("COPY model.run_vertices FROM STDIN (FORMAT BINARY)")
            return xyz.copy()
    ''')
    assert [h.split(":")[0] for h in sql_in(src)] == ["line 2", "line 6", "line 6", "line 7", "line 8", "line 10"]


# ------------------------------------------------------------------------------------------------
# rule 5: the geometry core knows no database
# ------------------------------------------------------------------------------------------------
#: the modules of collar that may know the database besides collar.db.* (docs/design.md §6)
DATABASE_AWARE = {"collar.worker", "collar.api", "collar.cli", "collar.oneshot"}
_DATABASE_LIBS = ("collar.db", "psycopg", "sqlalchemy", "geoalchemy2")


def database_imports(source: str) -> list[str]:
    """Imports of the database layer or a database library, anywhere in a module."""
    def is_db(mod: str) -> bool:
        return any(mod == lib or mod.startswith(lib + ".") for lib in _DATABASE_LIBS)

    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [f"line {node.lineno}: import {a.name}" for a in node.names if is_db(a.name)]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            if is_db(node.module):
                out.append(f"line {node.lineno}: from {node.module} import ...")
            else:
                out += [f"line {node.lineno}: from {node.module} import {a.name}" for a in node.names
                        if is_db(f"{node.module}.{a.name}")]
    return out


def test_geometry_core_knows_no_database():
    offenders = []
    for p in _py_files("src"):
        mod = module_name(_rel(p))
        if mod == "collar.db" or mod.startswith("collar.db.") or mod in DATABASE_AWARE:
            continue
        offenders += [f"{_rel(p)} {hit}" for hit in database_imports(p.read_text(encoding="utf-8"))]
    assert not offenders, (
        "database imports in the geometry core: pass arrays in and out, and let collar.db / the worker "
        "do the database side:\n  " + "\n  ".join(offenders)
    )


def test_database_rule_catches_imports():
    src = textwrap.dedent("""\
        import numpy as np
        from collar import db
        from collar.db.runs import claim
        def f():
            import psycopg
            import sqlalchemy.orm as orm
            from geoalchemy2 import Geometry
        from collar.mesh import TriMesh  # collar.db in a comment is fine
    """)
    assert database_imports(src) == ["line 2: from collar import db", "line 3: from collar.db.runs import ...",
                                     "line 5: import psycopg", "line 6: import sqlalchemy.orm",
                                     "line 7: from geoalchemy2 import ..."]


# ------------------------------------------------------------------------------------------------
# rule 6: design citations resolve
# ------------------------------------------------------------------------------------------------
DESIGN = "docs/design.md"
CITING_ROOTS = ("src", "sql", "migrations", "tests", "bench")
#: (file, citation) still unresolved on this branch because the file belongs to another branch
PENDING_CITATIONS: dict[tuple[str, str], str] = {
}
_CITATION = re.compile(r"(docs/design\.md|\bDESIGN(?:\.md)?)\s+§\s*(\d+(?:\.\d+)*)")


def design_sections(design_text: str) -> set[str]:
    """Section numbers of the design document's headings (``## 3. The four steps`` -> ``3``)."""
    return {m.group(1) for m in re.finditer(r"^#{2,4}\s+(\d+(?:\.\d+)*)\.?\s", design_text, re.MULTILINE)}


def unresolved_citations(text: str, sections: set[str]) -> list[str]:
    out = []
    for m in _CITATION.finditer(text):
        doc, number = m.groups()
        if doc != DESIGN or number not in sections:
            out.append(f"{doc} §{number}")
    return out


def _citing_files() -> list[Path]:
    files = [p for root in CITING_ROOTS for p in sorted((REPO / root).rglob("*"))
             if p.suffix in {".py", ".sql", ".md"} and p.is_file() and "__pycache__" not in p.parts
             and not any(part.startswith(".") or part.endswith(".egg-info") for part in p.relative_to(REPO).parts)]
    files = [p for p in files if p != Path(__file__).resolve()]  # this file cites dangling ones on purpose
    return files + [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


def test_design_citations_resolve():
    sections = design_sections((REPO / DESIGN).read_text(encoding="utf-8"))
    assert {"2", "3.2", "5", "7"} <= sections  # the headings are found at all
    found = {(_rel(p), c) for p in _citing_files() for c in unresolved_citations(p.read_text(encoding="utf-8"), sections)}
    offenders = sorted(found - set(PENDING_CITATIONS))
    assert not offenders, f"citations of sections {DESIGN} does not have (or of a document the repository lacks):\n  " + \
        "\n  ".join(f"{rel}: {c}" for rel, c in offenders)
    stale = sorted(set(PENDING_CITATIONS) - found)
    assert not stale, "remove from PENDING_CITATIONS (tests/unit/test_code_shape.py): " + ", ".join(map(str, stale))


def test_citation_rule_catches_dangling_ones():
    sections = design_sections("# t\n\n## 3. Steps\n\n### 3.2 Step 2 — CDT\n\n## 5. Invariants\n")
    assert sections == {"3", "3.2", "5"}
    text = "see docs/design.md §3.2 and docs/design.md §5, not docs/design.md §9 nor DESIGN §7 or DESIGN.md §3"
    assert unresolved_citations(text, sections) == ["docs/design.md §9", "DESIGN §7", "DESIGN.md §3"]


@pytest.mark.parametrize("rel", [WORKER, "tests/unit/test_code_shape.py"])
def test_checkers_parse_real_files(rel):
    """The checkers run on real files without error (a syntax they cannot read would hide offences)."""
    src = (REPO / rel).read_text(encoding="utf-8")
    assert functions(src) and isinstance(blanket_suppressions(src), list)


def census() -> str:
    """The counts of the shape rules, for a closing note: ``python tests/unit/test_code_shape.py``."""
    long = [(_rel(p), f) for p in _py_files(*LENGTH_ROOTS) for f in functions(p.read_text(encoding="utf-8"))
            if f.length > MAX_LINES]
    noqa = [tok for p in _py_files(*SOURCE_ROOTS)
            for tok in tokenize.generate_tokens(io.StringIO(p.read_text(encoding="utf-8")).readline)
            if tok.type == tokenize.COMMENT and _NOQA.search(tok.string)]
    blanket = [hit for p in _py_files(*SOURCE_ROOTS) for hit in blanket_suppressions(p.read_text(encoding="utf-8"))]
    lines = [f"functions over {MAX_LINES} lines: {len(long)} "
             f"({sum(not f.reason for _, f in long)} without a reason, "
             f"{sum((r, f.qualname) in PENDING_IN_OTHER_BRANCHES for r, f in long)} pending in other branches)"]
    lines += [f"  {f.length:4d} {r}::{f.qualname}{'  [Long because]' if f.reason else ''}"
              for r, f in sorted(long, key=lambda rf: -rf[1].length)]
    uses = _all_private_uses()
    lines.append(f"private cross-module uses: {len(uses)}")
    lines += [f"  {rel} {hit}" for rel, hit in uses]
    lines.append(f"noqa comments: {len(noqa)} ({len(blanket)} blanket noqa / type: ignore)")
    lines.append(f"SQL in {WORKER}: {len(sql_in((REPO / WORKER).read_text(encoding='utf-8')))}")
    core = [p for p in _py_files("src") if not module_name(_rel(p)).startswith("collar.db")
            and module_name(_rel(p)) not in DATABASE_AWARE | {"collar.db"}]
    lines.append(f"database imports in the geometry core: "
                 f"{sum(len(database_imports(p.read_text(encoding='utf-8'))) for p in core)}")
    sections = design_sections((REPO / DESIGN).read_text(encoding="utf-8"))
    cites = [(_rel(p), c) for p in _citing_files() for c in unresolved_citations(p.read_text(encoding="utf-8"), sections)]
    lines.append(f"unresolved design citations: {len(cites)}")
    lines += [f"  {rel}: {c}" for rel, c in cites]
    return "\n".join(lines)


if __name__ == "__main__":
    print(census())
