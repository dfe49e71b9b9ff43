"""The writes a run makes while its store is down: kept in order, made once it is back, each
job told first how many were kept (a stand-in store that fails on demand: below the real
parts)."""

from __future__ import annotations

import pytest

from service.api.store_backlog import StoreBacklog
from service.api.store_errors import StoreError


class FlakyStore:
    """Records writes; raises StoreError while ``down``."""

    def __init__(self) -> None:
        self.down = False
        self.rows: list[str] = []

    def write(self, row: str) -> str:
        if self.down:
            raise StoreError("the store database cannot be reached: connection refused")
        self.rows.append(row)
        return row


@pytest.fixture
def parts():
    store, outages = FlakyStore(), []

    def note(job_id, outage):  # what the job manager does: a note written to the store
        store.write(f"note {job_id}: {outage.kept[job_id]} kept")
        outages.append(outage)

    backlog = StoreBacklog(retry_s=3600, on_back=note, clock=lambda: 100.0)
    yield store, backlog, outages
    backlog.stop()


def test_writes_kept_while_the_store_is_down_are_made_in_order_once_it_is_back(parts):
    store, backlog, _ = parts
    assert backlog.write("j1", lambda: store.write("a"))
    store.down = True
    assert not backlog.write("j1", lambda: store.write("b"))
    store.down = False
    assert backlog.write("j1", lambda: store.write("c"))  # made now, after the kept b
    assert backlog.pending == 0 and store.rows == ["a", "note j1: 1 kept", "b", "c"]


def test_a_write_made_late_hands_its_result_to_what_follows_it(parts):
    store, backlog, _ = parts
    got = []
    store.down = True
    backlog.write("j1", lambda: store.write("end"), then=got.append)
    assert got == [] and backlog.pending == 1
    assert "cannot be reached" in backlog.error
    store.down = False
    assert backlog.flush() and got == ["end"]


def test_each_job_is_told_how_many_of_its_writes_were_kept_before_they_are_made(parts):
    store, backlog, outages = parts
    store.down = True
    for job, row in (("j1", "a"), ("j1", "b"), ("j2", "c")):
        backlog.write(job, lambda row=row: store.write(row))
    assert not backlog.flush() and outages == []
    store.down = False
    assert backlog.flush()
    assert store.rows == ["note j1: 2 kept", "note j2: 1 kept", "a", "b", "c"]
    assert "connection refused" in outages[0].error


def test_a_kept_write_the_store_refuses_for_good_is_dropped_and_the_rest_land(parts):
    store, backlog, _ = parts

    def refused():
        raise ValueError("a bug: this row can never be written")

    store.down = True
    backlog.write("j1", lambda: store.write("a"))
    backlog.write("j1", refused)
    backlog.write("j1", lambda: store.write("c"))
    store.down = False
    assert backlog.flush() and store.rows == ["note j1: 3 kept", "a", "c"]
