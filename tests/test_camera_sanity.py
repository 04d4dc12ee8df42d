"""A camera must fit the frames: another size of the same shape is rescaled (and said), another shape refused.

Frames 96x72 (4:3) from ``tests.test_recording``'s hand-made recordings; cameras given in the
manifest, as ``?intrinsics=FILE`` (``hmbench predict --camera``) or beside a video.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest
from click.testing import CliRunner

from hmbench import Camera
from hmbench.cli import main
from hmbench.errors import HmbenchError
from hmbench_datasets.recording.dataset import RecordingDataset
from hmbench_datasets.recording.intrinsics import ASPECT_TOLERANCE, camera_at_frames
from tests.test_recording import CAMERA, PROTOCOL, H, W, make_recording


def _camera(width: int, height: int, scale: float = 1.0) -> dict:
    """The recording's true camera (``CAMERA``, at 96x72) as calibrated at another size."""
    sx, sy = width / W, height / H
    return {"width": width, "height": height, "fx": CAMERA["fx"] * sx * scale, "fy": CAMERA["fy"] * sy * scale,
            "cx": (CAMERA["cx"] + 0.5) * sx - 0.5, "cy": (CAMERA["cy"] + 0.5) * sy - 0.5}


def test_a_camera_at_the_frames_size_is_kept_as_it_is() -> None:
    camera = Camera(500.0, 500.0, 319.5, 239.5, 640, 480)
    assert camera_at_frames(camera, (640, 480), "camera.json") == (camera, {})


def test_the_issues_case_a_4_3_camera_on_16_9_frames_is_refused_with_both_sizes() -> None:
    camera = Camera(500.0, 500.0, 319.5, 239.5, 640, 480)
    with pytest.raises(HmbenchError) as info:
        camera_at_frames(camera, (854, 480), "clip.camera.json")
    message = str(info.value)
    assert "clip.camera.json" in message and "640x480" in message and "854x480" in message
    assert "854x480" in info.value.hint and "--hfov" in info.value.hint


@pytest.mark.parametrize("camera_size, frames, rescaled", [
    ((640, 360), (854, 480), True),      # 16:9 at another size (854 is 16:9 rounded to even pixels)
    ((3840, 2160), (1920, 1080), True),
    ((1920, 1080), (1920, 1088), True),  # a codec's 8 padded rows: 0.74%, inside the tolerance
    ((1000, 1000), (1000, 1009), True),  # 0.89%: just inside
    ((1000, 1000), (1000, 1011), False),  # 1.09%: just outside
    ((1920, 1080), (1920, 1104), False),  # 2.2%: another crop
    ((854, 480), (720, 480), False),     # anamorphic: a 16:9 display size against the stored 3:2 pixels
    ((1920, 1080), (1440, 1080), False),  # HDV's stored pixels
])
def test_the_aspect_tolerance_from_both_sides(camera_size, frames, rescaled, caplog) -> None:
    w, h = camera_size
    camera = Camera(0.8 * w, 0.8 * w, (w - 1) / 2, (h - 1) / 2, w, h)
    source = f"camera-{w}x{h}-on-{frames[0]}x{frames[1]}.json"
    if not rescaled:
        with pytest.raises(HmbenchError, match=f"{w}x{h} frames .* but the frames are {frames[0]}x{frames[1]}"):
            camera_at_frames(camera, frames, source)
        return
    with caplog.at_level(logging.WARNING, logger="hmbench.datasets"):
        fitted, provenance = camera_at_frames(camera, frames, source)
        camera_at_frames(camera, frames, source)  # said once
    assert (fitted.width, fitted.height) == frames and fitted == camera.scaled(*frames)
    assert provenance == {"camera_rescaled": f"{w}x{h} to {frames[0]}x{frames[1]}"}
    said = [r.getMessage() for r in caplog.records if source in r.getMessage()]
    assert len(said) == 1 and "rescaled" in said[0]
    assert abs((w / h) / (frames[0] / frames[1]) - 1) <= ASPECT_TOLERANCE


def test_a_manifest_camera_for_another_size_reaches_the_pairs_rescaled(tmp_path: Path) -> None:
    exact = RecordingDataset(str(make_recording(tmp_path / "exact")))
    half = RecordingDataset(str(make_recording(tmp_path / "half", manifest_extra={"camera": _camera(48, 36)})))
    assert half.recordings[0].info["camera_rescaled"] == f"48x36 to {W}x{H}"
    a, b = next(iter(exact.pairs("test", PROTOCOL))).camera, next(iter(half.pairs("test", PROTOCOL))).camera
    assert (a.width, a.height) == (b.width, b.height)
    assert [b.fx, b.fy, b.cx, b.cy] == pytest.approx([a.fx, a.fy, a.cx, a.cy], rel=1e-12)
    assert "camera_rescaled" in json.dumps(half.config())  # recorded in run.json with the dataset


def test_a_manifest_camera_of_another_shape_is_refused(tmp_path: Path) -> None:
    rec = make_recording(tmp_path / "r", manifest_extra={"camera": _camera(96, 54)})
    with pytest.raises(HmbenchError, match=f"96x54 frames .* but the frames are {W}x{H}") as info:
        RecordingDataset(str(rec))
    assert "recording.json" in str(info.value)


def test_predict_camera_of_another_shape_is_refused_before_any_output(tmp_path: Path) -> None:
    rec = make_recording(tmp_path / "r", camera=False)
    wrong = tmp_path / "wide.json"
    wrong.write_text(json.dumps(_camera(128, 72)))  # 16:9 on 4:3 frames
    out = tmp_path / "speeds.csv"
    result = CliRunner().invoke(main, ["predict", str(rec), "-e", "kornia-rotation", "--camera", str(wrong),
                                       "--out", str(out)])
    text = " ".join(result.output.split())
    assert result.exit_code == 2, result.output
    assert str(wrong) in text and "128x72" in text and f"{W}x{H}" in text and "Traceback" not in text
    assert not out.exists()


def test_predict_camera_of_the_same_shape_is_rescaled_and_said(tmp_path: Path, caplog) -> None:
    rec = make_recording(tmp_path / "r", camera=False)
    double = tmp_path / "double.json"
    double.write_text(json.dumps(_camera(2 * W, 2 * H)))
    out = tmp_path / "speeds.csv"
    with caplog.at_level(logging.WARNING, logger="hmbench.datasets"):  # on stderr outside pytest
        result = CliRunner().invoke(main, ["predict", str(rec), "-e", "kornia-rotation", "--camera", str(double),
                                           "--resolution", "48x36", "--out", str(out)])
    assert result.exit_code == 0, result.output
    said = [r.getMessage() for r in caplog.records if str(double) in r.getMessage()]
    assert len(said) == 1 and f"{2 * W}x{2 * H} frames and these are {W}x{H}" in said[0] and "rescaled" in said[0]
    ds = RecordingDataset(f"{rec}?intrinsics={double}")
    assert ds.recordings[0].info["camera_from"] == str(double)
    assert ds.recordings[0].info["camera_rescaled"] == f"{2 * W}x{2 * H} to {W}x{H}"
