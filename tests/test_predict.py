"""``hmbench predict``: every kind of PATH, the CSV, streaming, executors, the plot and bad input.

Footage is built here: a camera turning at a known rate over a textured scene
(``helpers_images.RotatingScene``), written as an MP4 (no telemetry) and as frame folders;
a recording directory is a small synthetic export; the GoPro clip is the real one in
``../shared/data/gopro/`` (skipped when absent).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

import hmbench
from hmbench import geometry, plugins
from hmbench.cli import main
from hmbench.dataset import PREDICT_SPLIT
from hmbench.engine import prediction, runner
from hmbench.protocol import Protocol
from hmbench.results.predict_figure import nan_spans, pearson_r
from tests import fakes
from tests.helpers_images import HFOV_DEG, RotatingScene

ROOT = Path(__file__).resolve().parent.parent
GOPRO = ROOT.parent / "shared" / "data" / "gopro" / "hero5-karma.mp4"
FPS = 30.0
FRAMES = 36
YAW_DEG_S = 15.0  # 0.5 degrees per frame: 2.5 per pair of 5 frames


def _frames() -> list[np.ndarray]:
    """(128, 128, 3) uint8 RGB views of a camera turning about y at ``YAW_DEG_S``."""
    scene = RotatingScene(seed=3)
    step = np.radians(YAW_DEG_S / FPS)
    start = -step * FRAMES / 2  # centred, so no view leaves the canvas
    return [scene.render(geometry.rotvec_to_matrix(np.array([0.0, start + k * step, 0.0]))) for k in range(FRAMES)]


@pytest.fixture(scope="module")
def footage(tmp_path_factory):
    """Paths of the same turn as an MP4, a frames folder with frames.csv, and one without."""
    root = tmp_path_factory.mktemp("footage")
    frames = _frames()
    clip = root / "turn.mp4"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (128, 128))
    for rgb in frames:
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    writer.release()
    listed, bare = root / "listed", root / "bare"
    for folder in (listed, bare):
        folder.mkdir()
        for k, rgb in enumerate(frames):
            cv2.imwrite(str(folder / f"{k:04d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    times = "t_s,file\n" + "".join(f"{k * 0.04:.6f},{k:04d}.png\n" for k in range(FRAMES))  # 25 fps
    (listed / "frames.csv").write_text(times)
    return {"clip": clip, "listed": listed, "bare": bare}


def _predict(*args: str):
    result = CliRunner().invoke(main, ["predict", *args])
    return result


def _csv(path: Path) -> pd.DataFrame:
    return pd.read_csv(path, dtype={"pair_id": str})


# -- every kind of PATH -----------------------------------------------------------------------

def test_a_plain_video_with_hfov_gives_the_turn_rate(footage, tmp_path):
    out = tmp_path / "speeds.csv"
    result = _predict(str(footage["clip"]), "-e", "homography", "--hfov", str(HFOV_DEG), "--out", str(out))
    assert result.exit_code == 0, result.output
    rows = _csv(out)
    assert list(rows.columns) == ["source", "pair_id", "t0_s", "t1_s", "speed_deg_s", "wx_rad_s", "wy_rad_s",
                                  "wz_rad_s", "estimator", "width_px", "height_px"]  # no sensor: no truth
    assert len(rows) == FRAMES - 5 and rows["source"].eq(str(footage["clip"])).all()
    assert np.allclose(rows["t1_s"] - rows["t0_s"], 5 / FPS)
    assert np.allclose(rows["t0_s"].diff().dropna(), 1 / FPS)  # stride 1: every frame starts a pair
    assert abs(np.nanmedian(rows["speed_deg_s"]) - YAW_DEG_S) < 0.2 * YAW_DEG_S
    assert (rows["width_px"] == 128).all() and (rows["height_px"] == 128).all()


def test_the_same_csv_goes_to_stdout_without_out(footage):
    result = _predict(str(footage["clip"]), "-e", "zero", "--limit", "4")
    assert result.exit_code == 0
    lines = [line for line in result.stdout.splitlines() if line]
    assert lines[0] == "source,pair_id,t0_s,t1_s,speed_deg_s,estimator,width_px,height_px"  # zero: no direction
    assert len(lines) == 5


def test_frames_folders_with_frames_csv_or_fps(footage, tmp_path):
    listed = hmbench.predict(footage["listed"], estimator="homography", hfov=HFOV_DEG)
    assert len(listed) == FRAMES - 5 and np.allclose(listed["t1_s"] - listed["t0_s"], 0.2)  # frames.csv's 25 fps
    bare = hmbench.predict(footage["bare"], estimator="homography", hfov=HFOV_DEG, fps=FPS)
    assert np.allclose(bare["t0_s"], np.arange(FRAMES - 5) / FPS)
    # the same pictures (PNG both times): the same speeds, whatever the times say
    assert np.allclose(bare["speed_deg_s"] * (5 / FPS), listed["speed_deg_s"] * 0.2, equal_nan=True)
    assert abs(np.nanmedian(bare["speed_deg_s"]) - YAW_DEG_S) < 0.2 * YAW_DEG_S


def test_a_camera_json_beside_the_video_or_given_is_used(footage, tmp_path):
    clip = tmp_path / "clip.mp4"
    clip.write_bytes(footage["clip"].read_bytes())
    camera = {"width": 128, "height": 128, "hfov_deg": HFOV_DEG}
    (tmp_path / "clip.camera.json").write_text(json.dumps(camera))
    beside = hmbench.predict(clip, estimator="homography", limit=6)
    given_file = tmp_path / "elsewhere.json"
    given_file.write_text(json.dumps(camera))
    (tmp_path / "clip.camera.json").unlink()
    given = hmbench.predict(clip, estimator="homography", camera=given_file, limit=6)
    assert np.allclose(beside["speed_deg_s"], given["speed_deg_s"], equal_nan=True)


def test_a_recording_directory_adds_the_truth(tmp_path):
    from hmbench_datasets.synthetic.dataset import SyntheticDataset
    from hmbench_datasets.synthetic.export import export_recording

    # Version 2's frames (screen-space hands), on which homography's correlation was checked.
    rec = export_recording(SyntheticDataset("lab:test_pairs=40:hand_anchor=screen"), "test", tmp_path / "rec",
                           Protocol(), limit=24)
    rows = hmbench.predict(rec, estimator="homography", stride=2)
    expected = _predict_count(rec, Protocol(pair_stride=2))
    assert len(rows) == expected and rows["truth_deg_s"].notna().all()
    assert np.allclose(rows["t0_s"].diff().dropna(), 2 / 30.0)
    assert pearson_r(rows["speed_deg_s"].to_numpy(), rows["truth_deg_s"].to_numpy()) > 0.8


def _predict_count(path: Path, protocol: Protocol) -> int:
    from hmbench_datasets.recording.dataset import RecordingDataset

    return RecordingDataset(str(path)).count(PREDICT_SPLIT, protocol)


@pytest.mark.skipif(not GOPRO.is_file(), reason="the shared HERO5 clip is not here")
def test_the_gopro_clip_tracks_its_own_gyro(tmp_path):
    out, plot = tmp_path / "karma.csv", tmp_path / "karma.png"
    result = _predict(str(GOPRO), "-e", "kornia-rotation", "--out", str(out), "--plot", str(plot))
    assert result.exit_code == 0, result.output
    rows = _csv(out)
    assert {"wx_rad_s", "wy_rad_s", "wz_rad_s", "truth_deg_s"} <= set(rows.columns)
    assert len(rows) == 357 and rows["truth_deg_s"].isna().sum() <= 2  # the gyro starts just after frame 0
    assert pearson_r(rows["speed_deg_s"].to_numpy(), rows["truth_deg_s"].to_numpy()) > 0.95
    assert plot.stat().st_size > 10_000


def test_a_dataset_can_be_named_and_the_video_adapter_is_listed(footage):
    rows = hmbench.predict(f"video:{footage['clip']}", estimator="zero", limit=3)
    assert len(rows) == 3 and rows["source"].iloc[0] == f"video:{footage['clip']}"
    assert "video" in plugins.dataset_registry().names()


# -- streaming, protocol, executors ----------------------------------------------------------------

def test_rows_are_handed_on_batch_by_batch(footage):
    registry = plugins.dataset_registry()
    source = prediction.open_source(str(footage["clip"]), registry, {})
    assert source.entry.name == "video"
    plan = runner.RunPlan(estimators=[plugins.estimator_registry().get("zero")], datasets=[], protocol=Protocol(),
                          out_dir=Path("."), batch_size=8)
    written = []
    n = prediction.predict(plan, [source], written.append, stride=1)
    assert n == FRAMES - 5 and [len(f) for f in written] == [8, 8, 8, 7]


def test_frame_step_and_stride_choose_the_pairs(footage):
    rows = hmbench.predict(footage["clip"], estimator="zero", frame_step=2, stride=3)
    assert np.allclose(rows["t1_s"] - rows["t0_s"], 2 / FPS)
    assert np.allclose(rows["t0_s"], np.arange(0, FRAMES - 2, 3) / FPS)


def test_process_and_dask_executors_give_the_same_rows(footage, tmp_path):
    args = [str(footage["clip"]), "-e", "homography", "--hfov", "70", "--batch-size", "8"]
    local = tmp_path / "local.csv"
    assert _predict(*args, "--out", str(local)).exit_code == 0
    for name, extra in (("process", ["--executor", "process", "--workers", "2", "--shard-size", "8"]),
                        ("dask", ["--executor", "dask", "--scheduler", "local", "--workers", "1"])):
        path = tmp_path / f"{name}.csv"
        result = _predict(*args, *extra, "--out", str(path))
        assert result.exit_code == 0, result.output
        pd.testing.assert_frame_equal(_csv(path), _csv(local), check_exact=True)


# -- the plot -----------------------------------------------------------------------------

class HalfBlind(hmbench.Estimator):
    """10 deg/s, NaN for the pairs starting in the second quarter of the clip."""

    name = "half-blind"

    def estimate(self, pair):
        return np.nan if 0.25 < pair.meta.get("t0_s", 0) / (FRAMES / FPS) < 0.5 else 10.0


def test_the_plot_is_a_readable_png_with_nan_shaded(footage, tmp_path):
    plot = tmp_path / "figs" / "speed.png"
    with fakes.registered("predict_fakes", estimators=(HalfBlind,), datasets=()):
        rows = hmbench.predict([footage["clip"], footage["listed"]], estimator="half-blind", plot=plot)
    assert rows["speed_deg_s"].isna().any()
    image = cv2.imread(str(plot))
    assert image is not None and 600 <= image.shape[1] <= 2000 and 400 <= image.shape[0] <= 2000  # two panels
    t = np.arange(6, dtype=float)
    assert nan_spans(t, np.array([1, np.nan, np.nan, 1, 1, np.nan])) == [(0.5, 2.5), (4.5, 5.5)]
    assert nan_spans(t, np.ones(6)) == []


# -- the Python API ------------------------------------------------------------------------

def test_predict_returns_the_csv_columns_and_writes_out_when_asked(footage, tmp_path):
    out = tmp_path / "api.csv"
    rows = hmbench.predict(str(footage["clip"]), estimator="zero", limit=5, out=out)
    pd.testing.assert_frame_equal(rows, _csv(out), check_dtype=False)


def test_run_returns_the_loaded_results(tmp_path):
    run = hmbench.run(estimators=["zero"], datasets="synthetic:lab:test_pairs=16", limit=16,
                      out=tmp_path / "run")
    assert list(run.results["estimator"]) == ["zero"] and len(run.predictions) == 16
    assert json.loads((tmp_path / "run" / "run.json").read_text())["command"][:2] == ["hmbench", "run"]


def test_the_readme_example_runs(footage, tmp_path, monkeypatch):
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("### From Python"):]
    code = section[section.index("```python") + len("```python"):section.index("```", section.index("```python") + 9)]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "clip.mp4").write_bytes(footage["clip"].read_bytes())
    exec(compile(code, "README.md", "exec"), {})
    assert (tmp_path / "results" / "readme").is_dir()


def test_api_options_are_checked_like_the_command_line():
    with pytest.raises(hmbench.HmbenchError, match="unknown option.*hvof"):
        hmbench.predict("x.mp4", estimator="zero", hvof=70)
    with pytest.raises(hmbench.HmbenchError, match="stride"):
        hmbench.predict("x.mp4", estimator="zero", stride=0)


# -- bad input: one line naming the file and the fix, nothing left behind --------------------

def _fails(args: list[str], out_dir: Path, *needles: str) -> str:
    out = out_dir / "never.csv"
    result = _predict(*args, "--out", str(out))
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in result.output, result.output
    assert not out.exists() and not list(out_dir.glob(".never.csv.*"))  # no half-written file, no temporary
    return result.output


def test_a_video_opencv_cannot_open(tmp_path):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all" * 100)
    _fails([str(junk), "-e", "zero"], tmp_path, "junk.mp4", "OpenCV cannot open", "ffmpeg")


def test_a_frames_folder_with_mixed_sizes(footage, tmp_path):
    folder = tmp_path / "mixed"
    folder.mkdir()
    for k, path in enumerate(sorted(footage["bare"].glob("*.png"))[:12]):
        image = cv2.imread(str(path))
        cv2.imwrite(str(folder / path.name), cv2.resize(image, (64, 64)) if k == 9 else image)
    _fails([str(folder), "-e", "zero", "--fps", "30", "--batch-size", "2"], tmp_path, "0009.png", "64x64",
           "one frame size")


def test_a_frames_folder_without_times(footage, tmp_path):
    _fails([str(footage["bare"]), "-e", "zero"], tmp_path, str(footage["bare"]), "--fps")


def test_no_camera_for_an_estimator_that_needs_one(footage, tmp_path):
    _fails([str(footage["clip"]), "-e", "homography"], tmp_path, "homography", "needs camera", "--hfov",
           "--camera")


def test_a_learned_estimator_with_no_weights_and_nothing_to_train_on(footage, tmp_path):
    _fails([str(footage["clip"]), "-e", "linreg"], tmp_path, "linreg", "turn.mp4", "--weights", "--train-on")


def test_a_learned_estimator_uses_the_state_hmbench_train_cached(footage, tmp_path):
    spec = "synthetic:lab:train_pairs=24:test_pairs=8"
    trained = CliRunner().invoke(main, ["train", "linreg", "--datasets", spec])
    assert trained.exit_code == 0, trained.output
    result = _predict(str(footage["clip"]), "-e", "linreg", "--train-on", spec, "--out", str(tmp_path / "l.csv"))
    assert result.exit_code == 0, result.output
    assert "from the cache" in result.output and len(_csv(tmp_path / "l.csv")) == FRAMES - 5


def test_a_path_nothing_reads_or_that_does_not_exist(tmp_path):
    (tmp_path / "empty").mkdir()
    _fails([str(tmp_path / "empty"), "-e", "zero"], tmp_path, "no dataset reads", "NAME:PATH")
    _fails([str(tmp_path / "nowhere.mp4"), "-e", "zero"], tmp_path, "nowhere.mp4", "does not exist")


def test_run_refuses_the_video_adapter_with_a_pointer_to_predict(footage, tmp_path):
    result = CliRunner().invoke(main, ["run", "-e", "zero", "-d", f"video:{footage['clip']}",
                                       "--out", str(tmp_path / "r")])
    assert result.exit_code == 2 and "hmbench predict" in result.output  # refused before the run starts
    assert not (tmp_path / "r").exists()


def test_a_video_too_short_for_one_pair(footage, tmp_path):
    _fails([str(footage["clip"]), "-e", "zero", "--frame-step", str(FRAMES)], tmp_path, "turn.mp4", "--frame-step")
