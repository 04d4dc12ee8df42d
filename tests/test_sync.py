"""Clock alignment: the image's rotation from flow, the offset search, and ``hmbench sync``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from hmbench import geometry
from hmbench.cli import main
from hmbench.flow import dense_flow
from hmbench.pair import Camera
from hmbench_datasets.recording.recording import load_recording
from hmbench_datasets.recording.sync import estimate_offset, flow_rotation
from tests.test_recording import CAMERA, make_recording, orientation_at, render, write_csv


def _cv_rgb(bgr):
    return bgr[..., ::-1].copy()


def test_flow_rotation_recovers_the_camera_rotation_in_hmbench_convention():
    cam = Camera(**{k: CAMERA[k] for k in ("fx", "fy", "cx", "cy", "width", "height")})
    R0 = orientation_at(0.3)
    for rv in ([0.0, 0.03, 0.0], [0.02, 0.0, 0.0], [0.0, 0.0, 0.04], [0.01, -0.02, 0.01]):
        R1 = R0 @ geometry.rotvec_to_matrix(np.array(rv))  # R_rel = R0^T R1 = exp(rv)
        est = flow_rotation(dense_flow(_cv_rgb(render(R0)), _cv_rgb(render(R1))), cam, step=2)
        np.testing.assert_allclose(est, rv, atol=0.15 * np.linalg.norm(rv))


def _shifted(tmp_path, true_offset_s: float):
    """A recording whose sensor clock runs ``true_offset_s`` ahead while the manifest says 0."""
    rec = make_recording(tmp_path / "r", n=90, offset_s=true_offset_s)
    m = json.loads((rec / "recording.json").read_text())
    m["time_offset_s"] = 0.0
    m["gyro"]["max_gap_s"] = 0.05
    (rec / "recording.json").write_text(json.dumps(m))
    return rec


def test_estimate_offset_finds_a_known_offset_with_high_confidence(tmp_path):
    rec = load_recording(_shifted(tmp_path, 0.15) / "recording.json")
    result = estimate_offset(rec, max_offset_s=0.4, width=96)
    assert result.offset_s == pytest.approx(0.15, abs=0.02)
    assert result.correlation > 0.9 and result.verdict == "good"
    assert result.pairs == 89


def test_sync_command_prints_and_writes_the_offset(tmp_path):
    rec = _shifted(tmp_path, -0.2)
    runner = CliRunner()
    out = runner.invoke(main, ["sync", str(rec), "--max-offset", "0.4", "--json"])
    assert out.exit_code == 0, out.output
    row = json.loads(out.stdout)[0]
    assert row["offset_s"] == pytest.approx(-0.2, abs=0.02) and row["verdict"] == "good" and not row["written"]
    assert json.loads((rec / "recording.json").read_text())["time_offset_s"] == 0.0
    out = runner.invoke(main, ["sync", str(rec), "--max-offset", "0.4", "--write"])
    assert out.exit_code == 0, out.output
    manifest = json.loads((rec / "recording.json").read_text())
    assert manifest["time_offset_s"] == pytest.approx(-0.2, abs=0.02)
    assert manifest["gyro"]["max_gap_s"] == 0.05  # the rest of the manifest is kept


def test_no_motion_is_unreliable_and_not_written_without_force(tmp_path):
    rec = make_recording(tmp_path / "r", n=40)
    write_csv(rec / "gyro.csv", "t_s,wx_rad_s,wy_rad_s,wz_rad_s",
              [(float(t), 0.0, 0.0, 0.0) for t in np.arange(-1, 3, 0.01)])
    # The frames still move, the sensor does not: nothing to correlate.
    out = CliRunner().invoke(main, ["sync", str(rec), "--write", "--max-offset", "0.2"])
    assert out.exit_code == 0, out.output
    assert "unreliable" in out.output and "not written" in out.output
    assert "time_offset_s" not in json.loads((rec / "recording.json").read_text())


def test_sync_refuses_to_write_into_a_gopro_file(tmp_path):
    video = tmp_path / "GOPR0001.MP4"
    video.write_bytes(b"")
    out = CliRunner().invoke(main, ["sync", str(video), "--write"])
    assert out.exit_code == 2 and "no manifest" in out.output
