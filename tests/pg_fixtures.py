"""A real PostgreSQL server for the tests: a throwaway cluster from Debian's packages.

One cluster per test session (``initdb`` into a temporary folder, started on a
free loopback port with its socket in that folder, stopped and removed after);
each test gets a database of its own (:meth:`PgServer.new_database`). Host
connections need a password (``scram-sha-256``), so wrong credentials are
refused as on a real site. ``initdb`` refuses to run as root: as root the
cluster runs as the package's ``postgres`` user.

A test that stops or restarts the server gets a cluster of its own
(:func:`pg_server_of_own`), so the session's stays up for the others.
:class:`PgServer` is also what ``benchmarks/fleet.py`` runs its fleet on.

Without the server binaries or psycopg the tests skip, under CI they fail
(:func:`tests.system_parts.missing`); ``python3 dev.py`` installs both.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import uuid
from pathlib import Path

import pytest

from tests.system_parts import missing

PG_USER = "handeye"
PG_PASSWORD = "pg-test-secret-4711"


def pg_bin(name: str) -> str | None:
    """The path of PostgreSQL's server program ``name`` (the newest installed version)."""
    found = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return found[-1] if found else shutil.which(name)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _as_cluster_user(cmd: list[str]) -> list[str]:
    if os.geteuid() != 0:
        return cmd
    try:
        pwd.getpwnam("postgres")
    except KeyError:
        raise RuntimeError("running as root and there is no postgres user "
                           "(Debian package postgresql)") from None
    return ["runuser", "-u", "postgres", "--", *cmd]


class PgServer:
    """A throwaway cluster in a temporary folder, running on ``host``:``port``.

    Connect with ``url(db)`` and :data:`PG_PASSWORD`. :meth:`stop`, :meth:`start`
    and :meth:`restart` keep its port and its data; :meth:`remove` stops it and
    deletes the folder.

    Parameters
    ----------
    max_connections : the server's ``max_connections``.
    fsync : ``False`` (the tests) skips the disk flushes; ``True`` (the benchmark)
        keeps them, so a commit costs what it costs on a site.

    Raises
    ------
    RuntimeError : ``initdb`` / ``pg_ctl`` are not installed, or the cluster
        cannot be made or started.
    """

    def __init__(self, max_connections: int = 60, fsync: bool = False) -> None:
        initdb, self.pg_ctl = pg_bin("initdb"), pg_bin("pg_ctl")
        if initdb is None or self.pg_ctl is None:
            raise RuntimeError("initdb / pg_ctl not found (Debian package postgresql)")
        self.host = "127.0.0.1"
        self.folder = Path(tempfile.mkdtemp(prefix="handeye-pg-"))
        try:
            if os.geteuid() == 0:
                shutil.chown(self.folder, "postgres")
            pwfile = self.folder / "pw"
            pwfile.write_text(PG_PASSWORD + "\n")
            if os.geteuid() == 0:
                shutil.chown(pwfile, "postgres")
            self.data = self.folder / "db"
            self._pg([initdb, "-D", str(self.data), "-U", PG_USER, f"--pwfile={pwfile}",
                      "--auth-host=scram-sha-256", "--auth-local=trust", "-E", "UTF8",
                      "--no-sync"], timeout_s=120)
            self.port = _free_port()
            self._options = (f"-k {self.folder} -p {self.port} -h {self.host}"
                             f" -c max_connections={max_connections}"
                             + ("" if fsync else " -c fsync=off"))
            self.start()
        except BaseException:
            shutil.rmtree(self.folder, ignore_errors=True)
            raise

    def _pg(self, cmd: list[str], timeout_s: float = 90) -> None:
        done = subprocess.run(_as_cluster_user(cmd), capture_output=True, text=True,
                              timeout=timeout_s)
        if done.returncode != 0:
            raise RuntimeError(f"{Path(cmd[0]).name} {cmd[1:3]} failed ({done.returncode}): "
                               f"{(done.stderr or done.stdout).strip()[-2000:]}")

    def start(self) -> None:
        """Start the server on its port and wait until it accepts connections."""
        self._pg([self.pg_ctl, "-D", str(self.data), "-o", self._options, "-l",
                  str(self.folder / "log"), "-w", "-t", "60", "start"])

    def stop(self, mode: str = "fast") -> None:
        """Stop the server (``fast``: its sessions are ended, as at a site's restart)."""
        self._pg([self.pg_ctl, "-D", str(self.data), "-m", mode, "-w", "-t", "60", "stop"])

    def restart(self, mode: str = "fast") -> None:
        """Stop the server and start it again on the same port: every session ends, the
        data stays (what an operator's ``systemctl restart postgresql`` does)."""
        self.stop(mode)
        self.start()

    def remove(self) -> None:
        subprocess.run(_as_cluster_user([self.pg_ctl, "-D", str(self.data), "-m", "immediate",
                                         "stop"]), capture_output=True, timeout=60)
        shutil.rmtree(self.folder, ignore_errors=True)

    def url(self, database: str = "postgres", user: str = PG_USER) -> str:
        return f"postgresql://{user}@{self.host}:{self.port}/{database}"

    def admin(self):
        import psycopg

        return psycopg.connect(self.url(), password=PG_PASSWORD, autocommit=True)

    def new_database(self) -> str:
        """A fresh, empty database's name."""
        name = f"t_{uuid.uuid4().hex[:12]}"
        from psycopg import sql

        with self.admin() as db:
            db.execute(sql.SQL("CREATE DATABASE {}").format(sql.Identifier(name)))
        return name


def _new_server() -> PgServer:
    try:
        import psycopg  # noqa: F401
    except ImportError:
        missing("psycopg is not installed (PyPI psycopg[binary])")
    if pg_bin("initdb") is None or pg_bin("pg_ctl") is None:
        missing("initdb / pg_ctl not found (Debian package postgresql)")
    if os.geteuid() == 0:
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            missing("running as root and there is no postgres user (Debian package postgresql)")
    return PgServer()


@pytest.fixture(scope="session")
def pg_server():
    """The session's PostgreSQL cluster (started on first use, stopped at the end)."""
    server = _new_server()
    try:
        yield server
    finally:
        server.remove()


@pytest.fixture(scope="module")
def pg_server_of_own():
    """A cluster for this test module alone: its tests stop, start and restart it."""
    server = _new_server()
    try:
        yield server
    finally:
        server.remove()


@pytest.fixture
def pg_url(pg_server, monkeypatch) -> str:
    """A fresh database's URL on the session's cluster, its password in the environment."""
    monkeypatch.setenv("HANDEYE_PG_PASSWORD", PG_PASSWORD)
    return pg_server.url(pg_server.new_database())
