"""Finished simulated runs made once per test session and read by many tests.

A run of the simulated cell costs half a minute or more; tests that only read a finished
run share one. Under pytest-xdist the first worker to need a run makes it in the
session's temporary folder (common to the workers) while another that needs it waits on
a lock, then reads the same files; without xdist it is made in this process.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (created), held while the block runs."""
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def once_per_session(tmp_path_factory: pytest.TempPathFactory, worker_id: str, name: str,
                     make: Callable[[Path], dict]) -> dict:
    """``make(folder)``'s answer (a JSON document), made once in this test session.

    ``make`` writes what it makes under ``folder`` (new, empty) and names it in its
    answer; readers must not change those files.
    """
    if worker_id == "master":  # not under xdist
        return make(tmp_path_factory.mktemp(name))
    shared = tmp_path_factory.getbasetemp().parent  # this session's, common to its workers
    answer = shared / f"{name}.json"
    with _locked(shared / f"{name}.lock"):
        if not answer.exists():
            folder = shared / name
            folder.mkdir()
            answer.write_text(json.dumps(make(folder)))
    return json.loads(answer.read_text())
