"""The service's uploads of finished runs' logs to the archive, in the background.

A job that ends with a log is marked ``pending`` in the store, with the object
key it will have (:meth:`Archiver.enqueue`, in the same write as the job's
end), so a restart keeps the backlog. A thread of its own uploads pending
logs (:meth:`Archiver.tick`): one attempt each; a failure leaves the job
pending with the reason in ``archive_error`` and its next attempt after a
backoff (``archive.retry_initial_s``, doubling up to ``archive.retry_max_s``).
The run's own state never depends on it: a job succeeds whatever the archive
does, and its events say that the upload waits, then where it went. Once an
upload is verified (read back, SHA-256 compared) and the run ended more than
``archive.keep_local_days`` ago, the local copy is removed, after checking
that the stored object still carries that SHA-256.

Object keys: ``<prefix>/<cell.id>/<job id>/<log file name>`` (no cell part
without a ``cell.id``; :func:`log_key`). ``handeye calibrate`` uploads its run's
log once at the run's end through the same key and upload (:func:`upload_run_log`),
with the run's id (the log's file stem) in place of the job id.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from service.api.store_errors import StoreError
from service.log.archive import Archive, ArchiveError, sha256_file

log = logging.getLogger("handeye.archive")

PENDING = "pending"
UPLOADED = "uploaded"
FAILED = "failed"
DAY_S = 86400.0


def log_key(config: Any, archive: Archive, run_id: str, mcap_path: str | Path) -> str:
    """The object key of run ``run_id``'s log ``mcap_path`` (a job's id in the service,
    the log's file stem for ``handeye calibrate``)."""
    return archive.location.key(config.cell.id or "", run_id, Path(mcap_path).name)


def uploaded_message(url: str, digest: str) -> str:
    return f"the run log is archived as {url} (SHA-256 {digest})"


def upload_run_log(config: Any, archive: Archive, mcap_path: str | Path) -> dict:
    """Upload a run's log once, outside the service (``handeye calibrate``): what happened,
    as :func:`archive_record` says it for a job (``state`` ``uploaded``, or ``failed`` with
    the ``error``; ``message`` one line to show). Never raises for the archive: a run never
    fails because of it."""
    key = log_key(config, archive, Path(mcap_path).stem, mcap_path)
    url = archive.location.url(key)
    record = {"state": FAILED, "key": key, "url": url, "sha256": None, "attempts": 1,
              "error": None, "uploaded_at": None, "local_removed": False}
    try:
        digest = archive.upload(mcap_path, key)
    except ArchiveError as e:
        return {**record, "error": str(e),
                "message": f"the run log was not uploaded to {url}: {e}; it stays at "
                           f"{mcap_path} (nothing retries it; copy it to that key once the "
                           "store is back)"}
    return {**record, "state": UPLOADED, "sha256": digest, "attempts": 0,
            "uploaded_at": time.time(),
            "message": uploaded_message(url, digest)}


class Archiver:
    """Uploads the logs of ``store``'s finished jobs to ``archive``.

    Parameters
    ----------
    config : the cell config (``archive.*``, ``cell.id``).
    store : the job store (:class:`service.api.store.Store` or ``PgStore``).
    archive : where logs go.
    emit : ``emit(job_id, kind, message, data)``: adds a job event.
    clock : unix time [s] (job times, backoff, ``keep_local_days``).
    """

    def __init__(self, config: Any, store: Any, archive: Archive,
                 emit: Callable[[str, str, str, dict], None],
                 clock: Callable[[], float] = time.time) -> None:
        self.config = config
        self.settings = config.archive
        self.store = store
        self.archive = archive
        self.emit = emit
        self.clock = clock
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tick_lock = threading.Lock()

    # the store's side -----------------------------------------------------------

    def key_for(self, job_id: str, mcap_path: str) -> str:
        """The object key of job ``job_id``'s log ``mcap_path``."""
        return log_key(self.config, self.archive, job_id, mcap_path)

    def enqueue_fields(self, job_id: str, mcap_path: str | None) -> dict:
        """The job columns that mark its log ``pending`` (empty without a log file)."""
        if not mcap_path or not Path(mcap_path).is_file():
            return {}
        return {"archive_state": PENDING, "archive_key": self.key_for(job_id, mcap_path),
                "archive_attempts": 0, "archive_next_at": self.clock(),
                "archive_error": None}

    def announce(self, job_id: str, key: str) -> None:
        """Say on the job that its log waits for its upload as ``key``."""
        url = self.archive.location.url(key)
        self.emit(job_id, "archive", f"the run log waits for its upload to {url}",
                  {"archive_state": PENDING, "archive_key": key})

    def wake(self) -> None:
        """Let the thread look at the pending uploads now."""
        self._wake.set()

    # the thread -----------------------------------------------------------------

    def start(self, poll_s: float | None = None) -> None:
        """Run :meth:`tick` in a daemon thread until :meth:`stop`, every ``poll_s``
        (default: ``archive.retry_initial_s``, at most 30 s) or when woken."""
        if self._thread is not None:
            return
        period = poll_s or min(self.settings.retry_initial_s, 30.0)
        self._stop.clear()

        def loop() -> None:
            down: str | None = None  # said once per outage of the job store
            while not self._stop.is_set():
                try:
                    self.tick()
                    down = None
                except StoreError as e:  # the job store is down: the uploads wait for it
                    if str(e) != down:
                        log.warning("archive: the job store cannot be used (%s); uploads "
                                    "wait", e)
                    down = str(e)
                except Exception:  # noqa: BLE001 - never let the thread die on a bug
                    log.error("archive: tick failed:\n%s", traceback.format_exc())
                self._wake.wait(period)
                self._wake.clear()

        self._thread = threading.Thread(target=loop, name="handeye-archive", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def tick(self) -> int:
        """Attempt every pending upload that is due, then remove the local copies whose
        time has come; how many uploads were verified now."""
        with self._tick_lock:
            done = 0
            now = self.clock()
            for job in self.store.archive_jobs(PENDING):
                if self._stop.is_set():
                    break
                if (job.get("archive_next_at") or 0.0) <= now:
                    done += self._upload(job)
            if self.settings.keep_local_days is not None:
                self._prune()
            return done

    def _upload(self, job: dict) -> int:
        job_id, key, path = job["id"], job["archive_key"], job.get("mcap_path")
        url = self.archive.location.url(key)
        if not path or not Path(path).is_file():
            self.store.update_job(job_id, archive_state="missing",
                                  archive_error=f"the local log {path} is gone; not uploaded")
            self.emit(job_id, "error", f"the run log {path} is gone before its upload to {url}",
                      {"archive_state": "missing"})
            return 0
        try:
            digest = self.archive.upload(path, key)
        except ArchiveError as e:
            attempts = int(job.get("archive_attempts") or 0) + 1
            wait_s = min(self.settings.retry_max_s,
                         self.settings.retry_initial_s * 2.0 ** (attempts - 1))
            self.store.update_job(job_id, archive_attempts=attempts, archive_error=str(e),
                                  archive_next_at=self.clock() + wait_s)
            if attempts == 1:
                self.emit(job_id, "archive", f"the run log's upload waits: {e}; retrying "
                          "with backoff", {"archive_state": PENDING, "archive_key": key})
            log.warning("archive: job %s: attempt %d failed (%s); next in %.0f s", job_id,
                        attempts, e, wait_s)
            return 0
        self.store.update_job(job_id, archive_state=UPLOADED, archive_sha256=digest,
                              archive_uploaded_at=self.clock(), archive_error=None,
                              archive_next_at=None)
        self.emit(job_id, "archive", uploaded_message(url, digest),
                  {"archive_state": UPLOADED, "archive_key": key, "archive_sha256": digest})
        log.info("archive: job %s: log stored as %s", job_id, url)
        return 1

    def _prune(self) -> None:
        before = self.clock() - self.settings.keep_local_days * DAY_S
        for job in self.store.archive_jobs(UPLOADED, limit=100, local=True):
            if (job.get("finished_at") or self.clock()) > before:
                break  # oldest first: the rest are younger still
            path = job.get("mcap_path")
            if not path or not Path(path).is_file():  # removed by hand: nothing to remove
                self.store.update_job(job["id"], local_removed_at=self.clock())
                continue
            try:
                stored = self.archive.stored_sha256(job["archive_key"])
            except ArchiveError as e:
                log.warning("archive: job %s: local log kept, the store is not usable: %s",
                            job["id"], e)
                return
            if stored != job["archive_sha256"] or sha256_file(path) != stored:
                log.warning("archive: job %s: local log kept: the stored object's SHA-256 "
                            "%s is not the log's %s", job["id"], stored, job["archive_sha256"])
                continue
            Path(path).unlink()
            self.store.update_job(job["id"], local_removed_at=self.clock())
            self.emit(job["id"], "archive", f"the local run log {path} was removed (kept in "
                      f"the archive; archive.keep_local_days {self.settings.keep_local_days:g})",
                      {"archive_state": UPLOADED, "local_removed": True})


def archive_record(job: dict, archive: Archive | None) -> dict | None:
    """What a job says about its log in the archive (``None``: not archived)."""
    state = job.get("archive_state")
    if state is None:
        return None
    key = job.get("archive_key")
    return {
        "state": state, "key": key,
        "url": archive.location.url(key) if archive is not None and key else None,
        "sha256": job.get("archive_sha256"), "attempts": job.get("archive_attempts") or 0,
        "error": job.get("archive_error"), "uploaded_at": job.get("archive_uploaded_at"),
        "local_removed": bool(job.get("local_removed_at")),
    }
