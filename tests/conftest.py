"""Fixtures shared across test folders (one instance per session), and how the suite
is split between parallel workers.

Under pytest-xdist (``python3 dev.py test`` runs ``-n 2 --dist loadgroup``) each test
file goes to one worker as a whole, so a file's module-scoped fixtures (a simulated
controller, a live server) are built once. The finished runs that many tests read
(:func:`demo_sim_run`, :func:`confirmed_sim_run`) are made once per session by
whichever worker needs one first (the other waits for it, tests/session_runs.py), so
the files that read them run on both workers.
Tests marked ``serial`` are left out of the parallel pass; ``dev.py test`` runs them
after it, alone, because what they check depends on the machine not being loaded.
"""

from __future__ import annotations

import pytest

from tests.e2e.demo_run import demo_sim_run  # noqa: F401
from tests.pg_fixtures import pg_server, pg_server_of_own, pg_url  # noqa: F401
from tests.s3_fixtures import s3_env, s3_server, s3_server_factory  # noqa: F401
from tests.service.report_fixtures import confirmed_sim_run  # noqa: F401


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if not item.get_closest_marker("xdist_group"):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
