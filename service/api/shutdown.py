"""Stopping the service: the arm first, then the event streams, then the connections.

uvicorn's own order on SIGTERM / SIGINT is: stop accepting, wait up to
``timeout_graceful_shutdown`` for open connections (an event stream stays
open as long as its job runs), cancel what is left, and only then run the
app's shutdown, which cancelled the job: the arm kept driving for seconds.
:class:`StopFirstServer` halts the jobs inside the signal handler, before any
of that: every job's cancel is set at once (the run stops the arm within a
control cycle), new runs are refused, the scheduler fires nothing more, and
every open event stream sends its ``end`` as soon as its job has ended
(``service.api.app``'s stream watches :attr:`JobManager.stopping`). Then
uvicorn drains as usual.
"""

from __future__ import annotations

import signal
from types import FrameType

import uvicorn
from fastapi import FastAPI


def halt_service(app: FastAPI, reason: str) -> None:
    """Cancel every job (the arm stops), refuse new runs, stop the scheduler.

    Takes no lock and does no I/O, so it is safe inside a signal handler.
    """
    app.state.scheduler.halt()
    app.state.jobs.halt(reason)


def stop_reason(sig: int) -> str:
    try:
        name = signal.Signals(sig).name
    except ValueError:
        name = f"signal {sig}"
    return f"the service was stopped ({name})"


class StopFirstServer(uvicorn.Server):
    """A uvicorn server whose SIGTERM / SIGINT halts ``app``'s jobs before it drains."""

    def __init__(self, config: uvicorn.Config, app: FastAPI):
        super().__init__(config)
        self.handeye_app = app
        self._halted = False

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        if not self._halted:
            self._halted = True
            halt_service(self.handeye_app, stop_reason(sig))
        super().handle_exit(sig, frame)
