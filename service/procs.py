"""Child processes that die with the service, and a registry to end the ones that did not.

The service starts child processes for a run: the simulated controller
(:mod:`service.run.simcell`) and the ``ur_rtde`` worker (:mod:`service.robot.ur`).
If the service is killed (``kill -9``, a crash, the OOM killer) they must not
live on: an orphaned simulated controller keeps UR's ports and every later run
fails, an orphaned worker keeps the robot connection open.

Two defences:

- **The child dies with its parent.** :func:`die_with_parent`, called first
  thing in the child, sets Linux's parent-death signal (``prctl
  PR_SET_PDEATHSIG``) and starts a thread that polls ``getppid()`` as a fallback
  (other systems; and the parent-death signal follows the *thread* that
  started the child, so the poll also covers a parent whose starting thread is
  gone). The parent's pid is passed in, so a parent that died before the child
  got this far is noticed too.
- **The service ends stale children at start.** Every child is recorded with
  its identity (:class:`ProcessIdentity`: pid, start time in clock ticks since
  boot, boot id, command line) and its owner's (the service process) in a JSON
  file next to the job database (:func:`registry_path`). At start,
  :meth:`ChildRegistry.end_stale` ends only a recorded child whose owner is no
  longer alive *and* whose pid, start time, boot id and command line all still
  match: a recycled pid or a forged record never matches, so nothing the
  service did not start is ever signalled.

Linux only (``/proc``); elsewhere identities are unknown, nothing is recorded
and only the ``getppid()`` poll protects.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import json
import logging
import os
import signal
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

log = logging.getLogger("handeye.procs")

PR_SET_PDEATHSIG = 1
PARENT_POLL_S = 0.2
END_GRACE_S = 3.0
EXEC_WAIT_S = 2.0


# ---------------------------------------------------------------- the child's side


def set_parent_death_signal(sig: int = signal.SIGTERM) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent dies; ``False`` if not Linux.

    The signal follows the parent *thread* that started this process.
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def die_with_parent(
    parent_pid: int, sig: int = signal.SIGTERM, poll_s: float = PARENT_POLL_S,
    use_prctl: bool = True,
) -> None:
    """Make this (child) process end with ``sig`` once ``parent_pid`` is gone.

    Sets the parent-death signal (unless ``use_prctl`` is false), then checks
    that the parent is still ``parent_pid`` (it may have died before this
    call), and starts a daemon thread that polls ``getppid()`` every ``poll_s``
    seconds and sends ``sig`` to this process when the parent changes.
    """
    if use_prctl:
        set_parent_death_signal(sig)

    def orphaned() -> None:
        log.warning("parent process %d is gone; ending with signal %d", parent_pid, sig)
        os.kill(os.getpid(), sig)
        time.sleep(1.0)  # a handled signal: give the handler a moment, then go
        os._exit(128 + int(sig))

    if os.getppid() != parent_pid:
        orphaned()

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        orphaned()

    threading.Thread(target=watch, name="handeye-parent-watch", daemon=True).start()


# ---------------------------------------------------------------- identities


def boot_id() -> str | None:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None


@dataclass(frozen=True)
class ProcessIdentity:
    """What tells one process from another that later got the same pid.

    Attributes
    ----------
    pid : process id.
    start_ticks : start time [clock ticks since boot] (``/proc/<pid>/stat`` field 22).
    boot_id : the kernel's boot id (start ticks restart at every boot).
    cmdline : the command line, arguments joined by NUL.
    """

    pid: int
    start_ticks: int
    boot_id: str | None
    cmdline: str


def _stat_fields(pid: int) -> list[str] | None:
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except (OSError, ValueError):
        return None
    # the command name (field 2) is in parentheses and may hold spaces or parentheses
    return raw[raw.rfind(")") + 2:].split()


def identity(pid: int) -> ProcessIdentity | None:
    """The identity of a living (not zombie) process, ``None`` if there is none."""
    fields = _stat_fields(pid)
    if not fields or fields[0] in ("Z", "X"):
        return None
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
    except OSError:
        return None
    return ProcessIdentity(int(pid), int(fields[19]), boot_id(), cmdline)


def is_alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    return identity(pid) is not None


def _exec_identity(pid: int, timeout_s: float = EXEC_WAIT_S) -> ProcessIdentity | None:
    """The child's identity once it runs its own program (not a copy of ours)."""
    own = identity(os.getpid())
    deadline = time.monotonic() + timeout_s
    while True:
        ident = identity(pid)
        # an empty command line: the new program is still being loaded (exec in progress)
        if ident is None or own is None or (ident.cmdline and ident.cmdline != own.cmdline):
            return ident
        if time.monotonic() > deadline:
            return ident
        time.sleep(0.005)


def end_process(ident: ProcessIdentity, grace_s: float = END_GRACE_S) -> bool:
    """SIGTERM, then SIGKILL after ``grace_s``, the process ``ident`` names, if it still is it.

    Returns ``True`` when that process was signalled. Uses a pidfd where the
    system has one, so the pid cannot be recycled between check and signal.
    """
    pidfd = None
    with contextlib.suppress(AttributeError, OSError):
        pidfd = os.pidfd_open(ident.pid)
    try:
        if identity(ident.pid) != ident:
            return False

        def send(sig: int) -> None:
            with contextlib.suppress(ProcessLookupError):
                if pidfd is not None:
                    signal.pidfd_send_signal(pidfd, sig)
                else:
                    os.kill(ident.pid, sig)

        send(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while identity(ident.pid) == ident:
            if time.monotonic() > deadline:
                send(signal.SIGKILL)
                break
            time.sleep(0.02)
        return True
    finally:
        if pidfd is not None:
            os.close(pidfd)


# ---------------------------------------------------------------- the registry


def registry_path(db_path: str | Path) -> Path | None:
    """Where the children of the service with this job database are recorded."""
    if str(db_path) == ":memory:":
        return None
    db = Path(db_path)
    return db.with_name(db.name + ".children.json")


class ChildRegistry:
    """The service's child processes, recorded in a JSON file (see the module docstring).

    Safe for several threads and processes (an ``flock`` on ``<path>.lock``
    around every change; the file is replaced atomically).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()

    @contextlib.contextmanager
    def _locked(self):
        with self._lock, open(self.path.with_name(self.path.name + ".lock"), "a") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    def records(self) -> list[dict]:
        """The recorded children: dicts of ``ProcessIdentity`` fields plus ``role``,
        ``owner`` (the owner's identity fields) and ``recorded_at`` [unix s]."""
        try:
            doc = json.loads(self.path.read_text())
        except FileNotFoundError:
            return []
        except (OSError, ValueError) as e:
            log.warning("%s: unreadable child registry (%s); ignoring it", self.path, e)
            return []
        children = doc.get("children") if isinstance(doc, dict) else None
        return [c for c in children or [] if isinstance(c, dict)]

    def _write(self, records: list[dict]) -> None:
        tmp = self.path.with_name(f"{self.path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"version": 1, "children": records}, indent=1))
        os.replace(tmp, self.path)

    def add(self, pid: int, role: str) -> ProcessIdentity | None:
        """Record child ``pid`` (started by this process) as ``role``; its identity."""
        ident = _exec_identity(pid)
        owner = identity(os.getpid())
        if ident is None or owner is None:
            return None
        record = {**asdict(ident), "role": role, "owner": asdict(owner),
                  "recorded_at": time.time()}
        with self._locked():
            records = [r for r in self.records() if r.get("pid") != pid]
            self._write([*records, record])
        return ident

    def remove(self, pid: int) -> None:
        """Forget child ``pid`` (it has ended)."""
        with self._locked():
            records = self.records()
            kept = [r for r in records if r.get("pid") != pid]
            if len(kept) != len(records):
                self._write(kept)

    def end_stale(self, grace_s: float = END_GRACE_S) -> list[dict]:
        """End the recorded children of services that are no longer running; those records.

        A record is kept (and its process left alone) while its owner lives; it
        is dropped, and its process ended, when the owner is gone and the
        process still has the recorded identity; it is dropped, and nothing is
        signalled, when no process has that identity any more.
        """
        ended = []
        with self._locked():
            kept = []
            for r in self.records():
                try:
                    child = _identity_of(r)
                    owner = _identity_of(r.get("owner") or {})
                except (KeyError, TypeError, ValueError):
                    log.warning("%s: dropping a malformed record %r", self.path, r)
                    continue
                if identity(owner.pid) == owner:
                    kept.append(r)
                    continue
                if end_process(child, grace_s):
                    log.warning("ended %s (pid %d), left running by the service pid %d",
                                r.get("role", "child"), child.pid, owner.pid)
                    ended.append(r)
            self._write(kept)
        return ended


def _identity_of(d: dict) -> ProcessIdentity:
    return ProcessIdentity(int(d["pid"]), int(d["start_ticks"]), d.get("boot_id"),
                           str(d["cmdline"]))


# ---------------------------------------------------------------- the service's registry

_registry: ChildRegistry | None = None


def use_registry(path: str | Path | None) -> ChildRegistry | None:
    """Record this process's children in ``path`` from now on (``None``: stop recording)."""
    global _registry
    _registry = None if path is None else ChildRegistry(path)
    return _registry


def registry_in_use() -> Path | None:
    """The file this process records its children in, or ``None``."""
    return None if _registry is None else _registry.path


def track(pid: int, role: str) -> None:
    """Record a child just started (no-op unless :func:`use_registry` was called)."""
    if _registry is not None:
        try:
            _registry.add(pid, role)
        except OSError as e:
            log.warning("cannot record child %s (pid %d): %s", role, pid, e)


def untrack(pid: int) -> None:
    """Forget a child that has ended."""
    if _registry is not None:
        try:
            _registry.remove(pid)
        except OSError as e:
            log.warning("cannot update the child registry for pid %d: %s", pid, e)


def start_service_registry(db_path: str | Path) -> list[dict]:
    """At service start: record children next to ``db_path`` and end the stale ones; those.

    Call before any child is started and before the job database is recovered,
    so that a new run finds UR's ports free.
    """
    path = registry_path(db_path)
    if path is None:
        return []
    return use_registry(path).end_stale()
