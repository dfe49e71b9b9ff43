"""The access log keeps what changes state and what failed, not every successful read."""

from __future__ import annotations

import logging

import pytest

from service.api.app import quiet_reads


def _access(method: str, status: int) -> logging.LogRecord:
    return logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1,
                             '%s - "%s %s HTTP/%s" %d',
                             ("127.0.0.1:5000", method, "/calibrations", "1.1", status), None)


@pytest.mark.parametrize("method", ["GET", "HEAD"])
def test_a_successful_read_is_left_out(method):
    assert not quiet_reads(_access(method, 200))


@pytest.mark.parametrize("method", ["POST", "PUT", "DELETE"])
def test_a_request_that_changes_state_is_logged(method):
    assert quiet_reads(_access(method, 202))


def test_a_failed_read_is_logged():
    assert quiet_reads(_access("GET", 404))


def test_other_records_pass():
    assert quiet_reads(logging.LogRecord("uvicorn.error", logging.INFO, __file__, 1,
                                         "Started server process", None, None))
