"""The ``telemetry`` adapter: Gyroflow's telemetry-parser as the reader, checked against ``gopro``.

On the shared HERO5 clip both adapters read the same gyro (the parser's and hmbench's own
GPMF reader), so their truths must agree. Faults: a video the parser cannot read, footage
that is stabilised without an image orientation, a file with no gyro. Tests skip when
telemetry-parser or the clip is absent.
"""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import numpy as np
import pytest

from hmbench.errors import HmbenchError
from tests.test_gopro import SAMPLE

needs_parser = pytest.mark.skipif(importlib.util.find_spec("telemetry_parser") is None,
                                  reason="telemetry-parser is not installed")
needs_clip = pytest.mark.skipif(not SAMPLE.is_file(), reason=f"{SAMPLE} not present")


@needs_parser
@needs_clip
@pytest.mark.parametrize("step", [5, 1])
def test_truth_on_the_hero5_clip_matches_the_gopro_adapter(step):
    from hmbench_datasets.gopro.dataset import GoProDataset
    from hmbench_datasets.recording.recording import plan_pairs
    from hmbench_datasets.telemetry.dataset import TelemetryDataset

    ours = TelemetryDataset(str(SAMPLE)).recordings[0]
    theirs = GoProDataset(str(SAMPLE)).recordings[0]
    a, b = plan_pairs(ours, step, 1), plan_pairs(theirs, step, 1)
    common = np.intersect1d(a.i0, b.i0)
    assert common.size > 300
    ta, tb = a.truth_deg_s[np.isin(a.i0, common)], b.truth_deg_s[np.isin(b.i0, common)]
    assert np.corrcoef(ta, tb)[0, 1] >= 0.99
    wa, wb = a.omega_rad_s[np.isin(a.i0, common)], b.omega_rad_s[np.isin(b.i0, common)]
    assert np.corrcoef(wa[:, 1], wb[:, 1])[0, 1] >= 0.99  # the axis the clip turns about: the same sign
    info = ours.describe()
    assert info["camera_model"] == "GoPro HERO5 Black" and info["truth"] == "gyro"
    assert info["axes_from"].startswith("GoPro channels ZXY") and info["lens_profile"].startswith("GoPro_HERO5 Black")


@needs_parser
def test_a_video_the_parser_cannot_read(tmp_path):
    from hmbench_datasets.telemetry.dataset import TelemetryDataset

    junk = tmp_path / "clip.mp4"
    junk.write_bytes(b"not a video at all" * 10)
    with pytest.raises(HmbenchError, match=r"clip\.mp4: telemetry-parser cannot read its format") as info:
        TelemetryDataset(str(junk))
    assert "re-copy" in info.value.hint
    assert TelemetryDataset.opens(junk) == 0


@needs_parser
@needs_clip
def test_a_video_cut_before_its_telemetry(tmp_path):
    from hmbench_datasets.telemetry.dataset import TelemetryDataset

    cut = tmp_path / "cut.mp4"
    cut.write_bytes(SAMPLE.read_bytes()[:100_000])
    with pytest.raises(HmbenchError, match=r"cut\.mp4: telemetry-parser cannot read its IMU data"):
        TelemetryDataset(str(cut))


@needs_parser
@needs_clip
def test_a_gopro_file_is_gopros_for_predict_but_readable_by_name():
    from hmbench_datasets.telemetry.dataset import TelemetryDataset

    assert TelemetryDataset.opens(SAMPLE) == 0  # gopro answers 2 for it; no tie
    assert TelemetryDataset(f"{SAMPLE}?axes=x,y,z").config()["recordings"][0]["axes_from"] == "axes=x,y,z"


def _parsed(path: Path, default: dict, groups: dict | None = None):
    from hmbench_datasets.telemetry.library import Parsed

    t = np.arange(400) / 200.0
    gyro = np.zeros((400, 3))
    gyro[:, 1] = 30.0
    return Parsed(path, "GoPro", "HERO9 Black", t, gyro, [{"Default": default, **(groups or {})}])


@needs_parser
@needs_clip
def test_stabilised_footage_without_an_image_orientation_is_refused(tmp_path, monkeypatch):
    from hmbench_datasets.telemetry import dataset

    clip = tmp_path / "hs.mp4"
    shutil.copy(SAMPLE, clip)
    monkeypatch.setattr(dataset, "parse", lambda path: _parsed(path, {"0x45495341": "HS High"}))
    with pytest.raises(HmbenchError, match=r"hs\.mp4: the footage is electronically stabilised .*'HS High'") as info:
        dataset.TelemetryDataset(str(clip))
    assert "truth=gyro" in info.value.hint
    rec = dataset.TelemetryDataset(f"{clip}?truth=gyro").recordings[0]  # the body's motion, on request
    assert rec.info["truth"] == "gyro (truth=gyro)" and "HS High" in rec.info["stabilised"]


@needs_parser
@needs_clip
def test_stabilised_footage_takes_the_image_orientation(tmp_path, monkeypatch):
    from hmbench_datasets.telemetry import dataset

    clip = tmp_path / "hs.mp4"
    shutil.copy(SAMPLE, clip)
    t_ms = np.arange(0, 12000, 1000 / 29.97)
    half = np.radians(10.0) * t_ms / 1000 / 2  # the image turns at 10 deg/s about the parser's y
    quats = [{"t": float(t), "v": {"w": float(np.cos(h)), "x": 0.0, "y": float(np.sin(h)), "z": 0.0}}
             for t, h in zip(t_ms, half)]
    monkeypatch.setattr(dataset, "parse", lambda path: _parsed(
        path, {"0x45495341": "Y"}, {"Gyroscope": {"Orientation": "XYZ"}, "Quaternion": {"Data": quats}}))
    ds = dataset.TelemetryDataset(str(clip))
    rec = ds.recordings[0]
    assert rec.track.source == "telemetry-image-orientation" and rec.info["axes_from"].startswith("Gyroflow's frame")
    from hmbench.protocol import Protocol

    truth = [p.truth for p in ds.pairs("test", Protocol(frame_step=5, width=32, height=18), limit=20)]
    np.testing.assert_allclose(truth, 10.0, rtol=1e-3)  # the image's 10 deg/s, not the gyro's 30


@needs_parser
def test_gyroflows_frame_maps_to_camera_axes():
    from hmbench_datasets.telemetry.motion import GYROFLOW_TO_CAMERA

    # Gyroflow: x right, y up, z backward; camera: x right, y down, z forward (a proper rotation).
    np.testing.assert_array_equal(GYROFLOW_TO_CAMERA @ [0, 1.0, 0], [0, -1.0, 0])
    assert np.linalg.det(GYROFLOW_TO_CAMERA) == pytest.approx(1.0)
