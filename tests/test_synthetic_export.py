"""Export to the recording format (round trip) and the inspection pictures."""

import csv
import json

import cv2
import numpy as np
import pytest

from hmbench import geometry
from hmbench.errors import HmbenchError
from hmbench.protocol import PAPER
from hmbench_datasets.synthetic.dataset import SyntheticDataset
from hmbench_datasets.synthetic.export import export_recording, flow_file_name
from hmbench_datasets.synthetic.inspect import write_montage, write_speed_histogram


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_export_round_trips(tmp_path):
    ds = SyntheticDataset("lab:test_pairs=40")
    out = export_recording(ds, "test", tmp_path / "rec", PAPER, limit=10)
    pairs = list(ds.pairs("test", PAPER, limit=10))
    assert out == tmp_path / "rec"
    manifest = json.loads((out / "recording.json").read_text())
    camera = json.loads((out / "camera.json").read_text())
    assert manifest["frames"] == {"dir": "frames", "times": "frames.csv"}
    assert manifest["orientation"] == {"file": "orientation.csv"} and manifest["time_offset_s"] == 0.0
    assert manifest["camera"] == camera
    cam = pairs[0].camera
    assert camera == {"width": 128, "height": 128, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy}

    frames = _rows(out / "frames.csv")
    assert len(frames) == 15 and frames[0]["file"] == "000000.png"
    image = cv2.cvtColor(cv2.imread(str(out / "frames" / frames[7]["file"])), cv2.COLOR_BGR2RGB)
    assert np.array_equal(image, pairs[7].first)
    assert [float(r["t_s"]) for r in frames] == pytest.approx([k / 30 for k in range(15)])

    orientation = _rows(out / "orientation.csv")
    assert len(orientation) == 15
    R = [geometry.quat_to_matrix(np.array([float(r[k]) for k in ("qw", "qx", "qy", "qz")])) for r in orientation]
    truth = _rows(out / "truth.csv")
    assert [r["pair_id"] for r in truth] == [p.pair_id for p in pairs]
    for row, pair in zip(truth, pairs):
        i0 = round(float(row["t0_s"]) * 30)
        i1 = round(float(row["t1_s"]) * 30)
        recomputed = np.degrees(geometry.rotation_angle(R[i0].T @ R[i1])) / pair.dt
        assert float(row["truth_deg_s"]) == pytest.approx(pair.truth, abs=1e-6)
        assert recomputed == pytest.approx(pair.truth, abs=1e-4)
        flow = np.load(out / "flow" / flow_file_name(pair.pair_id))
        assert flow.dtype == np.float32 and np.array_equal(flow, pair.truth_extra["flow"])
    assert [p.name for p in tmp_path.iterdir()] == ["rec"]  # no staging folder left beside it


def test_export_of_several_sequences_writes_one_recording_each(tmp_path):
    ds = SyntheticDataset("lab:train_pairs=30")
    out = export_recording(ds, "train", tmp_path / "train", PAPER, limit=15)
    assert sorted(p.name for p in out.iterdir()) == ["s0", "s1"]
    assert len(_rows(out / "s0" / "truth.csv")) == 10 and len(_rows(out / "s1" / "truth.csv")) == 5
    assert (out / "s1" / "recording.json").exists()


def test_export_refuses_a_folder_in_use_and_leaves_nothing_on_failure(tmp_path, monkeypatch):
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("x")
    with pytest.raises(HmbenchError, match="not empty"):
        export_recording(SyntheticDataset("lab:test_pairs=20"), "test", busy, PAPER, limit=3)

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "save", broken)
    with pytest.raises(RuntimeError):
        export_recording(SyntheticDataset("lab:test_pairs=20"), "test", tmp_path / "new", PAPER, limit=3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["busy"]  # neither the export nor its staging folder


def test_montage_and_histogram_are_pngs(tmp_path):
    ds = SyntheticDataset("lab:test_pairs=300")
    montage = write_montage(ds, "test", tmp_path / "m.png", PAPER, n_pairs=3)
    histogram = write_speed_histogram(ds, "test", tmp_path / "h.png", PAPER)
    for path in (montage, histogram):
        image = cv2.imread(str(path))
        assert image is not None and image.shape[0] > 200 and image.shape[1] > 300
