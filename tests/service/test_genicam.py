"""The genicam driver against Aravis' fake GigE Vision camera, over the real
GVCP/GVSP protocol on 127.0.0.1 (no mocks)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from service.camera import open_camera
from service.camera.base import CameraError
from service.camera.genicam import GenICamCamera, list_devices, to_image
from service.config import CameraConfig
from tests.service.genicam_fixtures import ADDRESS, fake_gige_camera  # noqa: F401

W, H = 640, 480


@pytest.fixture
def camera(fake_gige_camera):  # noqa: F811
    cam = GenICamCamera(ADDRESS, W, H, timeout_s=1.0)
    yield cam
    cam.close()


def test_grab_delivers_a_frame_of_the_configured_size_with_device_timestamps(camera) -> None:
    before = time.time_ns()
    frame = camera.grab()
    assert frame.image.shape == (H, W) and frame.image.dtype == np.uint8
    assert frame.image.std() > 10
    assert before <= frame.t_ns <= time.time_ns()
    assert frame.device_t_ns is not None and frame.device_t_ns > 0
    assert frame.device_frame_id is not None


def test_software_trigger_exposes_one_frame_per_grab(camera) -> None:
    first = camera.grab()
    time.sleep(0.5)
    second = camera.grab()
    assert second.device_frame_id == first.device_frame_id + 1
    assert second.device_t_ns > first.device_t_ns


def test_free_running_frames_are_received_after_the_grab_started(fake_gige_camera) -> None:  # noqa: F811
    cam = GenICamCamera(ADDRESS, W, H, trigger="off", timeout_s=1.0)
    try:
        cam.grab()
        time.sleep(0.3)
        start = time.time_ns()
        assert cam.grab().t_ns >= start
    finally:
        cam.close()


def test_device_is_found_by_serial_and_by_id(fake_gige_camera) -> None:  # noqa: F811
    assert any(d.serial == fake_gige_camera.serial for d in list_devices())
    for name in (fake_gige_camera.serial, fake_gige_camera.device_id):
        cam = GenICamCamera(name, W, H, timeout_s=1.0)
        try:
            assert cam.serial == fake_gige_camera.serial
            assert cam.grab().image.shape == (H, W)
        finally:
            cam.close()


def test_unknown_serial_is_an_error_listing_the_cameras_seen(fake_gige_camera) -> None:  # noqa: F811
    with pytest.raises(CameraError, match=f"not found; cameras seen: .*{fake_gige_camera.serial}"):
        GenICamCamera("NO-SUCH-SERIAL", W, H)


def test_exposure_gain_and_pixel_format_are_set_on_the_device(fake_gige_camera) -> None:  # noqa: F811
    cam = GenICamCamera(ADDRESS, W, H, pixel_format="Mono16", exposure_us=5000.0, gain_db=3.0,
                        timeout_s=1.0)
    try:
        modes = cam.modes()
        assert modes.pixel_format == "Mono16"
        assert modes.exposure_us == pytest.approx(5000.0)
        assert modes.gain_db == pytest.approx(3.0)
        assert cam.grab().image.dtype == np.uint8
    finally:
        cam.close()


def test_exposure_outside_the_device_range_names_the_key(fake_gige_camera) -> None:  # noqa: F811
    with pytest.raises(CameraError, match=r"camera.exposure 1e\+09 µs is outside"):
        GenICamCamera(ADDRESS, W, H, exposure_us=1e9)


def test_unoffered_pixel_format_names_the_key_and_the_offer(fake_gige_camera) -> None:  # noqa: F811
    with pytest.raises(CameraError, match="camera.pixel_format 'Mono12p'.*Mono8"):
        GenICamCamera(ADDRESS, W, H, pixel_format="Mono12p")


def test_a_stopped_camera_times_out_and_is_reconnected_when_it_answers_again(
    fake_gige_camera,  # noqa: F811
) -> None:
    cam = GenICamCamera(ADDRESS, W, H, timeout_s=1.0)
    try:
        cam.grab()
        fake_gige_camera.pause()
        try:
            with pytest.raises(CameraError, match="(did not deliver|did not answer|failed while "
                                                  "grabbing).*tried again at the next grab"):
                cam.grab()
        finally:
            fake_gige_camera.resume()
        frame = cam.grab()
        assert frame.image.shape == (H, W)
        assert cam.reconnects >= 1
    finally:
        cam.close()


# Aravis alone takes about 15 s to report a camera that stopped answering (GVCP
# retries of 5 x 500 ms per register access while the connection is closed and
# reopened); the driver promises timeout_s + GRAB_GRACE_S (0.5 s). The bound
# checked here is generous (3 s on top of the frame timeout, for a loaded
# machine) yet far below Aravis' retries: it catches a grab that waits for them.
FRAME_TIMEOUT_S = 1.0
FAILURE_BOUND_S = 3.0


@pytest.mark.parametrize("how", ["pause", "stop"])
def test_a_grab_fails_within_the_frame_timeout_after_the_camera_stops_answering(
    fake_gige_camera, how,  # noqa: F811
) -> None:
    """SIGSTOP drops GVCP/GVSP packets silently, like a pulled cable; a
    terminated process is a camera whose power was cut. Either way every grab
    fails within the bound, naming the camera, also the one after, while
    Aravis is still closing the connection that failed."""
    cam = GenICamCamera(ADDRESS, W, H, timeout_s=FRAME_TIMEOUT_S)
    try:
        cam.grab()
        getattr(fake_gige_camera, how)()
        try:
            for _ in range(2):
                start = time.monotonic()
                with pytest.raises(CameraError, match=f"GenICam camera '{ADDRESS}' .*"
                                                      "tried again at the next grab"):
                    cam.grab()
                assert time.monotonic() - start < FRAME_TIMEOUT_S + FAILURE_BOUND_S
        finally:
            fake_gige_camera.resume() if how == "pause" else fake_gige_camera.start()
        assert cam.grab().image.shape == (H, W)
    finally:
        start = time.monotonic()
        cam.close()
        assert time.monotonic() - start < FRAME_TIMEOUT_S + FAILURE_BOUND_S


def test_a_restarted_camera_is_reconnected(fake_gige_camera) -> None:  # noqa: F811
    cam = GenICamCamera(ADDRESS, W, H, timeout_s=1.0)
    try:
        cam.grab()
        fake_gige_camera.stop()
        with pytest.raises(CameraError):
            cam.grab()
        fake_gige_camera.start()
        assert cam.grab().image.shape == (H, W)
    finally:
        cam.close()


def test_a_camera_restarted_between_grabs_is_reopened_by_the_next_grab(
    fake_gige_camera,  # noqa: F811
) -> None:
    """Aravis' heartbeat (a GVCP read every second) sees that the restarted
    camera no longer grants this connection control, so the grab reopens
    before it triggers; triggering the old connection would get no frame."""
    cam = GenICamCamera(ADDRESS, W, H, timeout_s=1.0)
    try:
        cam.grab()
        fake_gige_camera.stop()
        fake_gige_camera.start()
        time.sleep(2.0)  # a heartbeat period (1 s), a GVCP retry (0.5 s) and some
        assert cam.grab().image.shape == (H, W)
        assert cam.reconnects == 1
    finally:
        cam.close()


def test_config_driver_genicam_opens_the_device(fake_gige_camera) -> None:  # noqa: F811
    config = CameraConfig(driver="genicam", device=fake_gige_camera.serial, width=W, height=H,
                          exposure=2000.0, frame_timeout_s=1.0)
    cam = open_camera(config)
    try:
        assert isinstance(cam, GenICamCamera)
        assert cam.modes().exposure_us == pytest.approx(2000.0)
    finally:
        cam.close()


def test_mono12_payload_is_scaled_to_8_bits() -> None:
    wide = np.array([[0, 4095], [2048, 16]], "<u2")
    assert to_image(wide.tobytes(), 2, 2, "Mono12").tolist() == [[0, 255], [128, 1]]


def test_genicam_bayer_rg_is_demosaiced_with_red_top_left() -> None:
    raw = np.zeros((8, 8), np.uint8)
    raw[0::2, 0::2] = 200  # R sites of a BayerRG mosaic
    bgr = to_image(raw.tobytes(), 8, 8, "BayerRG8")
    assert bgr[4, 4, 2] > 150 and bgr[4, 4, 0] < 50


def test_unsupported_pixel_format_is_an_error_naming_the_key() -> None:
    with pytest.raises(CameraError, match="camera.pixel_format"):
        to_image(bytes(16), 4, 4, "YUV422_8")


def test_cameras_command_lists_the_genicam_camera_with_its_modes(
    fake_gige_camera, capsys,  # noqa: F811
) -> None:
    from service.cli import main

    assert main(["cameras", "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)
    mine = [g for g in listing["genicam"] if g["serial"] == fake_gige_camera.serial]
    assert len(mine) == 1 and mine[0]["error"] == ""
    assert mine[0]["modes"]["sensor_px"] == [2048, 2048]
    assert "Mono8" in mine[0]["modes"]["pixel_formats"]
    assert "Software" in mine[0]["modes"]["trigger_sources"]


def test_a_video_node_that_cannot_be_opened_is_listed_with_the_reason(tmp_path) -> None:
    from service.camera.discovery import list_uvc

    (tmp_path / "video3").write_bytes(b"")
    [cam] = list_uvc(tmp_path)
    assert cam.config_device == 3 and "could not be opened" in cam.error
