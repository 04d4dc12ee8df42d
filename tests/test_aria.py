"""The ``aria`` adapter on the real Project Aria samples in ``../shared/data/aria/``.

AEA: 8 RGB frames at 20 fps (4 per SLAM camera at 10 fps), 400 samples of the 1 kHz right
IMU, no trajectory. ADT: 3 frames per camera at 30 fps, both IMUs (about 0.1 s) and its
ground-truth trajectory (6 poses at 30 Hz, at the SLAM cameras' frame times). Tests that
read them skip when the samples or projectaria-tools are absent.
"""

from __future__ import annotations

import builtins
import importlib.util
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from hmbench.errors import HmbenchError
from hmbench.geometry import rotation_homography, rotvec_to_matrix
from hmbench.protocol import Protocol
from hmbench_datasets.aria import streams
from hmbench_datasets.aria.dataset import AriaDataset

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT.parent / "shared" / "data" / "aria"
AEA = DATA / "aea-sample.vrs"
ADT = DATA / "adt-sample.vrs"
ADT_TRAJECTORY = DATA / "adt-sample.aria_trajectory.csv"
SMALL = dict(width=64, height=64)

needs_samples = pytest.mark.skipif(
    not (AEA.is_file() and ADT.is_file() and ADT_TRAJECTORY.is_file())
    or importlib.util.find_spec("projectaria_tools") is None,
    reason=f"the Aria samples in {DATA} or projectaria-tools are not present")


@pytest.fixture(scope="module")
def aea():
    return AriaDataset(str(AEA))


@pytest.fixture(scope="module")
def adt():
    return AriaDataset(str(ADT))


def _pairs(ds, step, **size):
    return list(ds.pairs("test", Protocol(frame_step=step, **(size or SMALL))))


# -- opening the samples ----------------------------------------------------------------

@needs_samples
def test_aea_gives_gyro_truth_at_frame_steps_1_and_5(aea):
    assert aea.recordings[0].track.source == "gyro"
    one, five = _pairs(aea, 1), _pairs(aea, 5)
    assert [p.pair_id for p in one] == [f"aea-sample:{i:06d}-{i + 1:06d}" for i in range(7)]
    assert [p.pair_id for p in five] == [f"aea-sample:{i:06d}-{i + 5:06d}" for i in range(3)]
    assert aea.count("test", Protocol(frame_step=5)) == 3
    for pairs, dt_s in ((one, 0.05), (five, 0.25)):
        for p in pairs:
            assert p.first.shape == p.second.shape == (64, 64, 3) and p.first.dtype == np.uint8
            assert p.dt == pytest.approx(dt_s, abs=2e-4)
            assert np.degrees(np.linalg.norm(p.angular_velocity)) == pytest.approx(p.truth)
            assert p.camera.width == 64 and p.camera.fx == pytest.approx(p.camera.fy)
            assert p.meta["truth_source"] == "gyro"
    # The sample's README: the head turns about 11-13 degrees over 5 frames.
    assert all(10.5 < p.truth * p.dt < 13.5 for p in five)


@needs_samples
def test_adt_gives_trajectory_truth_and_counts_what_it_misses(adt):
    assert adt.recordings[0].track.source == "trajectory"
    one = _pairs(adt, 1)
    # The first RGB frame is 0.1 ms before the trajectory's first pose: that pair is not covered.
    assert [p.pair_id for p in one] == ["adt-sample:000001-000002"]
    assert adt.skipped["test"]["not_covered"] == 1
    assert _pairs(adt, 5) == [] and adt.count("test", Protocol(frame_step=5)) == 0  # 3 frames only


@needs_samples
def test_run_json_config_records_the_truth_source_and_camera(aea, adt):
    for ds, source in ((aea, "gyro"), (adt, "trajectory")):
        config = ds.config()
        assert config["truth_sources"] == [source] and config["camera"] == "camera-rgb"
        rec = config["recordings"][0]
        assert rec["truth_source"] == source and rec["stream"] == "214-1" and rec["lens_model"] == "FISHEYE624"
    assert adt.config()["recordings"][0]["truth_file"] == str(ADT_TRAJECTORY)
    assert aea.config()["recordings"][0]["imu"] == "imu-right"
    assert aea.fingerprint() != AriaDataset(f"{AEA}?camera=slam-left").fingerprint()


@needs_samples
def test_a_folder_opens_every_file_with_its_own_truth():
    ds = AriaDataset(str(DATA))
    assert {r.name: r.track.source for r in ds.recordings} == {"aea-sample": "gyro", "adt-sample": "trajectory"}
    assert ds.config()["truth_sources"] == ["gyro", "trajectory"]


@needs_samples
def test_the_mps_layout_beside_a_lone_file_is_found(tmp_path):
    (tmp_path / "mps" / "slam").mkdir(parents=True)
    shutil.copy(ADT_TRAJECTORY, tmp_path / "mps" / "slam" / "closed_loop_trajectory.csv")
    (tmp_path / "recording.vrs").symlink_to(ADT)
    rec = AriaDataset(str(tmp_path / "recording.vrs")).recordings[0]
    assert rec.track.source == "trajectory"
    assert rec.info["truth_file"] == str(tmp_path / "mps" / "slam" / "closed_loop_trajectory.csv")


@needs_samples
def test_shards_read_only_their_own_pairs(aea):
    assert aea.seekable
    protocol = Protocol(frame_step=1, **SMALL)
    whole = [p.pair_id for p in aea.pairs("test", protocol)]
    assert [p.pair_id for p in aea.pairs_range("test", protocol, 2, 5)] == whole[2:5]


@needs_samples
def test_opening_keeps_the_library_log_off_stderr(capfd):
    AriaDataset(f"{ADT}?camera=slam-right")
    err = capfd.readouterr().err
    assert "VrsDataProvider" not in err and "Opening" not in err


# -- truth: the gyro against the trajectory ---------------------------------------------

@needs_samples
@pytest.mark.parametrize("camera", ["slam-left", "slam-right"])
def test_gyro_truth_agrees_with_the_trajectory_on_adt(camera):
    """Same pairs, both sources, in the camera frame: speeds within 2 %, directions within 12 degrees.

    Measured: 12.78 deg/s (gyro) against 12.86 deg/s (trajectory), 0.6 % apart, directions
    8 degrees apart, over one 33 ms pair in which the head turns 0.43 degrees (the ADT
    trajectory is sampled at 30 Hz; the IMU stops 4 ms before the last frame).
    """
    by_source = {}
    for truth in ("gyro", "trajectory"):
        ds = AriaDataset(f"{ADT}?camera={camera}&truth={truth}")
        assert ds.recordings[0].track.source == truth
        by_source[truth] = {p.pair_id: p for p in _pairs(ds, 1)}
    common = sorted(set(by_source["gyro"]) & set(by_source["trajectory"]))
    assert common == ["adt-sample:000000-000001"]
    for pair_id in common:
        g, t = by_source["gyro"][pair_id], by_source["trajectory"][pair_id]
        assert g.truth == pytest.approx(t.truth, rel=0.02)
        cos = g.angular_velocity @ t.angular_velocity / np.linalg.norm(g.angular_velocity) / np.linalg.norm(t.angular_velocity)
        assert np.degrees(np.arccos(min(cos, 1.0))) < 12.0


@needs_samples
def test_the_gyro_is_rectified_as_the_library_does_it():
    from hmbench_datasets.aria.imu import rectified_gyro
    from hmbench_datasets.aria.library import open_vrs

    provider = open_vrs(AEA)
    calib = provider.get_device_calibration().get_imu_calib(streams.IMU)
    raw = streams.gyro_raw_rad_s(provider, streams.stream_labels(provider)[streams.IMU])[:50]
    library = np.array([np.asarray(calib.raw_to_rectified_gyro(r)).ravel() for r in raw])
    np.testing.assert_allclose(rectified_gyro(calib, raw), library, atol=1e-12)


@needs_samples
def test_truth_explains_the_image_motion(aea):
    """Warping the first frame by the truth's rotation brings it onto the second (frames,
    rectification, upright turn and the truth's axes agree); its inverse does not."""
    errors = {"truth": [], "none": [], "inverse": []}
    for p in _pairs(aea, 5, width=256, height=256):
        R = rotvec_to_matrix(p.angular_velocity * p.dt)
        first = cv2.cvtColor(p.first, cv2.COLOR_RGB2GRAY).astype(np.float32)
        second = cv2.cvtColor(p.second, cv2.COLOR_RGB2GRAY).astype(np.float32)
        inner = np.zeros((256, 256), dtype=bool)
        inner[32:-32, 32:-32] = True
        for name, rotation in (("truth", R), ("none", np.eye(3)), ("inverse", R.T)):
            H = rotation_homography(p.camera.K, rotation)
            warped = cv2.warpPerspective(first, H, (256, 256))
            seen = cv2.warpPerspective(np.ones_like(first), H, (256, 256)) > 0.99
            errors[name].append(float(np.abs(warped - second)[seen & inner].mean()))
    mean = {k: np.mean(v) for k, v in errors.items()}
    assert mean["truth"] < 0.85 * mean["none"] and mean["truth"] < 0.75 * mean["inverse"], mean


# -- cameras and the rectified pinhole --------------------------------------------------

@needs_samples
@pytest.mark.parametrize("camera", ["slam-left", "slam-right"])
def test_the_slam_cameras_give_grey_frames_in_three_channels(camera):
    ds = AriaDataset(f"{AEA}?camera={camera}")
    rec = ds.recordings[0]
    assert rec.frames.label == f"camera-{camera}" and rec.frames.times_s.size == 4
    pairs = _pairs(ds, 1)
    assert len(pairs) == 3 and all(p.dt == pytest.approx(0.1, abs=1e-3) for p in pairs)
    p = pairs[0]
    assert np.array_equal(p.first[:, :, 0], p.first[:, :, 1]) and np.array_equal(p.first[:, :, 1], p.first[:, :, 2])
    assert ds.config()["recordings"][0]["stream"] == {"slam-left": "1201-1", "slam-right": "1201-2"}[camera]


@needs_samples
@pytest.mark.parametrize("camera", ["rgb", "slam-left", "slam-right"])
def test_the_pinhole_round_trips_through_the_library_projection(camera):
    """Every rectified pixel shows the scene point the library's fisheye puts there, and the
    intrinsics handed on project as the library's pinhole does."""
    ds = AriaDataset(f"{ADT}?camera={camera}&fov_deg=80")
    rect = ds.recordings[0].frames.rectify
    cam = ds.recordings[0].camera
    assert (cam.width, cam.height) == (rect.map_x.shape[1], rect.map_x.shape[0])
    assert cam.hfov_deg == pytest.approx(80.0, abs=0.1) and rect.valid_fraction == 1.0
    R_device_source = np.asarray(rect.source.get_transform_device_camera().rotation().to_matrix())
    rng = np.random.default_rng(0)
    for u, v in rng.uniform(0, cam.width - 1, size=(200, 2)).round():
        ray = np.asarray(rect.pinhole.unproject(np.array([u, v]))).ravel()
        np.testing.assert_allclose(cam.K @ (ray / ray[2]), [u, v, 1.0], atol=1e-6)  # hmbench's K is exact
        in_source = R_device_source.T @ rect.R_device_camera @ ray
        projected = np.asarray(rect.source.project(in_source)).ravel()
        np.testing.assert_allclose([rect.map_x[int(v), int(u)], rect.map_y[int(v), int(u)]], projected, atol=2e-3)


@needs_samples
def test_a_wider_pinhole_than_the_lens_warns(caplog):
    ds = AriaDataset(f"{ADT}?camera=rgb&fov_deg=150")
    assert ds.recordings[0].frames.rectify.valid_fraction < 0.999
    assert ds.recordings[0].camera.width == 1408  # no larger than the lens's image
    assert ds.recordings[0].camera.hfov_deg == pytest.approx(150.0, abs=0.1)
    assert any("black" in r.getMessage() for r in caplog.records)


# -- errors -------------------------------------------------------------------------------

def test_without_projectaria_tools_aria_says_what_to_install(monkeypatch):
    real_import = builtins.__import__

    def no_aria(name, *args, **kwargs):
        if name.startswith("projectaria_tools"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_aria)
    with pytest.raises(HmbenchError) as err:
        AriaDataset(str(AEA))
    message = str(err.value)
    assert "\n" not in message and "projectaria-tools" in message and "pip install 'hmbench[aria]'" in message


@needs_samples
def test_a_vrs_without_the_chosen_camera_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(streams.CAMERAS, "front", "camera-front")  # a camera these files lack
    with pytest.raises(HmbenchError) as err:
        AriaDataset(f"{AEA}?camera=front")
    assert str(AEA) in str(err.value) and "has no camera-front stream" in str(err.value)
    assert "camera=rgb, camera=slam-left, camera=slam-right" in err.value.hint


@needs_samples
def test_a_vrs_cut_before_its_frames_is_a_clear_error(tmp_path):
    cut = tmp_path / "cut.vrs"
    cut.write_bytes(AEA.read_bytes()[:100_000])  # the index survives, the frames do not
    with pytest.raises(HmbenchError, match=r"cut\.vrs: its camera-rgb stream has 0 frame\(s\)"):
        AriaDataset(str(cut))


@needs_samples
def test_unknown_options_list_the_choices():
    with pytest.raises(HmbenchError) as err:
        AriaDataset(f"{AEA}?camera=eye")
    assert "camera='eye'" in str(err.value) and "camera=slam-right" in err.value.hint
    with pytest.raises(HmbenchError, match="truth='imu' is not a source of truth"):
        AriaDataset(f"{AEA}?truth=imu")
    with pytest.raises(HmbenchError, match="fov_deg='wide'"):
        AriaDataset(f"{AEA}?fov_deg=wide")


@needs_samples
def test_a_file_that_is_not_vrs_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.vrs"
    bad.write_bytes(b"not a vrs file")
    with pytest.raises(HmbenchError, match="cannot open it as a VRS file"):
        AriaDataset(str(bad))
    with pytest.raises(HmbenchError, match="is not a .vrs file"):
        AriaDataset(str(ADT_TRAJECTORY))


def _adt_copy(tmp_path: Path, edit) -> Path:
    """The ADT sample in ``tmp_path`` (a link to the VRS) with an edited copy of its trajectory."""
    vrs = tmp_path / ADT.name
    try:
        vrs.symlink_to(ADT)
    except OSError:
        shutil.copy(ADT, vrs)
    table = pd.read_csv(ADT_TRAJECTORY, dtype={"graph_uid": str})
    edit(table)
    table.to_csv(tmp_path / ADT_TRAJECTORY.name, index=False)
    return vrs


@needs_samples
def test_a_trajectory_that_misses_the_video_is_a_clear_error(tmp_path):
    def shift(table):
        table["tracking_timestamp_us"] += 3_600_000_000  # an hour later

    vrs = _adt_copy(tmp_path, shift)
    with pytest.raises(HmbenchError) as err:
        AriaDataset(str(vrs))
    assert str(tmp_path / ADT_TRAJECTORY.name) in str(err.value) and "do not overlap the frames" in str(err.value)
    assert "truth=gyro" in err.value.hint
    assert AriaDataset(f"{vrs}?truth=gyro").recordings[0].track.source == "gyro"  # the way out the hint names
    with pytest.raises(HmbenchError, match="do not overlap"):  # named explicitly, the same check
        AriaDataset(f"{ADT}?trajectory={tmp_path / ADT_TRAJECTORY.name}")


@needs_samples
def test_a_change_of_mps_graph_is_a_gap(tmp_path):
    def new_graph(table):
        table.loc[2:, "graph_uid"] = "another-graph"  # poses 2.. in another world frame

    # Frame 1 falls inside the break (it is 0.7 us after pose 1): pair 0-2 spans it.
    ds = AriaDataset(f"{_adt_copy(tmp_path, new_graph)}?camera=slam-left")
    assert _pairs(ds, 2) == [] and ds.skipped["test"] == {"not_covered": 0, "sensor_gap": 1}
    assert [p.pair_id for p in _pairs(AriaDataset(f"{ADT}?camera=slam-left"), 2)] == ["adt-sample:000000-000002"]


@needs_samples
def test_truth_trajectory_without_one_and_a_bad_trajectory_are_clear_errors(tmp_path):
    with pytest.raises(HmbenchError, match="truth=trajectory, but no MPS trajectory sits beside it"):
        AriaDataset(f"{AEA}?truth=trajectory")
    vrs = _adt_copy(tmp_path, lambda table: table.pop("qw_world_device"))
    with pytest.raises(HmbenchError, match="missing column.*qw_world_device"):
        AriaDataset(str(vrs))
    with pytest.raises(HmbenchError, match="trajectory not found"):
        AriaDataset(f"{ADT}?trajectory={tmp_path / 'none.csv'}")
