"""The MCAP run log keeps every frame bit-exact, opens in standard readers and survives a crash."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import foxglove
import numpy as np
import pytest
from mcap.reader import make_reader

from service.log.logreader import LogError, read_run
from service.log.recording import RunRecorder
from solver.problem import Detection, Intrinsics
from solver.transforms import make_transform, rotvec_to_matrix, transform_to_pose

ROOT = Path(__file__).resolve().parents[2]
CONFIG = "setup: eye_to_hand\ncamera:\n  driver: sim  # comment kept\n"
INTR = Intrinsics(
    K=[[700.0, 0.0, 321.5], [0.0, 701.0, 255.25], [0.0, 0.0, 1.0]],
    dist=[-0.1, 0.08, 0.0005, -0.0003, 0.01],
    width=64,
    height=48,
)


def _image(i: int) -> np.ndarray:
    rng = np.random.default_rng(i)
    shape = (48, 64, 3) if i % 2 else (48, 64)
    return rng.integers(0, 256, shape, dtype=np.uint8)


def _pose(i: int) -> np.ndarray:
    return make_transform(rotvec_to_matrix([0.1 * i, -0.2, 0.3]), [0.4, -0.1 * i, 0.5 + 1e-9 * i])


def _detection(i: int) -> Detection | None:
    if i % 3 == 2:
        return None
    rng = np.random.default_rng(100 + i)
    return Detection(rng.random((5, 2)) * 60, rng.random((5, 3)) * 0.1, [3, 1, 4, 15, 9])


def _log_frames(rec: RunRecorder, n: int, t0: int = 1_700_000_000_000_000_000) -> None:
    for i in range(n):
        rec.log_frame(
            i, _image(i), t0 + i * 1_000_000, INTR,
            T_base_flange=_pose(i),
            joints=np.linspace(-1.0, 1.0, 6) + i,
            detection=_detection(i),
            reason="target not found" if _detection(i) is None else None,
        )


@pytest.fixture
def run_file(tmp_path) -> Path:
    path = tmp_path / "runs" / "run1.mcap"
    rec = RunRecorder(
        path, config_text=CONFIG, software_version="0.1.0",
        metadata={"run_id": "run1", "setup": "eye_to_hand"},
    )
    rec.log_event("run_started", "calibration run started", data={"n_poses": 4})
    _log_frames(rec, 4)
    rec.log_transforms({("base", "camera"): _pose(7), ("flange", "target"): _pose(8)})
    rec.log_event("solved", "solved with 4 samples", level="warning")
    rec.log_result({"setup": "eye_to_hand", "T_base_camera": _pose(7), "rms_px": np.float64(0.12)})
    rec.close()
    return path


def test_read_run_returns_every_frame_bit_exact(run_file):
    log = read_run(run_file)
    assert [s.index for s in log.samples] == [0, 1, 2, 3]
    for s in log.samples:
        expected = _image(s.index)
        assert s.image.dtype == np.uint8 and s.image.shape == expected.shape
        assert np.array_equal(s.image, expected)


def test_read_run_returns_poses_joints_and_times_exactly(run_file):
    log = read_run(run_file)
    for s in log.samples:
        assert np.array_equal(s.T_base_flange, _pose(s.index))
        assert np.array_equal(s.joints, np.linspace(-1.0, 1.0, 6) + s.index)
        assert s.t_ns == 1_700_000_000_000_000_000 + s.index * 1_000_000


def test_read_run_returns_detections_and_reasons(run_file):
    log = read_run(run_file)
    for s in log.samples:
        det = _detection(s.index)
        if det is None:
            assert s.corners_px is None and s.ids is None and s.detection() is None
            assert s.reason == "target not found"
        else:
            assert np.array_equal(s.corners_px, det.corners_px)
            assert np.array_equal(s.ids, det.ids)
            assert np.array_equal(s.detection().points_target_m, det.points_target_m)
            assert s.reason is None


def test_read_run_returns_config_metadata_intrinsics_events_and_result(run_file):
    log = read_run(run_file)
    assert log.config_text == CONFIG
    assert log.metadata == {"run_id": "run1", "setup": "eye_to_hand", "software_version": "0.1.0"}
    assert np.array_equal(log.intrinsics.K, INTR.K)
    assert np.array_equal(log.intrinsics.dist, INTR.dist)
    assert (log.intrinsics.width, log.intrinsics.height, log.intrinsics.model) == (
        64, 48, "plumb_bob",
    )
    assert [(e["kind"], e["level"]) for e in log.events] == [
        ("run_started", "info"), ("solved", "warning"),
    ]
    assert log.events[0]["data"] == {"n_poses": 4}
    assert log.result["rms_px"] == 0.12
    assert np.array_equal(np.asarray(log.result["T_base_camera"]), _pose(7))
    assert log.truncated is False


def test_read_run_returns_the_logged_transforms(run_file):
    log = read_run(run_file)
    by_pair = {(t["parent"], t["child"]): t["T"] for t in log.transforms}
    np.testing.assert_allclose(by_pair[("base", "camera")], _pose(7), atol=1e-12)
    np.testing.assert_allclose(by_pair[("flange", "target")], _pose(8), atol=1e-12)
    flange_tfs = [t for t in log.transforms if t["child"] == "flange"]
    assert len(flange_tfs) == 4
    np.testing.assert_allclose(flange_tfs[3]["T"], _pose(3), atol=1e-12)


def test_run_log_opens_with_the_mcap_reader_with_foxglove_schemas(run_file):
    with run_file.open("rb") as f:
        summary = make_reader(f).get_summary()
    schema_of = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert schema_of == {
        "/camera/image": "foxglove.CompressedImage",
        "/camera/calibration": "foxglove.CameraCalibration",
        "/camera/annotations": "foxglove.ImageAnnotations",
        "/robot/joint_states": "foxglove.JointStates",
        "/tf": "foxglove.FrameTransforms",
        "/events": "foxglove.Log",
        "/handeye/events": "handeye.Event",
        "/handeye/samples": "handeye.Sample",
        "/handeye/result": "handeye.Result",
    }
    encoding = {c.topic: c.message_encoding for c in summary.channels.values()}
    assert encoding["/camera/image"] == "protobuf" and encoding["/handeye/samples"] == "json"


def test_run_log_holds_the_config_as_attachment_and_run_metadata(run_file):
    with run_file.open("rb") as f:
        reader = make_reader(f)
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert attachments["config.yaml"].decode() == CONFIG
    assert metadata["handeye.run"]["config_yaml"] == CONFIG
    assert metadata["handeye.run"]["software_version"] == "0.1.0"


def test_sample_json_carries_the_ur_pose_of_the_reported_flange(run_file):
    with run_file.open("rb") as f:
        docs = [
            json.loads(m.data)
            for _, ch, m in make_reader(f).iter_messages(topics=["/handeye/samples"])
        ]
    assert [d["index"] for d in docs] == [0, 1, 2, 3]
    np.testing.assert_allclose(docs[1]["tcp_pose"], transform_to_pose(_pose(1)), atol=1e-15)


def test_non_finite_result_values_are_logged_as_null(tmp_path):
    path = tmp_path / "nan.mcap"
    with RunRecorder(path, config_text=CONFIG, software_version="0", metadata={}) as rec:
        rec.log_result({"uncertainty": {"rotation_deg_1sigma": float("nan")}})
    assert read_run(path).result == {"uncertainty": {"rotation_deg_1sigma": None}}


def test_fisheye_intrinsics_round_trip_through_kannala_brandt(tmp_path):
    path = tmp_path / "fisheye.mcap"
    fisheye = Intrinsics(K=INTR.K, dist=[0.01, -0.002, 0.0003, -0.00004], width=64, height=48,
                         model="fisheye")
    with RunRecorder(path, config_text=CONFIG, software_version="0", metadata={}) as rec:
        rec.log_frame(0, _image(0), 1, fisheye, T_base_flange=np.eye(4), joints=None,
                      detection=None, reason=None)
    log = read_run(path)
    assert log.intrinsics.model == "fisheye"
    assert np.array_equal(log.intrinsics.dist, fisheye.dist)
    assert log.samples[0].joints is None


def test_two_recorders_at_once_keep_their_frames_apart(tmp_path):
    a = RunRecorder(tmp_path / "a.mcap", config_text="a", software_version="0", metadata={})
    b = RunRecorder(tmp_path / "b.mcap", config_text="b", software_version="0", metadata={})
    _log_frames(a, 2)
    _log_frames(b, 3, t0=5)
    a.close()
    b.close()
    assert len(read_run(tmp_path / "a.mcap").samples) == 2
    assert [s.t_ns for s in read_run(tmp_path / "b.mcap").samples] == [5, 1_000_005, 2_000_005]


def test_close_is_idempotent_and_logging_after_close_raises(tmp_path):
    rec = RunRecorder(tmp_path / "c.mcap", config_text=CONFIG, software_version="0", metadata={})
    rec.close()
    rec.close()
    with pytest.raises(RuntimeError, match="closed"):
        rec.log_event("late", "too late")


def test_recorder_refuses_to_overwrite_an_existing_run_log(run_file):
    with pytest.raises(FileExistsError, match="already exists"):
        RunRecorder(run_file, config_text=CONFIG, software_version="0", metadata={})


_WRITER = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, {root!r})
    sys.path.insert(0, {tests!r})
    from service.log.recording import RunRecorder
    from test_recording import CONFIG, _log_frames
    rec = RunRecorder({path!r}, config_text=CONFIG, software_version="0.1.0",
                      metadata={{"run_id": "killed"}})
    rec.log_event("run_started", "started")
    _log_frames(rec, {k})
    print("written", flush=True)
    time.sleep(60)
    """
)


def test_writer_killed_mid_run_leaves_every_finished_frame_readable(tmp_path):
    path = tmp_path / "killed.mcap"
    k = 3
    script = _WRITER.format(root=str(ROOT), tests=str(Path(__file__).parent), path=str(path), k=k)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "written"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    log = read_run(path)
    assert log.truncated is True
    assert [s.index for s in log.samples] == list(range(k))
    assert all(np.array_equal(s.image, _image(s.index)) for s in log.samples)
    assert log.config_text == CONFIG and log.metadata["run_id"] == "killed"
    assert [e["kind"] for e in log.events] == ["run_started"]


def test_a_log_cut_at_any_byte_gives_a_prefix_of_its_frames(run_file, tmp_path):
    data = run_file.read_bytes()
    after_config = data.index(CONFIG.encode(), data.index(b"config.yaml")) + len(CONFIG) + 4
    cut_file = tmp_path / "cut.mcap"
    seen = set()
    for cut in np.linspace(after_config, len(data) - 1, 25).astype(int):
        cut_file.write_bytes(data[:cut])
        log = read_run(cut_file)
        indices = [s.index for s in log.samples]
        assert log.truncated is True
        assert indices == list(range(len(indices)))
        assert log.config_text == CONFIG
        assert all(np.array_equal(s.image, _image(s.index)) for s in log.samples)
        seen.add(len(indices))
    assert len(seen) > 2


def test_read_run_names_a_file_that_is_not_mcap(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_text("hello")
    with pytest.raises(LogError, match=r"x\.mcap: not an MCAP file"):
        read_run(path)


def test_read_run_names_an_mcap_file_without_handeye_samples(tmp_path):
    path = tmp_path / "other.mcap"
    ctx = foxglove.Context()
    with foxglove.open_mcap(path, context=ctx):
        foxglove.Channel("/other", context=ctx).log({"a": 1})
    with pytest.raises(LogError, match=r"other\.mcap: no /handeye/samples channel"):
        read_run(path)


def test_read_run_names_a_missing_file(tmp_path):
    with pytest.raises(LogError, match="no such run log"):
        read_run(tmp_path / "missing.mcap")
