"""A second connection running statements beside the caller's, for work PostgreSQL does on one core
per statement (index builds: a GiST build is single-process, a B-tree build sorts in at most a few
workers).

Used by ``collar load`` (collar.db.meshes) to build a model's indexes two at a time: at 10 M LR
faces the GiST on ``geom`` and the layer's GiST took 18.6 + 11.0 s one after the other on one
connection (load average 3.8), the keys another 7.8 s.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable, Mapping

import psycopg
from psycopg import sql

log = logging.getLogger(__name__)

#: a statement and what to call once it is done (progress)
Job = tuple[sql.Composed, Callable[[], None]]


def open_like(conn: psycopg.Connection, role: str, *, autocommit: bool = True) -> psycopg.Connection:
    """A new connection to ``conn``'s database, as ``role`` (``conn``'s current role: a session that
    took its role with ``SET ROLE`` or ``options=-c role=...`` gets the same one). Nothing is run
    on ``conn``, so no transaction is opened on it."""
    params = conn.info.get_parameters()
    if conn.info.password:
        params["password"] = conn.info.password
    other = psycopg.connect(**params, autocommit=autocommit)  # type: ignore[arg-type]
    try:
        got = other.execute("SELECT current_user").fetchone()
        if got and got[0] != role:
            other.execute(sql.SQL("SET ROLE {}").format(sql.Identifier(role)))
    except BaseException:
        other.close()
        raise
    return other


class SideConnection:
    """Statements run on a second connection, in a thread, each in its own transaction, in the
    order submitted; :meth:`drain` lets the caller's connection take them too.

    :meth:`submit` queues one (the side runs it as soon as it is free, e.g. while the caller
    copies rows); :meth:`drain` runs queued statements on ``conn`` as well until none is left,
    waits for the side's, and raises the first failure. Two connections pulling from one queue
    in the order given (longest build first) is a longest-first schedule: a build slowed by
    another job on the machine does not hold up one the other connection could take.
    ``inline=True`` (or a second connection that cannot be opened) leaves everything to
    :meth:`drain` on ``conn``: the same results without a second backend (a small load is not
    worth one). ``role``: the role the statements run as (``conn``'s current one).

    On a failure of a side statement the caller's running statement is cancelled, so the caller
    does not finish an 18 s index build of a load that has already failed (:attr:`error` is the
    side's failure); :meth:`close` cancels the side's running statement and drops what is queued.
    """

    def __init__(self, conn: psycopg.Connection, settings: Mapping[str, str], *, role: str, inline: bool = False) -> None:
        self._main = conn
        self._settings = dict(settings)
        self._queued: queue.Queue[Job | None] = queue.Queue()  # None: stop
        self._idle = threading.Condition()
        self._outstanding = 0
        self._stopping = False
        self.error: BaseException | None = None
        self._side: psycopg.Connection | None = None
        self._thread: threading.Thread | None = None
        if not inline:
            try:
                self._side = open_like(conn, role)
                for key, value in self._settings.items():
                    self._side.execute("SELECT set_config(%s, %s, false)", (key, value))
            except psycopg.Error as exc:  # e.g. no connection slot left: the same work, one at a time
                log.info("no second connection for the index builds (%s): building them one by one", exc)
                if self._side is not None:
                    self._side.close()
                self._side = None
        if self._side is not None:
            self._thread = threading.Thread(target=self._work, name="collar-side-connection", daemon=True)
            self._thread.start()

    @property
    def parallel(self) -> bool:
        """Whether a second connection takes statements (else :meth:`drain` runs them all on ``conn``)."""
        return self._side is not None

    def submit(self, stmt: sql.Composed, done: Callable[[], None] = lambda: None) -> None:
        with self._idle:
            self._outstanding += 1
        self._queued.put((stmt, done))

    def drain(self) -> None:
        """Take queued statements on the caller's connection too, until none is left; then wait
        for the side's; the first failure (either connection's) is raised here."""
        while self.error is None:
            try:
                item = self._queued.get_nowait()
            except queue.Empty:
                break
            assert item is not None  # only close() stops, after the last drain
            stmt, done = item
            try:
                with self._main.transaction():
                    for key, value in self._settings.items():
                        self._main.execute("SELECT set_config(%s, %s, true)", (key, value))
                    self._main.execute(stmt)
                done()
            finally:
                self._finished()
        with self._idle:
            while self._outstanding and self.error is None:
                self._idle.wait()
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Stop: cancel a side statement still running, drop the queued ones, close the connection."""
        if self._side is None or self._thread is None:
            return
        self._stopping = True
        with self._idle:
            busy = self._outstanding > 0
        if busy:
            self._side.cancel()
        self._queued.put(None)
        self._thread.join()
        self._side.close()
        self._side = None

    def _finished(self) -> None:
        with self._idle:
            self._outstanding -= 1
            self._idle.notify_all()

    def _work(self) -> None:
        assert self._side is not None
        while (item := self._queued.get()) is not None:
            stmt, done = item
            try:
                if not self._stopping and self.error is None:
                    self._side.execute(stmt)
                    done()
            except BaseException as exc:  # reported to the caller by drain()
                if self.error is None and not self._stopping:
                    self.error = exc
                    self._main.cancel()  # the caller's statement of a load that has failed
            finally:
                self._finished()
