"""The ``recording`` adapter: every format path, splits, and exact truth on hand-made recordings.

Recordings are built in temporary directories: frames rendered from a textured canvas by a
known camera rotation (so optical flow sees the same motion as the sensor), written as PNGs
or an mp4v video, with gyro or orientation CSVs sampled from the same trajectory.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from hmbench import geometry
from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from hmbench_datasets.recording.dataset import RecordingDataset
from hmbench_datasets.recording.recording import load_recording, plan_pairs

W, H, F, FPS = 96, 72, 80.0, 30.0
CAMERA = {"width": W, "height": H, "fx": F, "fy": F, "cx": (W - 1) / 2, "cy": (H - 1) / 2}
PROTOCOL = Protocol(frame_step=5, width=48, height=36)


# -- building recordings ----------------------------------------------------------------

def rotvec_at(t: np.ndarray) -> np.ndarray:
    """(..., 3) the test trajectory: camera-to-world orientation as a rotation vector, rad."""
    t = np.asarray(t, dtype=float)[..., None]
    return np.concatenate([0.10 * np.sin(2.1 * t), 0.18 * np.sin(1.3 * t + 0.4), 0.06 * np.sin(3.0 * t)], axis=-1)


def orientation_at(t: float) -> np.ndarray:
    return geometry.rotvec_to_matrix(rotvec_at(t))


def body_rate(t: np.ndarray, h: float = 1e-4) -> np.ndarray:
    """(K, 3) angular velocity in the camera frame (what a head-mounted gyro reads), rad/s."""
    return np.stack([geometry.matrix_to_rotvec(orientation_at(x - h / 2).T @ orientation_at(x + h / 2)) / h for x in t])


def expected_truth(t0: float, t1: float) -> float:
    """deg/s: the angle of R(t0)^T R(t1) over dt (the definition in hmbench.pair)."""
    return float(np.degrees(geometry.rotation_angle(orientation_at(t0).T @ orientation_at(t1))) / (t1 - t0))


def texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    coarse = cv2.resize(rng.random((h // 6, w // 6, 3)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    fine = rng.random((h, w, 3)).astype(np.float32)
    return np.clip((0.7 * coarse + 0.3 * fine) * 255, 0, 255).astype(np.uint8)


_CANVAS = texture(3 * H, 3 * W)


def render(R: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 BGR view of the canvas by a camera with orientation R (camera-to-world)."""
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
    Kc = np.array([[F, 0, (3 * W - 1) / 2], [0, F, (3 * H - 1) / 2], [0, 0, 1]])
    return cv2.warpPerspective(_CANVAS, K @ R.T @ np.linalg.inv(Kc), (W, H), flags=cv2.INTER_LINEAR)


def frame_times(n: int) -> np.ndarray:
    return np.arange(n) / FPS


def write_csv(path: Path, header: str, rows) -> None:
    path.write_text(header + "\n" + "\n".join(",".join(f"{v:.9g}" if isinstance(v, float) else str(v) for v in r)
                                              for r in rows) + "\n")


def write_gyro(path: Path, t_sensor: np.ndarray, t_video: np.ndarray) -> None:
    w = body_rate(t_video)
    write_csv(path, "t_s,wx_rad_s,wy_rad_s,wz_rad_s", [(float(a), *map(float, b)) for a, b in zip(t_sensor, w)])


def write_orientation(path: Path, t_sensor: np.ndarray, t_video: np.ndarray) -> None:
    rows = []
    for a, b in zip(t_sensor, t_video):
        q = geometry.matrix_to_quat(orientation_at(b))
        rows.append((float(a), *map(float, q)))
    write_csv(path, "t_s,qw,qx,qy,qz", rows)


def make_recording(root: Path, *, n: int = 24, kind: str = "frames", sensor: str = "gyro", offset_s: float = 0.0,
                   rate_hz: float = 400.0, sensor_span: tuple[float, float] | None = None,
                   manifest_extra: dict | None = None, camera: bool = True) -> Path:
    """Write a recording directory; returns it. Sensor times are ``t_video + offset_s``."""
    root.mkdir(parents=True, exist_ok=True)
    t = frame_times(n)
    manifest: dict = {}
    if kind == "frames":
        (root / "frames").mkdir(exist_ok=True)
        for i, ti in enumerate(t):
            cv2.imwrite(str(root / "frames" / f"{i:05d}.png"), render(orientation_at(ti)))
        write_csv(root / "frames.csv", "t_s,file", [(float(ti), f"{i:05d}.png") for i, ti in enumerate(t)])
        manifest["frames"] = {"dir": "frames", "times": "frames.csv"}
    else:
        writer = cv2.VideoWriter(str(root / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (W, H))
        assert writer.isOpened()
        for ti in t:
            writer.write(render(orientation_at(ti)))
        writer.release()
        manifest["video"] = "video.mp4"
    lo, hi = sensor_span or (-0.05, t[-1] + 0.05)
    ts_video = np.arange(lo, hi, 1.0 / rate_hz)
    if sensor in ("gyro", "both"):
        write_gyro(root / "gyro.csv", ts_video + offset_s, ts_video)
        manifest["gyro"] = {"file": "gyro.csv"}
    if sensor in ("orientation", "both"):
        write_orientation(root / "orientation.csv", ts_video + offset_s, ts_video)
        manifest["orientation"] = {"file": "orientation.csv"}
    if camera:
        manifest["camera"] = CAMERA
    if offset_s:
        manifest["time_offset_s"] = offset_s
    manifest.update(manifest_extra or {})
    (root / "recording.json").write_text(json.dumps(manifest, indent=2))
    return root


def check_truth(pairs, tol_deg_per_dt: float) -> None:
    assert pairs
    for p in pairs:
        exp = expected_truth(p.meta["t0_s"], p.meta["t1_s"])
        assert abs(p.truth - exp) * p.dt < tol_deg_per_dt, (p.pair_id, p.truth, exp)


# -- format paths -----------------------------------------------------------------------

def test_frames_with_gyro_give_exact_truth_axes_and_scaled_camera(tmp_path):
    rec = make_recording(tmp_path / "r")
    ds = RecordingDataset(str(rec))
    assert ds.count("test", PROTOCOL) == 24 - 5
    pairs = list(ds.pairs("test", PROTOCOL))
    assert len(pairs) == 19
    check_truth(pairs, 0.01)
    p = pairs[3]
    assert p.first.shape == (36, 48, 3) and p.first.dtype == np.uint8
    assert p.dt == pytest.approx(5 / FPS)
    assert p.camera.width == 48 and p.camera.fx == pytest.approx(F / 2)
    rel = orientation_at(p.meta["t0_s"]).T @ orientation_at(p.meta["t1_s"])
    np.testing.assert_allclose(p.angular_velocity, geometry.matrix_to_rotvec(rel) / p.dt, atol=2e-3)
    assert p.meta["frame0"] == 3 and p.meta["frame1"] == 8 and p.meta["truth_source"] == "gyro"
    assert p.pair_id == "r:000003-000008"
    assert ds.provides == {"camera", "angular_velocity", "clip"}
    assert ds.skipped["test"] == {"not_covered": 0, "sensor_gap": 0}
    # Frames arrive in RGB: the first frame is the rendered (BGR) image, converted and resized.
    expected = cv2.cvtColor(cv2.resize(render(orientation_at(0.0)), (48, 36), interpolation=cv2.INTER_AREA),
                            cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(pairs[0].first, expected)


def test_frames_with_orientation_are_interpolated_by_slerp(tmp_path):
    rec = make_recording(tmp_path / "r", sensor="orientation", rate_hz=120.0)
    pairs = list(RecordingDataset(str(rec)).pairs("test", PROTOCOL))
    check_truth(pairs, 0.01)
    assert pairs[0].meta["truth_source"] == "orientation"


def test_gyro_is_preferred_unless_the_manifest_says_otherwise(tmp_path):
    rec = make_recording(tmp_path / "r", sensor="both", manifest_extra={"truth_source": "orientation"})
    assert load_recording(rec / "recording.json").track.source == "orientation"
    rec2 = make_recording(tmp_path / "r2", sensor="both")
    assert load_recording(rec2 / "recording.json").track.source == "gyro"


def test_video_with_gyro_streams_frames_with_container_times(tmp_path):
    rec = make_recording(tmp_path / "r", kind="video", n=30)
    ds = RecordingDataset(str(rec))
    r = ds.recordings[0]
    np.testing.assert_allclose(r.frames.times_s, frame_times(30), atol=1e-6)
    assert r.frames.info()["timing"] == "MP4 sample table"
    pairs = list(ds.pairs("test", PROTOCOL))
    assert len(pairs) == 25
    check_truth(pairs, 0.01)
    # The decoded frame is the one written at that index (mp4v is lossy: compare loosely).
    for p in (pairs[0], pairs[20]):
        want = cv2.cvtColor(cv2.resize(render(orientation_at(p.meta["t0_s"])), (48, 36),
                                       interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
        other = cv2.cvtColor(cv2.resize(render(orientation_at(p.meta["t0_s"] + 0.4)), (48, 36),
                                        interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
        err = np.abs(p.first.astype(float) - want).mean()
        assert err < 12 and err < 0.6 * np.abs(p.first.astype(float) - other).mean()


def test_time_offset_shifts_sensor_time_to_video_time(tmp_path):
    rec = make_recording(tmp_path / "r", offset_s=0.5)
    pairs = list(RecordingDataset(str(rec)).pairs("test", PROTOCOL))
    check_truth(pairs, 0.01)
    # Without the offset the sensor covers other moments: the truth no longer matches.
    manifest = json.loads((rec / "recording.json").read_text())
    manifest["time_offset_s"] = 0.0
    (rec / "recording.json").write_text(json.dumps(manifest))
    wrong = RecordingDataset(str(rec))
    assert wrong.count("test", PROTOCOL) < 19  # partly outside the sensor's span now
    with pytest.raises(AssertionError):
        check_truth(list(wrong.pairs("test", PROTOCOL)), 0.01)


def test_pair_stride_and_limit(tmp_path):
    rec = make_recording(tmp_path / "r")
    ds = RecordingDataset(str(rec))
    strided = list(ds.pairs("test", Protocol(frame_step=2, width=48, height=36, pair_stride=3)))
    assert [p.meta["frame0"] for p in strided] == list(range(0, 22, 3))
    assert all(p.meta["frame1"] == p.meta["frame0"] + 2 for p in strided)
    assert ds.count("test", PROTOCOL, limit=4) == 4
    assert [p.pair_id for p in ds.pairs("test", PROTOCOL, limit=4)] == [p.pair_id for p in ds.pairs("test", PROTOCOL)][:4]


def test_camera_json_beside_the_manifest_and_no_camera(tmp_path):
    rec = make_recording(tmp_path / "r", camera=False)
    ds = RecordingDataset(str(rec))
    assert ds.provides == {"angular_velocity", "clip"}
    assert next(iter(ds.pairs("test", PROTOCOL))).camera is None
    (rec / "camera.json").write_text(json.dumps({"width": W, "height": H, "hfov_deg": 62.0}))
    cam = RecordingDataset(str(rec)).recordings[0].camera
    assert cam.hfov_deg == pytest.approx(62.0)


def test_fingerprint_is_stable_and_changes_with_the_data(tmp_path):
    rec = make_recording(tmp_path / "r")
    a, b = RecordingDataset(str(rec)), RecordingDataset(str(rec))
    assert a.fingerprint() == b.fingerprint()
    a.count("test", PROTOCOL)
    assert a.fingerprint() == b.fingerprint()  # counting does not change it
    write_csv(rec / "gyro.csv", "t_s,wx_rad_s,wy_rad_s,wz_rad_s", [(float(t), 0.0, 0.0, 0.0) for t in np.arange(-0.1, 1, 0.01)])
    assert RecordingDataset(str(rec)).fingerprint() != a.fingerprint()


# -- several recordings and splits ------------------------------------------------------

def _two_recordings(root: Path, split_a: str | None = "train") -> Path:
    make_recording(root / "p01" / "a", n=12, manifest_extra={"split": split_a} if split_a else None)
    make_recording(root / "p02" / "b", n=14)
    return root


def test_directory_of_recordings_with_manifest_splits(tmp_path):
    root = _two_recordings(tmp_path / "d")
    ds = RecordingDataset(str(root))
    assert [(r.name, r.split) for r in ds.recordings] == [("p01/a", "train"), ("p02/b", "test")]
    assert ds.splits == ("train", "test")
    assert ds.count("train", PROTOCOL) == 7 and ds.count("test", PROTOCOL) == 9
    train = list(ds.pairs("train", PROTOCOL))
    assert {p.meta["sequence"] for p in train} == {"p01/a"}
    check_truth(train, 0.01)


def test_split_options_override_the_manifests(tmp_path):
    root = _two_recordings(tmp_path / "d")
    ds = RecordingDataset(f"{root}?train=p02/*")
    assert [(r.name, r.split) for r in ds.recordings] == [("p01/a", "test"), ("p02/b", "train")]
    ds = RecordingDataset(f"{root}?test=p01/*+nothing*")
    assert [r.split for r in ds.recordings] == ["test", "train"]
    with pytest.raises(HmbenchError, match="both"):
        RecordingDataset(f"{root}?train=p0*&test=p01*")
    with pytest.raises(HmbenchError, match="unknown option"):
        RecordingDataset(f"{root}?trian=p01")


def test_train_fraction_splits_every_recording_in_time(tmp_path):
    root = _two_recordings(tmp_path / "d", split_a=None)
    ds = RecordingDataset(f"{root}?train_fraction=0.5")
    train, test = list(ds.pairs("train", PROTOCOL)), list(ds.pairs("test", PROTOCOL))
    assert train and test
    assert not {p.pair_id for p in train} & {p.pair_id for p in test}
    for rec in ds.recordings:
        t = rec.frames.times_s
        boundary = t[0] + 0.5 * (t[-1] - t[0])
        assert all(p.meta["t1_s"] <= boundary for p in train if p.meta["sequence"] == rec.name)
        assert all(p.meta["t0_s"] >= boundary for p in test if p.meta["sequence"] == rec.name)
    assert ds.skipped["test"]["split_boundary"] > 0
    with pytest.raises(HmbenchError, match="between 0 and 1"):
        RecordingDataset(f"{root}?train_fraction=2")


def test_no_train_split_fails_with_a_fix(tmp_path):
    ds = RecordingDataset(str(make_recording(tmp_path / "r")))
    assert ds.splits == ("test",)
    assert ds.count("train", PROTOCOL) == 0
    with pytest.raises(HmbenchError, match="no train recordings") as info:
        ds.pairs("train", PROTOCOL)
    assert "train_fraction" in info.value.hint and '"split": "train"' in info.value.hint


def test_runner_scores_a_recording_and_refuses_a_broken_one_before_the_run(tmp_path):
    from hmbench import plugins
    from hmbench.engine import runner

    good = make_recording(tmp_path / "good")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "recording.json").write_text("{}")
    datasets = plugins.dataset_registry()
    plan = runner.RunPlan(estimators=[plugins.estimator_registry().get("zero")],
                          datasets=[(datasets.get("recording"), str(bad)), (datasets.get("recording"), str(good))],
                          protocol=PROTOCOL, out_dir=tmp_path / "run")
    with pytest.raises(HmbenchError, match=f"--datasets recording:{bad}: .*exactly one of"):  # before the run
        runner.run(plan)
    assert not (tmp_path / "run").exists()
    status, results = runner.run(dataclasses.replace(plan, datasets=plan.datasets[1:]))
    assert [r.status for r in results] == ["ok"]
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    config = meta["datasets"][f"recording:{good}"]["config"]
    assert config["recordings"][0]["truth_source"] == "gyro"
    assert meta["datasets"][f"recording:{good}"]["test_pairs"] == 19


def test_plan_needs_no_decoding_and_long_gyro_integrates_without_drift(tmp_path):
    """Pairs, truth and counts come from timestamps; ten minutes of 400 Hz gyro integrate at once."""
    from hmbench_datasets.recording.rotations import track_from_gyro

    t = np.arange(0, 600, 1 / 400)
    track = track_from_gyro(t, np.tile([0.0, 0.5, 0.0], (t.size, 1)))
    rel = track.relative_rotvec(np.array([540.0]), np.array([540.5]))
    np.testing.assert_allclose(rel, [[0.0, 0.25, 0.0]], atol=1e-6)
    rec = load_recording(make_recording(tmp_path / "r") / "recording.json")
    plan = plan_pairs(rec, 5, 1)
    assert plan.n == 19 and plan.truth_deg_s.shape == (19,)
