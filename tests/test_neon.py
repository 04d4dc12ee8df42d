"""The ``neon`` adapter on the real Neon sample in ``../shared/data/neon/`` (part 1 of a recording).

144 scene frames at 1600x1200, IMU at about 110 Hz over three parts (only part 1 has its video).
Truth is checked against an integration of the raw IMU packets that shares no code with the
adapter (a protobuf decoder and a rotation-matrix integrator written here), and its axes
against the video. Tests skip when the sample or pupil-labs-neon-recording is absent.
"""

from __future__ import annotations

import importlib.util
import logging
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT.parent / "shared" / "data" / "neon" / "multi-part-ps1"
SCENE_TIME = "Neon Scene Camera v1 ps1.time"

needs_sample = pytest.mark.skipif(
    not (SAMPLE / "info.json").is_file() or importlib.util.find_spec("pupil_labs") is None
    or importlib.util.find_spec("pupil_labs.neon_recording") is None,
    reason=f"the Neon sample in {SAMPLE} or pupil-labs-neon-recording is not present")


# -- an integration of the raw packets, independent of the adapter and the library ----------

def _varint(b: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        c = b[i]
        i += 1
        value |= (c & 0x7F) << shift
        shift += 7
        if c < 0x80:
            return value, i


def _message(b: bytes) -> dict[int, object]:
    out, i = {}, 0
    while i < len(b):
        key, i = _varint(b, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(b, i)
        elif wire == 5:
            value, i = b[i:i + 4], i + 4
        elif wire == 1:
            value, i = b[i:i + 8], i + 8
        else:
            n, i = _varint(b, i)
            value, i = b[i:i + n], i + n
        out[field] = value
    return out


def raw_gyro(path: Path) -> np.ndarray:
    """(K, 4): the packets' own tsNs and gyro x, y, z (deg/s) of an ``extimu`` file."""
    data, i, rows = path.read_bytes(), 0, []
    while i + 2 <= len(data):
        n = int.from_bytes(data[i:i + 2], "little")
        packet = _message(data[i + 2:i + 2 + n])
        i += 2 + n
        gyro = _message(packet.get(3, b""))
        rows.append((packet[1], *[struct.unpack("<f", gyro[k])[0] if k in gyro else 0.0 for k in (1, 2, 3)]))
    return np.array(rows, dtype=np.float64)


def _rodrigues(r: np.ndarray) -> np.ndarray:
    theta = np.linalg.norm(r)
    if theta < 1e-15:
        return np.eye(3)
    k = r / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def turned_deg(t_ns: np.ndarray, w_deg_s: np.ndarray, a_ns: int, b_ns: int, step_ns: int = 100_000) -> float:
    """The angle the gyro turns from ``a_ns`` to ``b_ns``: rates interpolated linearly, 0.1 ms steps."""
    grid = np.append(np.arange(a_ns, b_ns, step_ns, dtype=np.float64), float(b_ns))
    w = np.stack([np.interp(grid, t_ns, w_deg_s[:, k]) for k in range(3)], axis=1)
    R = np.eye(3)
    for j in range(grid.size - 1):
        R = R @ _rodrigues(np.radians(0.5 * (w[j] + w[j + 1])) * (grid[j + 1] - grid[j]) * 1e-9)
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module")
def sample():
    from hmbench_datasets.neon.dataset import NeonDataset

    return NeonDataset(str(SAMPLE))


@needs_sample
@pytest.mark.parametrize("step", [5, 1])
def test_truth_agrees_with_an_independent_integration_of_the_raw_packets(sample, step):
    from hmbench_datasets.recording.recording import plan_pairs

    packets = np.concatenate([raw_gyro(p) for p in sorted(SAMPLE.glob("extimu ps*.raw"))])
    scene_ns = np.fromfile(SAMPLE / SCENE_TIME, "<i8")
    plan = plan_pairs(sample.recordings[0], step, 1)
    assert plan.n > 100
    ours = plan.truth_deg_s * (plan.t1_s - plan.t0_s)
    theirs = np.array([turned_deg(packets[:, 0], packets[:, 1:], scene_ns[i], scene_ns[j])
                       for i, j in zip(plan.i0, plan.i1)])
    assert np.all(np.abs(ours - theirs) <= 0.03 * theirs)  # every pair within 3 %


@needs_sample
def test_pairs_ids_camera_and_what_the_results_record(sample, caplog):
    recordings = sample.recordings
    assert [r.name for r in recordings] == ["multi-part-ps1"]  # parts 2 and 3 have no video
    pairs = list(sample.pairs("test", Protocol(frame_step=5, width=64, height=48)))
    assert len(pairs) == 136 and pairs[0].pair_id == "multi-part-ps1:000003-000008"  # the IMU starts 57 ms late
    assert pairs[0].first.shape == (48, 64, 3) and pairs[0].meta["truth_source"] == "neon-gyro"
    camera = pairs[0].camera  # the calibration's own matrix, scaled with the frames
    assert camera.fx == pytest.approx(889.71 * 64 / 1600, rel=1e-3) and camera.cy == pytest.approx(
        (612.89 + 0.5) * 48 / 1200 - 0.5, rel=1e-3)
    rec = sample.config()["recordings"][0]
    assert rec["undistorted"] and rec["distortion_model"] == "standard" and len(rec["distortion_coeffs"]) == 8
    assert rec["imu_mount_deg"] == 102.0 and len(rec["imu_files"]) == 3 and rec["pinhole_valid_fraction"] > 0.99
    from hmbench_datasets.neon.dataset import NeonDataset

    with caplog.at_level(logging.WARNING, logger="hmbench.datasets"):
        NeonDataset(str(SAMPLE))
    assert sum("no scene video" in r.getMessage() for r in caplog.records) == 2


@needs_sample
@pytest.mark.slow
def test_kornia_rotation_follows_the_truth_and_its_axes(sample):
    """MAE <= 0.3 degrees per Δt, and each axis of its signed angular velocity follows the gyro's."""
    from hmbench_estimators.kornia_rotation import KorniaRotationEstimator

    estimator = KorniaRotationEstimator()
    pairs = list(sample.pairs("test", Protocol(frame_step=5)))
    omega = estimator.estimate_angular_velocity_batch([p.blind() for p in pairs])
    speed = np.degrees(np.linalg.norm(omega, axis=1))
    truth = np.array([p.truth for p in pairs])
    dt = np.array([p.dt for p in pairs])
    assert np.mean(np.abs(np.nan_to_num(np.asarray(speed)) - truth) * dt) <= 0.3
    assert np.mean(truth * dt) > 1.0  # a still answer (zero) would miss by more than three times that
    w_true = np.array([p.angular_velocity for p in pairs])
    w_pred = omega
    ok = np.all(np.isfinite(w_pred), axis=1)
    for axis in range(3):  # a wrong mounting sign or axis would turn one of these negative or flat
        assert np.corrcoef(w_true[ok, axis], w_pred[ok, axis])[0, 1] > 0.9


def test_predict_opens_a_neon_folder_and_nothing_else(tmp_path):
    from hmbench_datasets.neon.dataset import NeonDataset

    (tmp_path / "info.json").write_text("{}")
    assert NeonDataset.opens(tmp_path) == 0  # info.json alone is not a Neon folder
    (tmp_path / "extimu ps1.raw").write_bytes(b"")
    assert NeonDataset.opens(tmp_path) == 2 and NeonDataset.opens(tmp_path / "info.json") == 0


# -- bad input: each one error naming the file ------------------------------------------------

@pytest.fixture
def copy(tmp_path):
    if not (SAMPLE / "info.json").is_file():
        pytest.skip(f"{SAMPLE} not present")
    target = tmp_path / "rec"
    shutil.copytree(SAMPLE, target)
    for p in target.iterdir():
        p.chmod(0o644)
    return target


def _fails(folder: Path, *words: str) -> str:
    from hmbench_datasets.neon.dataset import NeonDataset

    with pytest.raises(HmbenchError) as info:
        NeonDataset(str(folder))
    message = str(info.value)
    assert all(w in message for w in words), message
    assert info.value.hint
    return message


@needs_sample
@pytest.mark.parametrize("name", ["extimu ps1.time", "extimu ps1.raw"])
def test_a_missing_imu_file(copy, name):
    (copy / name).unlink()
    _fails(copy, name, "not found")


@needs_sample
def test_a_cut_imu_file(copy):
    raw = copy / "extimu ps2.raw"
    raw.write_bytes(raw.read_bytes()[:-7])
    _fails(copy, "extimu ps2.raw", "cut short")


@needs_sample
def test_imu_packets_and_times_that_do_not_pair_up(copy):
    time = copy / "extimu ps1.time"
    time.write_bytes(time.read_bytes()[:-16])
    _fails(copy, "extimu ps1.raw", "timestamps")


@needs_sample
@pytest.mark.parametrize("name", [SCENE_TIME, "extimu ps3.time"])
def test_a_cut_or_backward_time_file(copy, name):
    path = copy / name
    path.write_bytes(path.read_bytes()[:-3])
    _fails(copy, name, "8-byte")
    t = np.fromfile(SAMPLE / name, "<i8")
    t[5] = t[0] - 1
    t.tofile(path)
    _fails(copy, name, "backwards")


@needs_sample
def test_a_missing_scene_time_file(copy):
    (copy / SCENE_TIME).unlink()
    _fails(copy, SCENE_TIME, "not found")


@needs_sample
def test_a_missing_or_corrupt_calibration(copy):
    calibration = copy / "calibration.bin"
    data = calibration.read_bytes()
    calibration.unlink()
    _fails(copy, "calibration.bin", "not found")
    calibration.write_bytes(data[:100])
    _fails(copy, "calibration.bin", "calibration")
    bad = bytearray(data)
    bad[7:15] = struct.pack("<d", float("nan"))  # fx
    calibration.write_bytes(bytes(bad))
    _fails(copy, "calibration.bin", "does not hold a camera")


@needs_sample
def test_no_scene_video_at_all(copy):
    (copy / "Neon Scene Camera v1 ps1.mp4").unlink()
    _fails(copy, "no scene video")


def test_a_folder_that_is_not_neon(tmp_path):
    from hmbench_datasets.neon.dataset import NeonDataset

    if importlib.util.find_spec("pupil_labs") is None:
        pytest.skip("pupil-labs-neon-recording is not installed")
    with pytest.raises(HmbenchError, match="no Neon recording folder"):
        NeonDataset(str(tmp_path))


@needs_sample
def test_sync_reports_a_neon_folder_and_refuses_to_write_into_it():
    from click.testing import CliRunner

    from hmbench.cli import main

    result = CliRunner().invoke(main, ["sync", str(SAMPLE), "--write"])
    assert result.exit_code == 2 and "keeps its clock and its calibration in its own files" in result.output
