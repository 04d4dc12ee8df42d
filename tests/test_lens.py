"""Gyroflow lens profiles: the reader, hmbench's copy of the database, its lookup, undistortion, the choice."""

from __future__ import annotations

import gzip
import json
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from hmbench.errors import HmbenchError
from hmbench_datasets.lens import build_index, database
from hmbench_datasets.lens.choice import choose
from hmbench_datasets.lens.database import CameraQuery
from hmbench_datasets.lens.profile import profile_from_json, read_profile
from hmbench_datasets.lens.undistort import UndistortedFrames, Undistorter
from hmbench_datasets.recording.frames import FrameSource

FISHEYE_K = [[700.0, 0.0, 955.0], [0.0, 702.0, 545.0], [0.0, 0.0, 1.0]]


def profile_json(**changes) -> dict:
    data = {"name": "Cam_X_Wide", "camera_brand": "Cam", "camera_model": "X", "lens_model": "Wide", "camera_setting": "",
            "calib_dimension": {"w": 1920, "h": 1080}, "fps": 30.0, "calibrator_version": "1.5",
            "fisheye_params": {"RMS_error": 0.5, "camera_matrix": FISHEYE_K,
                               "distortion_coeffs": [0.05, -0.02, 0.01, -0.003]}, "frame_readout_time": 12.5}
    data.update(changes)
    return data


# -- the database copy -------------------------------------------------------------------------

def test_the_copy_says_where_it_came_from_and_stays_small():
    info = database.database_info()
    assert info["source"] == "github:gyroflow/lens_profiles" and len(info["commit"]) == 40
    assert info["license"].startswith("CC0 1.0") and info["kept"] > 9000
    assert database.INDEX.stat().st_size < 2_000_000


def test_lookup_follows_the_lens_mode_and_the_stabilisation():
    profile, why = database.find(CameraQuery("GoPro", "HERO5 Black", "medium", "off", 854, 480, 29.97))
    assert "Medium" in profile.name and "fitting profiles" in why
    assert profile.scaled(854, 480)[0, 0] == pytest.approx(profile.K[0, 0] * 854 / profile.width)
    profile, _ = database.find(CameraQuery("GoPro", "GoPro Max", "wide", "on", 848, 480, 29.97))
    assert profile.name == "GoPro_Max_Wide_HS EIS_1080p_16by9_1920x1080-50.00fps"  # "Max" is the model, not the mode
    for row in database.candidates(CameraQuery("GoPro", "HERO5 Black", "narrow", "off", 1920, 1080, 59.94)):
        assert row["mode"] == "narrow" and row["stabilisation"] != "on"
    same_size = database.candidates(CameraQuery("GoPro", "HERO5 Black", "wide", "off", 1920, 1080, 29.97))[0]
    assert (same_size["width"], same_size["height"]) == (1920, 1080)
    none, why = database.find(CameraQuery("Nobody", "Cam 9", None, None, 640, 480, 30))
    assert none is None and why.startswith("no profile")
    assert database.by_name("GoPro/GoPro_Max_Wide_HS EIS_1080p_16by9_1920x1080-50.00fps.json").width == 1920


def test_build_index_reads_a_checkout_and_leaves_out_what_it_cannot_undo(tmp_path):
    checkout = tmp_path / "lens_profiles"
    (checkout / "Cam").mkdir(parents=True)
    (checkout / "Cam" / "good.json").write_text(json.dumps(profile_json()))
    (checkout / "Cam" / "superview.json").write_text(json.dumps(profile_json(digital_lens="gopro_superview")))
    standard = profile_json(distortion_model="opencv_standard", camera_setting="NO-EIS",
                            fisheye_params={"camera_matrix": FISHEYE_K, "distortion_coeffs": [0.1] * 8})
    (checkout / "Cam" / "standard.json").write_text(json.dumps(standard))
    subprocess.run(["git", "init", "-q", str(checkout)], check=True)
    index = build_index.build(checkout)
    assert index["files"] == 3 and index["kept"] == 2 and sum(index["skipped"].values()) == 1
    rows = {r[0]: dict(zip(index["columns"], r)) for r in index["rows"]}
    assert rows["Cam/good.json"]["mode"] == "wide" and rows["Cam/standard.json"]["stabilisation"] == "off"
    assert rows["Cam/standard.json"]["distortion"] == "standard" and rows["Cam/good.json"]["cx"] == 960.0
    out = tmp_path / "index.json.gz"
    build_index.write(index, out)
    with gzip.open(out, "rt") as f:
        assert json.load(f)["kept"] == 2
    assert out.read_bytes() == (build_index.write(index, tmp_path / "again.json.gz") or
                                (tmp_path / "again.json.gz").read_bytes())  # the same bytes each time


# -- one profile ---------------------------------------------------------------------------------

def test_a_profile_is_read_as_gyroflow_reads_it(tmp_path):
    p = profile_from_json(profile_json(), "x.json")
    assert p.model == "fisheye" and p.readout_ms == 12.5
    assert (p.K[0, 2], p.K[1, 2]) == (960.0, 540.0)  # not asymmetrical: the centre of the calibration frame
    assert profile_from_json(profile_json(asymmetrical=True), "x.json").K[0, 2] == 955.0
    assert profile_from_json(profile_json(crop=1.25), "x.json").K[0, 0] == pytest.approx(560.0)
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(profile_json()))
    assert read_profile(path).name == "mine"


@pytest.mark.parametrize("changes, words", [
    ({"digital_lens": "gopro_superview"}, "post-processed"),
    ({"input_horizontal_stretch": 1.33}, "stretches"),
    ({"distortion_model": "poly3"}, "distortion_model"),
    ({"fisheye_params": {"camera_matrix": FISHEYE_K, "distortion_coeffs": [0.1, 0.2]}}, "distortion_coeffs"),
    ({"fisheye_params": {"camera_matrix": [], "distortion_coeffs": [0.1] * 4}}, "camera_matrix"),
    ({"calib_dimension": None}, "calib_dimension"),
])
def test_profiles_it_cannot_undo_are_refused_naming_the_field(changes, words):
    with pytest.raises(HmbenchError, match=words) as info:
        profile_from_json(profile_json(**changes), "Cam/x.json")
    assert str(info.value).startswith("Cam/x.json") and info.value.hint


def test_unreadable_profile_files(tmp_path):
    with pytest.raises(HmbenchError, match="lens profile not found"):
        read_profile(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(HmbenchError, match="bad.json: is not a readable lens-profile JSON"):
        read_profile(bad)
    with pytest.raises(HmbenchError, match="another aspect ratio"):
        profile_from_json(profile_json(), "x.json").scaled(640, 480)


# -- undistortion --------------------------------------------------------------------------------

def _points() -> np.ndarray:
    x, y = np.meshgrid(np.linspace(-0.9, 0.9, 15), np.linspace(-0.5, 0.5, 9))
    return np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1)


@pytest.mark.parametrize("model", ["fisheye", "standard"])
def test_the_map_samples_where_the_lens_imaged_each_direction(model):
    K = np.array(FISHEYE_K) * [[0.5], [0.5], [1.0]]
    size = (960, 540)
    D = np.array([0.05, -0.02, 0.01, -0.003]) if model == "fisheye" else np.array([-0.2, 0.05, 0.001, -0.001, 0.0,
                                                                                 0.01, 0.002, 0.0])
    undistort = Undistorter(K, D, model, size)
    P = _points()
    pinhole = (P / P[:, 2:]) @ K.T
    if model == "fisheye":
        distorted = cv2.fisheye.projectPoints(P[None], np.zeros(3), np.zeros(3), K, D)[0][0]
    else:
        distorted = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K, D)[0][:, 0]
    mx, my = undistort.maps
    u, v = pinhole[:, 0], pinhole[:, 1]
    inside = (u >= 0) & (u < size[0] - 1) & (v >= 0) & (v < size[1] - 1)
    got = np.stack([cv2.remap(m, u[inside].astype(np.float32)[None], v[inside].astype(np.float32)[None],
                              cv2.INTER_LINEAR)[0] for m in (mx, my)], axis=1)
    assert inside.sum() > 100
    assert np.max(np.abs(got - distorted[inside])) < 0.05  # pixels
    assert undistort.camera.fx == K[0, 0] and undistort.camera.width == 960


class _Frames(FrameSource):
    def __init__(self):
        self.path, self.times_s, self.size = Path("fake.mp4"), np.arange(3) / 30.0, (96, 54)

    def iter_frames(self, indices, width, height):
        for k in indices:
            image = np.full((height, width, 3), 100 + k, dtype=np.uint8)
            yield k, image

    def info(self):
        return {"video": "fake.mp4"}


def test_undistorted_frames_are_remapped_at_their_size_then_resized():
    K = np.array([[60.0, 0, 47.5], [0, 60.0, 26.5], [0, 0, 1]])
    frames = UndistortedFrames(_Frames(), Undistorter(K, [0.0] * 4, "fisheye", (96, 54), {"lens_profile": "p"}))
    out = dict(frames.iter_frames([0, 2], 32, 18))
    assert out[2].shape == (18, 32, 3) and int(out[2][9, 16, 0]) == 102
    info = frames.info()
    assert info["video"] == "fake.mp4" and info["undistorted"] and info["lens_profile"] == "p"


# -- which lens a video gets ---------------------------------------------------------------------

def test_the_choice_named_camera_json_database_none(tmp_path):
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"")
    size = (854, 480)
    query = CameraQuery("GoPro", "HERO5 Black", "medium", "off", *size, 29.97)
    assert "Medium" in choose(video, size, query).provenance["lens_profile"]
    assert choose(video, size, query, "none").undistort is None
    mine = tmp_path / "mine.json"
    mine.write_text(json.dumps(profile_json(calib_dimension={"w": 1708, "h": 960})))
    named = choose(video, size, query, str(mine))
    assert named.provenance["lens_profile"] == "mine" and named.camera.fx == pytest.approx(350.0)
    (tmp_path / "clip.camera.json").write_text(json.dumps({"lens_profile": "mine.json", "width": 854, "height": 480,
                                                            "fx": 300, "fy": 300, "cx": 426.5, "cy": 239.5}))
    beside = choose(video, size, query)
    assert beside.undistort is not None and beside.camera.fx == 300 and beside.provenance["intrinsics"] == "given"
    (tmp_path / "clip.camera.json").write_text(json.dumps({"width": 854, "height": 480, "hfov_deg": 90}))
    plain = choose(video, size, query)
    assert plain.undistort is None and plain.provenance["lens_profile"] is None
    with pytest.raises(HmbenchError, match="neither a file nor a profile"):
        choose(video, size, query, "no such profile")


def test_predict_undistorts_a_plain_video_with_a_named_profile(tmp_path):
    from hmbench_datasets.video.dataset import VideoDataset
    from tests.test_gcsv import _write_video

    video = tmp_path / "phone.mp4"
    _write_video(video)
    mine = tmp_path / "mine.json"
    mine.write_text(json.dumps(profile_json(calib_dimension={"w": 640, "h": 480})))
    ds = VideoDataset(f"{video}?lens_profile={mine}")
    rec = ds.config()["recordings"][0]
    assert rec["lens_profile"] == "mine" and rec["undistorted"] and "camera" in ds.provides
    assert ds.recordings[0].camera.fx == pytest.approx(700.0 * 64 / 640)
