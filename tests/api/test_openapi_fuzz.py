"""Property-based run of the OpenAPI schema (schemathesis) against the app with a
fake runner: no generated request gives a 5xx, and every response has a status
code, media type and body that the schema documents."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

schemathesis = pytest.importorskip("schemathesis")
from schemathesis.checks import (  # noqa: E402
    content_type_conformance,
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
)

from service.api.app import create_app  # noqa: E402

from .server_fixtures import FakeClock, FakeRunner, fake_replay, sim_config  # noqa: E402

TOKEN = "fuzz-token"
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance,
          response_schema_conformance]

_TMP = Path(tempfile.mkdtemp(prefix="handeye-fuzz-"))
_config, _text = sim_config(_TMP, token=TOKEN)
app = create_app(_config, _text, runner=FakeRunner(), clock=FakeClock(), replay=fake_replay,
                 scheduler_tick_s=None, bind_host="testserver")
schema = schemathesis.openapi.from_asgi("/openapi.json", app)


@pytest.fixture(scope="module", autouse=True)
def _cleanup():
    yield
    jobs = app.state.jobs
    if jobs.active_job_id:
        jobs.wait(jobs.active_job_id, timeout_s=10)
    shutil.rmtree(_TMP, ignore_errors=True)


@schema.parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
def test_every_operation_answers_as_documented_and_never_5xx(case):
    case.call_and_validate(headers={"Authorization": f"Bearer {TOKEN}"}, checks=CHECKS)
