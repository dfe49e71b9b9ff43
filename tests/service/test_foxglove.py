"""Run logs that Foxglove can show: schema rules, annotations, the layout, the live view."""

from __future__ import annotations

import asyncio
import base64
import json
import struct
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import websockets
from mcap.reader import make_reader

from service.log.foxglove_rules import schema_problems, unsafe_integers
from service.log.logreader import _descriptor_fields, decode_protobuf, read_run
from service.log.recording import (
    EVENT_SCHEMA,
    RESULT_SCHEMA,
    SAMPLE_SCHEMA,
    FrameReprojection,
    RunRecorder,
)
from solver.problem import Detection, Intrinsics
from solver.transforms import make_transform, rotvec_to_matrix

ROOT = Path(__file__).resolve().parents[2]
INTR = Intrinsics(K=[[500.0, 0, 32.0], [0, 500.0, 24.0], [0, 0, 1]], dist=[0.0] * 5,
                  width=64, height=48)
T0_NS = 1_765_000_000_123_456_789  # above 2^53: exact only as sec + nsec


def _pose(i: int) -> np.ndarray:
    return make_transform(rotvec_to_matrix([0.1 * i, 0.2, -0.1]), [0.3, 0.1 * i, 0.4])


def _detection(i: int) -> Detection:
    rng = np.random.default_rng(i)
    return Detection(rng.random((6, 2)) * 40, rng.random((6, 3)) * 0.1, list(range(6)))


def _write_log(path: Path, n: int = 3) -> Path:
    rec = RunRecorder(path, config_text="setup: eye_to_hand\n", software_version="test")
    rec.log_event("run_started", "started", data={"n_poses": n})
    rec.log_event("plain", "an event with no data")
    for i in range(n):
        det = None if i == 1 else _detection(i)
        rec.log_frame(i, np.full((48, 64), 40 * i, np.uint8), T0_NS + i, INTR,
                      T_base_flange=_pose(i), joints=None if i == 2 else np.zeros(6),
                      detection=det, reason="target not found" if det is None else None)
    rec.log_reprojections([
        FrameReprojection(T0_NS, _detection(0), _detection(0).corners_px + 0.5),
        FrameReprojection(T0_NS + 1, None, None, "target not found"),
    ])
    rec.log_result({"setup": "eye_to_hand", "T_base_camera": _pose(5).tolist(),
                    "T_base_camera_ur_pose": [0.1] * 6, "accepted": True})
    rec.close()
    return path


@pytest.fixture
def log_path(tmp_path) -> Path:
    return _write_log(tmp_path / "run.mcap")


def _messages(path: Path):
    with path.open("rb") as f:
        reader = make_reader(f)
        yield from reader.iter_messages()


def test_every_json_schema_in_a_run_log_obeys_foxglove_rules(log_path):
    with log_path.open("rb") as f:
        summary = make_reader(f).get_summary()
    json_schemas = [s for s in summary.schemas.values() if s.encoding == "jsonschema"]
    assert {s.name for s in json_schemas} == {"handeye.Sample", "handeye.Event", "handeye.Result"}
    for s in json_schemas:
        assert schema_problems(json.loads(s.data), s.name) == []


@pytest.mark.parametrize("bad, what", [
    ({"type": "object", "properties": {"reason": {"type": ["string", "null"]}}}, "union"),
    ({"type": "object", "properties": {"T": {"type": "array", "items": {"type": "array"}}}},
     "items of type 'array'"),
    ({"type": "object"}, "properties"),
    ({"type": "object", "properties": {"d": {"type": "object"}}}, "properties"),
    ({"type": "object", "properties": {"n": {"type": "null"}}}, "unsupported type"),
])
def test_the_schema_checker_rejects_what_foxglove_drops(bad, what):
    problems = schema_problems(bad)
    assert problems and what in problems[0]


def test_every_json_message_matches_its_schema_and_omits_absent_values(log_path):
    schemas = {"/handeye/samples": SAMPLE_SCHEMA, "/handeye/events": EVENT_SCHEMA,
               "/handeye/result": RESULT_SCHEMA}
    seen = set()
    for _, channel, message in _messages(log_path):
        if channel.topic not in schemas:
            continue
        doc = json.loads(message.data)
        jsonschema.validate(doc, schemas[channel.topic])
        assert None not in doc.values(), (channel.topic, doc)
        seen.add(channel.topic)
    assert seen == set(schemas)


def test_json_times_are_exact_in_javascript(log_path):
    for _, channel, message in _messages(log_path):
        if channel.message_encoding == "json":
            assert unsafe_integers(json.loads(message.data)) == [], channel.topic


def test_the_reader_recovers_nanosecond_times_from_sec_and_nsec(log_path):
    log = read_run(log_path)
    assert [s.t_ns for s in log.samples] == [T0_NS, T0_NS + 1, T0_NS + 2]
    assert all(s.image is not None for s in log.samples)
    assert log.samples[0].corners_px.shape == (6, 2)
    assert log.samples[0].points_target_m.shape == (6, 3)
    assert log.samples[1].corners_px is None and log.samples[1].reason == "target not found"
    assert log.samples[2].joints is None
    np.testing.assert_allclose(log.samples[2].T_base_flange, _pose(2), atol=1e-15)
    assert log.events[1]["data"] is None


def _annotations(path: Path) -> list[tuple[int, dict]]:
    out, types = [], None
    for schema, channel, message in _messages(path):
        if channel.topic == "/camera/annotations":
            types = types or _descriptor_fields(schema.data)
            out.append((message.log_time, decode_protobuf(message.data, schema.name, types)))
    return out


def test_each_frame_gets_image_annotations_at_its_capture_time(log_path):
    ann = _annotations(log_path)
    first = {t: a for t, a in reversed(ann)}  # the capture-time message of each frame
    assert sorted(first) == [T0_NS, T0_NS + 1, T0_NS + 2]
    assert len(first[T0_NS]["points"][0]["points"]) == 6
    assert first[T0_NS + 1].get("points", []) == []
    assert first[T0_NS + 1]["texts"][0]["text"] == "target not found"


def test_after_the_solve_the_annotations_add_reprojected_corners_and_residual_lines(log_path):
    ann = _annotations(log_path)
    last = {t: a for t, a in ann}
    marks = last[T0_NS]["points"]
    assert [len(m["points"]) for m in marks] == [6, 6, 12]
    det = np.array([[p.get("x", 0.0), p.get("y", 0.0)] for p in marks[0]["points"]])
    rep = np.array([[p.get("x", 0.0), p.get("y", 0.0)] for p in marks[1]["points"]])
    np.testing.assert_allclose(rep - det, 0.5)


def test_the_shipped_layout_shows_the_image_with_annotations_3d_and_plots():
    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    panels = layout["configById"]
    kinds = {key.split("!")[0] for key in panels}
    assert {"Image", "3D", "Plot", "RosOut", "RawMessages"} <= kinds
    image = panels["Image!handeye"]["imageMode"]
    assert image["imageTopic"] == "/camera/image"
    assert "/camera/annotations" in image["annotations"]
    placed = json.dumps(layout["layout"])
    assert all(key in placed for key in panels)


def test_the_layout_names_only_topics_a_run_log_has(log_path):
    with log_path.open("rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    text = (ROOT / "docs" / "foxglove-layout.json").read_text()
    named = {t for t in ("/camera/image", "/camera/calibration", "/camera/annotations", "/tf",
                         "/robot/joint_states", "/events", "/handeye/result") if t in text}
    assert named and named <= topics


async def _subscribe(port: int, topics: set[str], publish, want: int) -> dict[str, list[dict]]:
    """A Foxglove WebSocket protocol client: subscribe to ``topics``, decode what arrives."""
    got: dict[str, list[dict]] = {t: [] for t in topics}
    url = f"ws://127.0.0.1:{port}"
    protocols = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
    async with websockets.connect(url, subprotocols=protocols) as ws:
        channels: dict[int, dict] = {}
        while not topics <= {c["topic"] for c in channels.values()}:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if msg["op"] == "advertise":
                channels.update({c["id"]: c for c in msg["channels"]})
        subs = {i + 1: cid for i, cid in enumerate(
            cid for cid, c in channels.items() if c["topic"] in topics)}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": cid} for sid, cid in subs.items()]}))
        await asyncio.sleep(0.5)
        publish()
        while sum(len(v) for v in got.values()) < want:
            data = await asyncio.wait_for(ws.recv(), 10)
            if isinstance(data, str) or data[0] != 1:
                continue
            sid, _ = struct.unpack_from("<IQ", data, 1)
            ch = channels[subs[sid]]
            types = _descriptor_fields(base64.b64decode(ch["schema"]))
            got[ch["topic"]].append(decode_protobuf(data[13:], ch["schemaName"], types))
    return got


def test_the_live_view_serves_images_and_transforms_over_foxglove_websocket(tmp_path):
    rec = RunRecorder(tmp_path / "live.mcap", config_text="x: 1\n", software_version="test")
    server = rec.serve_live("127.0.0.1", 0)

    def publish():
        for i in range(2):
            rec.log_frame(i, np.full((48, 64), 90, np.uint8), T0_NS + i, INTR,
                          T_base_flange=_pose(i), joints=np.zeros(6), detection=_detection(i),
                          reason=None)

    try:
        got = asyncio.run(_subscribe(server.port, {"/camera/image", "/tf"}, publish, want=4))
    finally:
        rec.close()
    assert [m["frame_id"] for m in got["/camera/image"]] == ["camera", "camera"]
    assert got["/camera/image"][0]["data"][:4] == b"\x89PNG"
    tf = got["/tf"][1]["transforms"][0]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("base", "flange")
    assert tf["translation"]["y"] == pytest.approx(0.1)
