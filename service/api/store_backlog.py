"""A run's writes kept while the store cannot be reached, made in order when it is back.

A run does not stop because the job store is down: its robot and its local log
(MCAP) do not need the database. The job manager makes each of a run's writes
(events, progress, its end) through :meth:`StoreBacklog.write`: when the store
raises :class:`service.api.store_errors.StoreError`, the write is kept in
memory, and every later write queues behind it, so they land in the order they
were made. A thread of its own tries the first kept write every ``retry_s``
until the store takes it, then the rest. Once the backlog is empty, ``on_back``
is told which jobs had writes kept, for how long the store was away and why,
so each job can say so in its own events.

Kept writes live in this process only: a service stopped while the store is
down loses them (its jobs are closed ``interrupted`` at the next start, as after
any stop during a run, and the run's log keeps every event).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from service.api.store_errors import StoreError

log = logging.getLogger("handeye.store")


@dataclass
class Outage:
    """The store was away from ``since`` to ``until`` (unix s); ``error`` said why, and
    ``kept`` counts the writes kept per job."""

    since: float
    until: float
    error: str
    kept: dict[str, int]

    @property
    def duration_s(self) -> float:
        return self.until - self.since


@dataclass
class _Kept:
    job_id: str
    call: Callable[[], Any]
    then: Callable[[Any], None] | None


class StoreBacklog:
    """Writes made now, or kept and made in order once the store takes them again.

    Parameters
    ----------
    retry_s : how often the thread tries the first kept write [s].
    on_back : ``on_back(outage)`` once every kept write has landed.
    clock : unix time [s] (the outage's ends).
    """

    def __init__(self, retry_s: float = 2.0, on_back: Callable[[Outage], None] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.retry_s = retry_s
        self.on_back = on_back
        self.clock = clock
        self._lock = threading.RLock()
        self._kept: deque[_Kept] = deque()
        self._outage: Outage | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def pending(self) -> int:
        """How many writes wait for the store."""
        return len(self._kept)

    @property
    def error(self) -> str | None:
        """Why the store refused the first kept write (``None`` while nothing waits)."""
        outage = self._outage
        return None if outage is None else outage.error

    def write(self, job_id: str, call: Callable[[], Any],
              then: Callable[[Any], None] | None = None) -> bool:
        """Make ``call()`` (a write for job ``job_id``) after every write kept before it,
        or keep it when the store cannot take it; ``then(result)`` once it is made.
        Whether it was made now."""
        with self._lock:
            if self._kept:
                self._drain()
            if not self._kept:
                try:
                    result = call()
                except StoreError as e:
                    self._keep(_Kept(job_id, call, then), e)
                    return False
                if then is not None:
                    then(result)
                return True
            self._keep(_Kept(job_id, call, then), None)
            return False

    def _keep(self, kept: _Kept, error: StoreError | None) -> None:
        self._kept.append(kept)
        if self._outage is None:
            self._outage = Outage(self.clock(), self.clock(), str(error), {})
            log.warning("store: cannot write (%s); keeping the run's writes in memory until "
                        "the store is back", error)
            self._start()
        self._outage.kept[kept.job_id] = self._outage.kept.get(kept.job_id, 0) + 1

    def _drain(self) -> None:
        """Make the kept writes in order until one fails (kept, first) or none is left."""
        while self._kept:
            first = self._kept[0]
            try:
                result = first.call()
            except StoreError as e:
                self._outage.error = str(e)
                return
            except Exception:  # noqa: BLE001 - a write the store refuses for good (a bug)
                self._kept.popleft()  # would block every write behind it forever
                log.exception("store: a kept write of job %s was refused; dropped",
                              first.job_id)
                continue
            self._kept.popleft()
            if first.then is not None:
                try:
                    first.then(result)
                except Exception:  # noqa: BLE001 - one caller's follow-up never blocks the rest
                    log.exception("store: a follow-up of a late write failed")
        outage, self._outage = self._outage, None
        if outage is not None:
            outage.until = self.clock()
            log.warning("store: back after %.1f s; %d kept write(s) made", outage.duration_s,
                        sum(outage.kept.values()))
            if self.on_back is not None:
                try:
                    self.on_back(outage)
                except Exception:  # noqa: BLE001 - the writes landed; a note about it may not
                    log.exception("store: cannot note the outage on its jobs")

    def flush(self) -> bool:
        """Try the kept writes now; whether none is left."""
        with self._lock:
            self._drain()
            return not self._kept

    def _start(self) -> None:
        """Under the lock: the retry thread, unless it runs (it ends, under the lock too,
        once nothing is kept, so a write kept later always has a thread)."""
        if self._thread is not None:
            return

        def loop() -> None:
            while not self._stop.wait(self.retry_s):
                with self._lock:
                    if self.flush():
                        self._thread = None
                        return

        self._thread = threading.Thread(target=loop, name="handeye-store-backlog", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the retry thread (kept writes stay kept; a last :meth:`flush` may land them)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
