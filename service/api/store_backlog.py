"""A run's writes kept while the store cannot be reached, made in order when it is back.

A run does not stop because the job store is down: its robot and its local log
(MCAP) do not need the database. The job manager makes each of a run's writes
(events, progress, its end) through :meth:`StoreBacklog.write`: when the store
raises :class:`service.api.store_errors.StoreError`, the write is kept in
memory, and every later write queues behind it, so they land in the order they
were made. A thread of its own tries again every ``retry_s``. The first thing
written when the store is back is, for each job with writes kept, ``on_back``'s
note (how long the store was away, why, how many of its writes were kept), so
it comes before the kept writes it speaks of, and before the job's end; then
the kept writes, in order.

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
from dataclasses import dataclass, field
from typing import Any

from service.api.store_errors import StoreError

log = logging.getLogger("handeye.store")


@dataclass
class Outage:
    """The store was away from ``since`` to ``until`` (unix s); ``error`` said why, and
    ``kept`` counts the writes kept per job (``noted``: the jobs told so already)."""

    since: float
    until: float
    error: str
    kept: dict[str, int]
    noted: set[str] = field(default_factory=set)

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
    retry_s : how often the thread tries again [s].
    on_back : ``on_back(job_id, outage)`` writes job ``job_id``'s note to the store
        itself, before its kept writes are made (its StoreError: the store is still
        down, and the note is tried again with them).
    clock : unix time [s] (the outage's ends).
    """

    def __init__(self, retry_s: float = 2.0,
                 on_back: Callable[[str, Outage], None] | None = None,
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
        """The notes of the outage, then the kept writes in order, until one fails (kept,
        first) or none is left."""
        outage = self._outage
        if outage is not None and self.on_back is not None:
            for job_id in [j for j in outage.kept if j not in outage.noted]:
                outage.until = self.clock()
                try:
                    self.on_back(job_id, outage)
                except StoreError as e:
                    outage.error = str(e)
                    return
                except Exception:  # noqa: BLE001 - the writes matter more than a note on them
                    log.exception("store: cannot note the outage on job %s", job_id)
                outage.noted.add(job_id)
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
            if self.on_back is None:
                outage.until = self.clock()
            log.warning("store: back after %.1f s; %d kept write(s) made", outage.duration_s,
                        sum(outage.kept.values()))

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
