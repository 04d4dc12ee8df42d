"""``hmbench predict --format gcsv``: Gyroflow's IMU log, read back by telemetry-parser itself.

The log of kornia-rotation on the HERO5 clip is compared, axis by axis in Gyroflow's frame,
with the parser's reading of the camera's own gyro averaged over each frame interval.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from hmbench.cli import main
from hmbench.errors import HmbenchError
from hmbench.results import gcsv
from tests.test_gopro import SAMPLE

needs_parser = pytest.mark.skipif(importlib.util.find_spec("telemetry_parser") is None,
                                  reason="telemetry-parser is not installed")


def _rows(n: int = 40, fps: float = 30.0, nan_at: tuple[int, ...] = ()) -> pd.DataFrame:
    t = np.arange(n + 1) / fps
    k = np.arange(n)
    omega = np.stack([0.5 * np.sin(k / 5.0), 1.0 + 0.2 * np.cos(k / 3.0), -0.3 * np.ones(n)], axis=1)
    omega[list(nan_at)] = np.nan
    return pd.DataFrame({"pair_id": [f"clip:{i:06d}-{i + 1:06d}" for i in k], "t0_s": t[:-1], "t1_s": t[1:],
                         "wx_rad_s": omega[:, 0], "wy_rad_s": omega[:, 1], "wz_rad_s": omega[:, 2]})


def test_the_log_holds_one_row_per_answered_interval_at_its_mid_time():
    rows = _rows(nan_at=(7, 8))
    (log,) = gcsv.logs(rows, "kornia-rotation", {"clip": "clip.mp4"}, {"clip": "GoPro/GoPro_X"})
    lines = log.text.splitlines()
    assert lines[:4] == ["GYROFLOW IMU LOG", "version,1.3", "id,hmbench_kornia-rotation", "orientation,Xyz"]
    assert "videofilename,clip.mp4" in lines and "lensprofile,GoPro/GoPro_X" in lines
    data = np.array([list(map(int, line.split(","))) for line in lines[lines.index("t,gx,gy,gz") + 1:]])
    assert log.rows == 38 and log.left_out == 2 and len(data) == 39  # + the row anchoring the first frame
    assert data[0, 0] == 0 and np.array_equal(data[0, 1:], data[1, 1:])
    assert data[1, 0] == round(1e6 / 60)  # the first interval's mid-time, microseconds
    kept = rows.drop(index=[7, 8])
    np.testing.assert_allclose(data[1:, 1:] * gcsv.GSCALE_RAD_S, kept[list(gcsv.DIRECTION)], atol=1e-6)


@needs_parser
def test_telemetry_parser_reads_it_back_in_gyroflows_frame(tmp_path):
    import telemetry_parser

    rows = _rows()
    path = tmp_path / "clip.gcsv"
    path.write_text(gcsv.logs(rows, "kornia-rotation")[0].text)
    back = telemetry_parser.Parser(str(path)).normalized_imu()
    t_ms = np.array([s["timestamp_ms"] for s in back])
    g = np.array([s["gyro"] for s in back])
    mid_ms = 1e3 * 0.5 * (rows["t0_s"] + rows["t1_s"]).to_numpy()
    np.testing.assert_allclose(t_ms[1:], mid_ms, atol=1e-3)  # on the video's clock: the first row is frame 0
    w = rows[list(gcsv.DIRECTION)].to_numpy()
    # Gyroflow's frame: x right, y up, z backward.
    np.testing.assert_allclose(g[1:], np.degrees(w * [1.0, -1.0, -1.0]), atol=1e-3)


def test_an_estimator_without_direction_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(HmbenchError, match="zero gives speed only"):
        gcsv.check_columns(["pair_id", "speed_deg_s"], "zero")
    video = tmp_path / "still.mp4"
    _write_video(video)
    out = tmp_path / "still.gcsv"
    result = CliRunner().invoke(main, ["predict", str(video), "-e", "zero", "--format", "gcsv", "--out", str(out)])
    assert result.exit_code == 2 and "gives speed only" in result.output
    assert not out.exists() and not list(tmp_path.glob(".still.gcsv*"))


def test_a_frame_step_other_than_one_is_refused(tmp_path):
    video = tmp_path / "still.mp4"
    _write_video(video)
    result = CliRunner().invoke(main, ["predict", str(video), "-e", "homography", "--hfov", "90", "--format", "gcsv",
                                       "--frame-step", "5"])
    assert result.exit_code == 2 and "one row per frame interval" in result.output


def test_several_logs_need_a_folder():
    rows = pd.concat([_rows(), _rows().assign(pair_id=lambda d: d.pair_id.str.replace("clip", "other"))])
    found = gcsv.logs(rows, "homography")
    with pytest.raises(HmbenchError, match="2 logs"):
        gcsv.targets(found, None)
    assert [p.name for p in gcsv.targets(found, Path("logs"))] == ["clip.gcsv", "other.gcsv"]


def _write_video(path: Path, n: int = 8) -> None:
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (64, 48))
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    for _ in range(n):
        writer.write(image)
    writer.release()


@needs_parser
@pytest.mark.slow
@pytest.mark.skipif(not SAMPLE.is_file(), reason=f"{SAMPLE} not present")
def test_the_log_of_the_hero5_clip_matches_the_cameras_own_gyro(tmp_path):
    import telemetry_parser

    from hmbench_datasets.recording.frames import VideoFrames
    from hmbench_datasets.telemetry.library import parse
    from hmbench_datasets.telemetry.motion import GYROFLOW_TO_CAMERA, camera_axes

    out = tmp_path / "hero5.gcsv"
    result = CliRunner().invoke(main, ["predict", str(SAMPLE), "-e", "kornia-rotation", "--format", "gcsv",
                                       "--out", str(out)])
    assert result.exit_code == 0, result.output
    back = telemetry_parser.Parser(str(out)).normalized_imu()
    t_log = np.array([s["timestamp_ms"] for s in back])[1:] / 1e3
    g_log = np.array([s["gyro"] for s in back])[1:]
    own = parse(SAMPLE)  # the camera's gyro, as the parser reads it, into Gyroflow's frame
    M, _ = camera_axes(own, None)
    g_own = own.gyro_deg_s @ M.T @ GYROFLOW_TO_CAMERA.T
    frames = VideoFrames(SAMPLE).times_s
    k = np.searchsorted(frames, t_log)
    reference = np.array([g_own[(own.t_s >= frames[i - 1]) & (own.t_s < frames[i])].mean(axis=0) for i in k])
    assert len(t_log) > 350
    moving = reference.std(axis=0) > 1.0  # deg/s: the clip turns about one axis (Gyroflow's y)
    assert moving.any()
    for axis in np.nonzero(moving)[0]:
        assert np.corrcoef(reference[:, axis], g_log[:, axis])[0, 1] >= 0.9
    rms = np.sqrt(np.mean(np.sum(reference ** 2, axis=1)))
    error = np.sqrt(np.mean(np.sum((g_log - reference) ** 2, axis=1)))
    assert error <= 0.4 * rms
