"""The PostgreSQL store's one connection, re-opened after a server restart or a drop.

A psycopg connection is dead for good once its server restarts or the link
drops. :class:`PgConnection` holds the store's connection and replaces it:

- **before a use**, when the server has sent something while the connection
  sat idle (a restart's "terminating connection due to administrator
  command", or the end of the socket): one round trip confirms, and a dead
  connection is replaced before the statement is sent, so the statement runs
  exactly once;
- **after a use that lost the connection** (it broke while the statement was
  on its way): the use is made once more on a new connection. A write that may
  have landed before the break is first looked for (``landed``), so a retried
  write never leaves a row twice.

Each new connection runs ``on_connect`` (the store takes its cell's lock
there). While the server cannot be reached each use raises :class:`StoreError`
at once (one line) and the next use tries again: nothing waits here, nothing
is kept here (the job manager keeps a run's writes, :mod:`service.api.store_backlog`).

TCP keepalives (and ``tcp_user_timeout``) make a link that died without a word
fail within about :data:`DEAD_LINK_S` seconds instead of hanging.
"""

from __future__ import annotations

import logging
import re
import select
import threading
from collections.abc import Callable
from typing import Any, TypeVar

import psycopg
from psycopg.rows import dict_row

from service.api.store_errors import CellTakenError, StoreError
from service.api.store_url import password_from_env
from service.redaction import register_secret

log = logging.getLogger("handeye.store")

T = TypeVar("T")
NOT_LANDED: Any = object()
"""What a ``landed`` check returns when the write it looks for is not in the database."""
DEAD_LINK_S = 30
_LOST = (psycopg.OperationalError, psycopg.InterfaceError)


def connect(url: str, connect_timeout_s: float = 5.0) -> psycopg.Connection:
    """An autocommit connection to ``url``, the password from the environment.

    Raises
    ------
    StoreError : unreachable server, unknown database, wrong credentials.
    """
    password = password_from_env()
    register_secret(password)
    kwargs: dict[str, Any] = {
        "autocommit": True, "row_factory": dict_row,
        "connect_timeout": max(1, int(round(connect_timeout_s))),
        "application_name": "handeye",
        "keepalives": 1, "keepalives_idle": 10, "keepalives_interval": 5,
        "keepalives_count": 3, "tcp_user_timeout": DEAD_LINK_S * 1000,
    }
    if password is not None:
        kwargs["password"] = password
    try:
        return psycopg.connect(url, **kwargs)
    except psycopg.Error as e:
        raise StoreError(one_line(e)) from None


def one_line(e: BaseException) -> str:
    """A psycopg error's message on one line, without libpq's "connection failed:"."""
    text = " ".join(str(e).split())
    return re.sub(r"^connection failed:\s*", "", text) or type(e).__name__


def _server_spoke(db: psycopg.Connection) -> bool:
    """Whether the server sent something on an idle connection (nothing is expected:
    no LISTEN), without waiting."""
    poller = select.poll()
    poller.register(db.fileno(), select.POLLIN | select.POLLERR | select.POLLHUP)
    return bool(poller.poll(0))


class PgConnection:
    """The connection to ``url``, opened now and re-opened when it is found dead.

    Parameters
    ----------
    url : the database (``postgresql://user@host:port/dbname``).
    on_connect : ``on_connect(db, previous_pid)`` on every new connection, before
        any use: ``previous_pid`` is the server process of the connection it
        replaces (``None`` for the first). What it raises fails the use.
    connect_timeout_s : how long one connection attempt may take [s].

    Raises
    ------
    StoreError : the first connection cannot be opened.
    """

    def __init__(self, url: str,
                 on_connect: Callable[[psycopg.Connection, int | None], None] | None = None,
                 connect_timeout_s: float = 5.0) -> None:
        self.url = url
        self.lock = threading.RLock()
        self.reconnects = 0
        self._on_connect = on_connect
        self._connect_timeout_s = connect_timeout_s
        self._depth = 0
        self._closed = False
        self._pid: int | None = None
        self._db: psycopg.Connection | None = None
        self._db = self._open(previous_pid=None)

    def _open(self, previous_pid: int | None) -> psycopg.Connection:
        db = connect(self.url, self._connect_timeout_s)
        try:
            if self._on_connect is not None:
                self._on_connect(db, previous_pid)
        except psycopg.Error as e:  # the server went away again, between connect and lock
            db.close()
            raise StoreError(one_line(e)) from None
        except BaseException:
            db.close()
            raise
        self._pid = db.info.backend_pid
        return db

    def close(self) -> None:
        """Close the connection; every later use raises :class:`StoreError`."""
        with self.lock:
            self._closed = True
            if self._db is not None:
                self._db.close()

    def run(self, work: Callable[[psycopg.Connection], T],
            landed: Callable[[psycopg.Connection], Any] | None = None) -> T:
        """``work(db)`` on a live connection; once more on a new one if it was lost.

        ``landed(db)``, given for a write that must not happen twice, looks on the
        new connection for what the lost attempt may have written: its result
        (what ``work`` would have returned) when it finds it, :data:`NOT_LANDED`
        when it does not. Inside another use (a transaction that calls other
        methods of the store) ``work`` runs on the same connection and nothing is
        retried here: the outer use is.

        Raises
        ------
        StoreError : the server cannot be reached (now, or again after a lost
            attempt); what ``on_connect`` raises on a new connection.
        psycopg.Error : the statement failed on a live connection (a bug, a
            constraint): not a connection problem, so not retried.
        """
        with self.lock:
            if self._depth:
                return work(self._db)
            self._depth += 1
            try:
                return self._run(work, landed)
            finally:
                self._depth -= 1

    def _run(self, work: Callable[[psycopg.Connection], T],
             landed: Callable[[psycopg.Connection], Any] | None) -> T:
        db = self._usable()
        try:
            return work(db)
        except _LOST as e:
            if not db.closed:
                raise
            lost = e
        log.warning("store: the connection to the database broke during a use (%s); "
                    "reconnecting", one_line(lost))
        db = self._replace()
        try:
            if landed is not None:
                found = landed(db)
                if found is not NOT_LANDED:
                    return found
            return work(db)
        except _LOST as e:
            if not db.closed:
                raise
            raise StoreError(f"the connection to the database broke twice in a row: "
                             f"{one_line(e)}") from None

    def _usable(self) -> psycopg.Connection:
        """The connection, replaced first when it is closed or the server ended it."""
        if self._closed:
            raise StoreError("the store is closed")
        db = self._db
        if db is None or db.closed:
            return self._replace()
        if _server_spoke(db):
            try:
                db.execute("")  # reads what the server said: a notice, or the end
            except _LOST as e:
                if not db.closed:
                    raise
                log.warning("store: the database ended the connection (%s); reconnecting",
                            one_line(e))
                return self._replace()
        return db

    def _replace(self) -> psycopg.Connection:
        """A new connection in place of the dead one (which is closed first)."""
        old, self._db = self._db, None
        if old is not None:
            old.close()
        try:
            self._db = self._open(previous_pid=self._pid)
        except CellTakenError:
            raise
        except StoreError as e:
            raise StoreError(f"the store database cannot be reached: {e}") from None
        self.reconnects += 1
        log.info("store: reconnected to the database (server process %s)", self._pid)
        return self._db
