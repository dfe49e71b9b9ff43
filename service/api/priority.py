"""The run comes first: the threads that serve HTTP run at a lower CPU priority.

A run drives the arm and has to keep its pace (frames, detection, the cancel
watch); readers of the API (dashboards, a line's MES polling results, event
streams) can wait a few milliseconds more. On a small cell PC, dozens of readers
would otherwise take CPU time the run needs. Linux schedules threads, and a
thread may lower its own priority (raise its nice value) without privileges, so
the HTTP event loop lowers its own by ``api.http_nice`` when the service starts;
the threads it creates (the request worker pool) inherit that.

A thread inherits its creator's nice value, and an unprivileged thread cannot
raise its priority back, so a run must not be started from an HTTP thread
directly: :class:`ThreadLauncher` starts threads from a thread of its own,
created at the service's own priority. The run's threads and the processes they
spawn (the simulated controller, ur_rtde's worker) keep that priority.

Signals are handled on the event loop thread: under a saturated CPU a niced
thread still gets its share (nice 10 gets about a tenth of a nice-0 thread's),
so SIGTERM still stops the arm promptly, and the run's own cancel watcher and
the controller's watchdog do not depend on it.
"""

from __future__ import annotations

import logging
import os
import queue
import threading

log = logging.getLogger("handeye.api")


def thread_nice(native_id: int | None = None) -> int:
    """The nice value of a thread of this process (the calling thread by default)."""
    return os.getpriority(os.PRIO_PROCESS, native_id or threading.get_native_id())


def lower_this_thread(steps: int) -> int:
    """Raise the calling thread's nice value by ``steps`` (0..19, capped at 19); its new
    nice value. Threads it creates afterwards inherit the lower priority."""
    now = thread_nice()
    if steps <= 0:
        return now
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), min(19, now + steps))
    except OSError as e:  # a sandbox forbidding it: serve at the run's priority
        log.warning("cannot lower the HTTP threads' priority: %s", e)
    return thread_nice()


class ThreadLauncher:
    """Starts threads from its own thread, so they keep the priority it was created at.

    Create it at the service's own priority (before the HTTP threads are niced);
    :meth:`start` then starts a thread as ``thread.start()`` would, from any thread,
    and raises what ``start`` raised.
    """

    def __init__(self) -> None:
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._serve, name="handeye-launcher", daemon=True)
        self._thread.start()

    def start(self, thread: threading.Thread) -> None:
        if threading.current_thread() is self._thread:
            thread.start()
            return
        done = threading.Event()
        outcome: list[BaseException] = []
        self._requests.put((thread, done, outcome))
        done.wait()
        if outcome:
            raise outcome[0]

    def _serve(self) -> None:
        while True:
            thread, done, outcome = self._requests.get()
            try:
                thread.start()
            except BaseException as e:  # noqa: BLE001 - handed back to the caller
                outcome.append(e)
            finally:
                done.set()
