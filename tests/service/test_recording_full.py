"""A run log on a full disk: the write that fails says so, nothing more is written, and the
frames written before stay readable. A real filesystem: a small tmpfs (as root) or, failing
that, a file size limit on this process while it writes."""

from __future__ import annotations

import numpy as np
import pytest

from service.log.logreader import read_run
from service.log.recording import RecordingError, RunRecorder
from solver.problem import Intrinsics
from tests.api.lifecycle_fixtures import SizeLimitedArea

INTR = Intrinsics(np.array([[900.0, 0, 320], [0, 900.0, 240], [0, 0, 1]]), np.zeros(5), 640, 480)
AREA_BYTES = 1 << 20


@pytest.fixture
def area(tmp_path):
    a = SizeLimitedArea(tmp_path / "runs", AREA_BYTES)
    yield a
    a.close()


def fill(area) -> tuple[RunRecorder, int, RecordingError]:
    """Write noisy frames (incompressible PNG, ~300 kB) until a write fails."""
    rng = np.random.default_rng(0)
    with area.limit_children():
        rec = RunRecorder(area.path / "run.mcap", config_text="setup: eye_to_hand\n",
                          software_version="test")
        for k in range(20):
            try:
                rec.log_frame(k, rng.integers(0, 255, (480, 640), dtype=np.uint8), 10**9 + k,
                              INTR, T_base_flange=np.eye(4), joints=np.zeros(6),
                              detection=None, reason="noise")
            except RecordingError as e:
                return rec, k, e
    raise AssertionError("20 frames fit in the size-limited area")


def test_a_failed_write_raises_a_recording_error_naming_the_log(area):
    rec, _, error = fill(area)
    assert "cannot write the run log" in str(error) and "run.mcap" in str(error)
    if area.kind == "tmpfs":
        assert "is full" in str(error)
    rec.close()


def test_after_a_failed_write_every_write_is_refused_with_the_same_error(area):
    rec, _, error = fill(area)
    with pytest.raises(RecordingError) as again:
        rec.log_event("error", "the run failed")
    assert str(again.value) == str(error)
    rec.close()  # does not raise


def test_the_frames_written_before_the_failure_stay_readable(area):
    rec, failed_at, _ = fill(area)
    rec.close()
    log = read_run(area.path / "run.mcap")
    assert log.truncated and 1 <= len(log.samples) <= failed_at
    assert [s.index for s in log.samples] == list(range(len(log.samples)))
