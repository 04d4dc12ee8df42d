"""Focal length from a recording's own gyro (``hmbench sync --fit-camera``): synthetic exports
with a known camera, the refusals, and what --write stores."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from hmbench.cli import main
from hmbench.protocol import Protocol
from hmbench_datasets.recording.camera_fit import FITTED_SOURCE, fit_focal_length
from hmbench_datasets.recording.dataset import RecordingDataset
from hmbench_datasets.recording.recording import load_recording
from hmbench_datasets.synthetic.dataset import SyntheticDataset
from hmbench_datasets.synthetic.export import export_recording

HEAD_PIVOT_M = (0.0, 0.10, -0.09)  # kornia-rotation's default: the neck 10 cm below, 9 cm behind


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """Recordings of the textured synthetic room, by name: a camera turning about its centre
    at 70 and 100 degrees, and a head camera turning about the neck (with parallax)."""
    root = tmp_path_factory.mktemp("exports")
    specs = {"centre-70": ("textured:hands=0:effects=0:translation=0", Protocol(width=192, height=144), 200),
             "centre-100": ("textured:hands=0:effects=0:translation=0:fov_deg=100", Protocol(width=192, height=144),
                            200),
             "head-70": ("textured:hands=0:effects=0", Protocol(width=256, height=192), 300)}
    for name, (preset, protocol, limit) in specs.items():
        export_recording(SyntheticDataset(preset), "test", root / name, protocol, limit=limit)
    return root


def _unknown_camera(path):
    rec = load_recording(path / "recording.json")
    truth, rec.camera = rec.camera, None
    return rec, truth


@pytest.mark.parametrize("name,pivot_m", [("centre-70", None), ("centre-100", None), ("head-70", HEAD_PIVOT_M)])
def test_the_focal_length_of_a_synthetic_export_is_found_within_2_percent(exports, name, pivot_m):
    rec, truth = _unknown_camera(exports / name)
    fit = fit_focal_length(rec, width=rec.frames.size[0], pivot_m=pivot_m)
    assert fit.verdict == "good" and fit.pairs >= 20
    assert fit.camera.fx == pytest.approx(truth.fx, rel=0.02), (fit.hfov_deg, truth.hfov_deg)
    assert (fit.camera.width, fit.camera.height) == (truth.width, truth.height)


def test_the_head_model_matters_when_the_camera_turns_about_the_neck(exports):
    """Read as pure rotation, the parallax of a camera 13 cm from its pivot inflates the focal length."""
    rec, truth = _unknown_camera(exports / "head-70")
    plain = fit_focal_length(rec, width=rec.frames.size[0])
    head = fit_focal_length(rec, width=rec.frames.size[0], pivot_m=HEAD_PIVOT_M)
    assert abs(head.camera.fx / truth.fx - 1) < abs(plain.camera.fx / truth.fx - 1)


class _Track:
    """A recording's track with its rotations replaced (segments and times kept)."""

    def __init__(self, track, rotvec):
        self.track, self.rotvec = track, np.asarray(rotvec, float)

    def segment(self, t):
        return self.track.segment(t)

    def relative_rotvec(self, a, b):
        return np.tile(self.rotvec, (len(a), 1))


@pytest.mark.parametrize("rotvec,verdict", [((0.0, 0.0, 0.0), "too little motion"),
                                            ((0.001, 0.0, 0.05), "mostly roll")])
def test_motion_that_cannot_fix_the_focal_length_gives_no_estimate(exports, rotvec, verdict):
    rec, _ = _unknown_camera(exports / "centre-70")
    rec.track = _Track(rec.track, rotvec)
    fit = fit_focal_length(rec, width=96, duration_s=2.0)
    assert fit.verdict == verdict and fit.camera is None and np.isnan(fit.hfov_deg)


def test_sync_fit_camera_write_stores_camera_json_and_the_recording_uses_it(exports, tmp_path):
    import shutil

    rec_dir = tmp_path / "rec"
    shutil.copytree(exports / "centre-100", rec_dir)
    truth = json.loads((rec_dir / "camera.json").read_text())
    (rec_dir / "camera.json").unlink()
    manifest = json.loads((rec_dir / "recording.json").read_text())
    manifest.pop("camera", None)
    (rec_dir / "recording.json").write_text(json.dumps(manifest))
    result = CliRunner().invoke(main, ["sync", str(rec_dir), "--fit-camera", "--pivot", "none", "--write", "--json"])
    assert result.exit_code == 0, result.output
    row = json.loads(result.stdout)[0]
    assert row["camera"]["verdict"] == "good" and row["camera"]["written"].endswith("camera.json")
    written = json.loads((rec_dir / "camera.json").read_text())
    assert written["source"].startswith(FITTED_SOURCE)
    assert written["fx"] == pytest.approx(truth["fx"], rel=0.02)
    assert json.loads((rec_dir / "recording.json").read_text())["camera"] == "camera.json"
    recording = RecordingDataset(str(rec_dir)).recordings[0]
    assert recording.camera.fx == pytest.approx(written["fx"])
    assert recording.info["intrinsics"] == "fitted"  # what run.json then records for the dataset


def test_sync_fit_camera_on_the_hero5_clip_writes_its_camera_json_and_the_gopro_adapter_uses_it(tmp_path):
    import shutil

    from hmbench_datasets.gopro.dataset import GoProDataset
    from tests.test_gopro import SAMPLE

    if not SAMPLE.is_file():
        pytest.skip(f"{SAMPLE} not present")
    clip = tmp_path / "karma.mp4"
    shutil.copy(SAMPLE, clip)
    before = GoProDataset(str(clip)).recordings[0]
    assert before.info["intrinsics"] == "lens profile"  # the clip's Medium lens, from Gyroflow's database
    result = CliRunner().invoke(main, ["sync", str(clip), "--fit-camera", "--pivot", "none", "--write", "--json"])
    assert result.exit_code == 0, result.output
    row = json.loads(result.stdout)[0]["camera"]
    assert row["written"] == str(clip.with_suffix(".camera.json")) and row["frames_px"] == [854, 480]
    written = json.loads(clip.with_suffix(".camera.json").read_text())
    assert written["lens_profile"] == before.info["lens_profile_source"].removeprefix("lens_profiles/").removesuffix(".json")
    after = GoProDataset(str(clip)).recordings[0]
    # The fit is of the undistorted frames, and the adapter undistorts them again before using it.
    assert after.info["intrinsics"] == "fitted" and after.info["lens_profile"] == before.info["lens_profile"]
    # The gyro's fit and the profile's pinhole describe the same lens (554 and 552 px here).
    assert after.camera.fx == pytest.approx(before.camera.fx, rel=0.1)
