"""Everything is checked before anything runs: a bad dataset spec, option or plugin is one error (exit 2)
before a results folder exists; ``run -d PATH`` reads a path as ``predict`` does; the resume hint
appears only where a resume can help."""

from __future__ import annotations

import concurrent.futures
import importlib.metadata
import json
import struct
import types
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import pytest
from click.testing import CliRunner

import hmbench
from hmbench import plugins, results
from hmbench.cli import main
from hmbench.engine import executors
from hmbench_datasets.recording.frames import FrameSource
from tests import fakes
from tests.test_gopro import build_gopro_mp4, clip_frames, gyro_payloads
from tests.test_recording import make_recording


@pytest.fixture
def cli():
    return CliRunner()


def _refused(cli: CliRunner, args: list[str], out: Path, *needles: str) -> str:
    """``hmbench ARGS --out OUT`` exits 2 with one error naming ``needles``, and writes no folder."""
    result = cli.invoke(main, [*args, "--out", str(out)])
    assert result.exit_code == 2, result.output
    for needle in needles:
        assert needle in result.output, result.output
    assert result.output.count("error:") == 1 and "Traceback" not in result.output
    assert "--resume" not in result.output
    assert not out.exists()
    return result.output


# -- datasets ---------------------------------------------------------------------------------

@pytest.mark.parametrize("spec, needles", [
    ("synthetic:labb", ["--datasets synthetic:labb", "unknown synthetic preset 'labb'", "did you mean 'lab'"]),
    ("synthetic:lab:test_pair=50", ["unknown synthetic option 'test_pair'", "did you mean 'test_pairs'"]),
    ("synthetic:lab:hands=O", ["hands='O'", "0 or 1"]),
    ("gopro:missing.mp4", ["--datasets gopro:missing.mp4", "does not exist"]),
    ("missing.mp4", ["missing.mp4", "nothing exists"]),
    ("synthtic", ["unknown dataset 'synthtic'", "did you mean 'synthetic'"]),
])
def test_a_bad_dataset_spec_is_refused_before_a_folder_exists(cli, tmp_path, spec, needles):
    _refused(cli, ["run", "-e", "zero", "-d", spec], tmp_path / "run", *needles)


def test_a_bad_train_on_spec_is_refused_before_a_folder_exists(cli, tmp_path):
    _refused(cli, ["run", "-e", "zero", "--train-on", "synthetic:labb", "-d", "synthetic:lab:test_pairs=8"],
             tmp_path / "run", "--train-on synthetic:labb", "did you mean 'lab'")


def _zero_media_data(path: Path) -> Path:
    """``path`` with its ``mdat`` payload zeroed: the container is whole, no frame decodes."""
    data = bytearray(path.read_bytes())
    offset = 0
    while offset + 8 <= len(data):
        size, kind = struct.unpack_from(">I4s", data, offset)
        if kind == b"mdat":
            data[offset + 8:offset + size] = bytes(size - 8)
        offset += max(size, 8)
    path.write_bytes(bytes(data))
    return path


def test_a_truncated_mp4_and_a_video_whose_first_frame_is_damaged_are_refused(cli, tmp_path):
    clip = build_gopro_mp4(tmp_path / "GOPR0001.MP4", clip_frames(75), gyro_payloads(2.5))
    cut = tmp_path / "cut.MP4"
    cut.write_bytes(clip.read_bytes()[:clip.stat().st_size // 2])
    _refused(cli, ["run", "-e", "zero", "-d", f"gopro:{cut}"], tmp_path / "a", f"gopro:{cut}", "truncated")
    recording = make_recording(tmp_path / "rec", kind="video")
    _zero_media_data(recording / "video.mp4")  # the container is whole, its pictures are not
    _refused(cli, ["run", "-e", "zero", "-d", f"recording:{recording}"], tmp_path / "b",
             f"recording:{recording}", str(recording / "video.mp4"), "damaged")


def test_the_check_hook_decodes_the_first_frame():
    class NoPictures(FrameSource):
        path = Path("clip.mp4")

        def iter_frames(self, indices, width, height):
            return iter(())

    with pytest.raises(hmbench.HmbenchError, match="clip.mp4: its first frame cannot be decoded"):
        NoPictures().first_frame(32, 32)


def test_train_and_predict_check_before_anything_is_written(cli, tmp_path):
    result = cli.invoke(main, ["train", "linreg", "-d", "synthetic:lab:test_pair=50"])
    assert result.exit_code == 2 and "did you mean 'test_pairs'" in result.output
    recording = make_recording(tmp_path / "rec", kind="video")
    video = _zero_media_data(recording / "video.mp4")
    out = tmp_path / "speeds.csv"
    result = cli.invoke(main, ["predict", str(video), "-e", "zero", "--out", str(out)])
    assert result.exit_code == 2 and f"error: {video}: " in result.output and "damaged" in result.output
    assert not out.exists() and not list(tmp_path.glob(".speeds.csv.*"))


def test_the_python_api_checks_before_anything_is_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(hmbench.HmbenchError, match="unknown synthetic preset 'labb'"):
        hmbench.run("zero", "synthetic:labb")
    assert not (tmp_path / "results").exists()


# -- estimator options ------------------------------------------------------------------------

def test_an_unknown_option_is_refused_with_the_closest_declared_one(cli, tmp_path):
    _refused(cli, ["run", "-e", "homography", "-d", "synthetic:lab:test_pairs=8", "--option",
                   "homography.min_matchs=5"], tmp_path / "run",
             "--option homography.min_matchs=5", "homography has no option 'min_matchs'", "did you mean 'min_matches'")


@pytest.mark.parametrize("args, needles", [
    (["-e", "homography", "--option", "homography.min_matches=2"], ["min_matches must be an integer >= 4"]),
    (["-e", "homography", "--option", "homography.min_matches=many"], ["min_matches must be an integer"]),
    (["-e", "zero", "--option", "zero.seed=1"], ["zero has no option 'seed'"]),
    (["-e", "linreg", "--option", "linreg.flow_method=raft"], ["flow_method must be one of", "farneback"]),
    (["-e", "vgg-flow,zero", "--profile", "huge"], ["profile='huge'", "paper, cpu, tiny"]),
])
def test_an_option_value_that_is_not_allowed_is_refused(cli, tmp_path, args, needles):
    _refused(cli, ["run", *args, "-d", "synthetic:lab:test_pairs=8"], tmp_path / "run", *needles)


def test_a_known_option_is_applied(cli, tmp_path):
    """homography's ``min_matches`` (a class constant before) decides which pairs are NaN."""
    def nan_pairs(out: Path, *option: str) -> set[str]:
        result = cli.invoke(main, ["run", "-e", "homography", "-d", "synthetic:lab:test_pairs=60", "--out", str(out),
                                   *option])
        assert result.exit_code == 0, result.output
        rows = results.load(out).predictions
        return set(rows.pair_id[rows.prediction_deg_s.isna()])

    default = nan_pairs(tmp_path / "default")
    strict = nan_pairs(tmp_path / "strict", "--option", "homography.min_matches=300")
    # Asking for more matches can only take answers away: the same pairs, and more of them NaN.
    assert default < strict and len(strict) - len(default) >= 10
    job = json.loads((tmp_path / "strict" / "run.json").read_text())["results"][0]
    assert job["estimator_info"]["config"] == {"min_matches": 300}
    assert job["estimator_info"]["resolved_config"]["min_inliers"] == 10
    default_job = json.loads((tmp_path / "default" / "run.json").read_text())["results"][0]
    assert default_job["estimator_info"]["config"] == {}  # a default keys nothing: cache keys stay


class _Explicit(hmbench.Estimator):
    """Declares nothing; its constructor names its one option."""

    name = "explicit"

    def __init__(self, depth_m: float = 1.0):
        super().__init__(depth_m=depth_m)

    def estimate(self, pair):
        return 0.0


def test_undeclared_options_are_checked_by_name_or_passed_with_a_warning(cli, tmp_path):
    with fakes.registered("option_fakes", (fakes.FailsOnPair, _Explicit)):
        _refused(cli, ["run", "-e", "explicit", "-d", "tiny:20", "--option", "explicit.depth=2"],
                 tmp_path / "a", "explicit has no option 'depth'", "did you mean 'depth_m'")
        out = tmp_path / "b"
        result = cli.invoke(main, ["run", "-e", "fails-on-pair,explicit", "-d", "tiny:20", "--resolution", "16x16",
                                   "--option", "fails-on-pair.pair_id=test/0005", "--option", "explicit.depth_m=2",
                                   "--out", str(out)])
    assert "warning:" in result.output and "fails-on-pair.pair_id could not be checked" in result.output
    jobs = {job["estimator"]: job for job in json.loads((out / "run.json").read_text())["results"]}
    assert jobs["fails-on-pair"]["estimator_info"]["config"] == {"pair_id": "test/0005"}  # passed as given
    assert jobs["fails-on-pair"]["status"] == "failed"  # its garbage batch holds test/0005
    assert jobs["explicit"]["estimator_info"]["config"] == {"depth_m": 2}


# -- broken plugins ---------------------------------------------------------------------------

def _plugin(name: str, **hooks):
    module = types.ModuleType(name)
    for hook, fn in hooks.items():
        setattr(module, hook, fn)
    return module


def test_an_estimator_of_a_plugin_with_a_misspelt_hook_says_why_it_is_missing(cli, tmp_path):
    typo = _plugin("typo_plugin", register_estimator=hmbench.hookimpl(lambda register: register(fakes.Oracle)))
    plugins.register_plugin(typo, "typo_plugin", "typo-dist")
    try:
        for command in (["run", "-e", "oracle", "--out", str(tmp_path / "run")], ["train", "oracle"],
                        ["predict", str(tmp_path), "-e", "oracle"]):
            result = cli.invoke(main, command)
            assert result.exit_code == 2, result.output
            assert "unknown estimator 'oracle'" in result.output
            assert "plugin typo_plugin (typo-dist) failed to load" in result.output
            assert "rename its hook register_estimator to 'register_estimators'" in result.output
        assert not (tmp_path / "run").exists()
    finally:
        plugins.unregister_plugin("typo_plugin")


def test_an_estimator_of_a_plugin_that_fails_to_import_says_why_it_is_missing(cli, tmp_path, monkeypatch):
    ghost = importlib.metadata.EntryPoint("ghost_plugin", "no_such_module_xyz", "hmbench")
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group: [ghost])
    monkeypatch.setattr(plugins, "_entry_points_loaded", False)
    try:
        plugins.load_entry_points()
        result = cli.invoke(main, ["run", "-e", "ghost", "--out", str(tmp_path / "run")])
        assert result.exit_code == 2
        assert "ghost_plugin" in result.output and "No module named 'no_such_module_xyz'" in result.output
        assert "install the module 'no_such_module_xyz'" in result.output
        assert not (tmp_path / "run").exists()
    finally:
        plugins.unregister_plugin("ghost_plugin")


def test_a_lazy_estimator_that_fails_to_import_is_refused_before_the_run(cli, tmp_path):
    lazy = _plugin("lazy_ghost", register_estimators=hmbench.hookimpl(
        lambda register: register("no_such_module_xyz:Thing", name="lazy-ghost")))
    plugins.register_plugin(lazy, "lazy_ghost", "ghost-dist")
    try:
        _refused(cli, ["run", "-e", "zero,lazy-ghost", "-d", "synthetic:lab:test_pairs=8"], tmp_path / "run",
                 "lazy-ghost", "ghost-dist", "could not be imported")
    finally:
        plugins.unregister_plugin("lazy_ghost")


def test_a_plugin_without_hook_implementations_is_flagged(cli):
    bare = _plugin("bare_plugin", register_estimators=lambda register: register(fakes.Oracle))  # no @hookimpl
    plugins.register_plugin(bare, "bare_plugin", "bare-dist")
    try:
        rows = {r["name"]: r for r in json.loads(cli.invoke(main, ["plugins", "--json"]).stdout)}
        assert rows["bare_plugin"]["error"] is None
        assert "register_estimators is not decorated with @hmbench.hookimpl" in rows["bare_plugin"]["warning"]
        assert rows["builtin_estimators"]["warning"] is None
        table = cli.invoke(main, ["plugins"]).output
        assert "loaded, but" in table and "warning: plugin bare_plugin" in table
        listed = cli.invoke(main, ["list"])
        assert listed.exit_code == 0 and "warning: plugin bare_plugin (bare-dist)" in listed.output
    finally:
        plugins.unregister_plugin("bare_plugin")


# -- run -d PATH ------------------------------------------------------------------------------

def test_run_reads_a_path_as_predict_does(cli, tmp_path):
    clip = build_gopro_mp4(tmp_path / "GOPR0001.MP4", clip_frames(75), gyro_payloads(2.5))
    recording = make_recording(tmp_path / "rec")  # a folder of frames with a gyro
    out = tmp_path / "run"
    result = cli.invoke(main, ["run", "-e", "zero", "-d", str(clip), "-d", str(recording), "--resolution", "32x18",
                               "--out", str(out)])
    assert result.exit_code == 0, result.output
    meta = json.loads((out / "run.json").read_text())
    assert sorted(meta["datasets"]) == sorted([f"gopro:{clip}", f"recording:{recording}"])
    assert [job["status"] for job in meta["results"]] == ["ok", "ok"]


def test_run_on_footage_without_a_sensor_says_to_predict_it(cli, tmp_path):
    folder = make_recording(tmp_path / "rec") / "frames"  # frames only: the generic reader's, without truth
    (folder / "frames.csv").write_text((folder.parent / "frames.csv").read_text())
    _refused(cli, ["run", "-e", "zero", "-d", str(folder)], tmp_path / "run", "no test split", "hmbench predict")


def test_a_registered_name_comes_before_a_path(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    make_recording(tmp_path / "synthetic")  # a folder that a path rule alone would read as a recording
    result = cli.invoke(main, ["run", "-e", "zero", "-d", "synthetic", "--limit", "8", "--resolution", "16x16",
                               "--out", "run"])
    assert result.exit_code == 0, result.output
    assert list(json.loads((tmp_path / "run" / "run.json").read_text())["datasets"]) == ["synthetic"]


# -- the resume hint --------------------------------------------------------------------------

class _OutOfMemory(hmbench.Estimator):
    name = "out-of-memory"

    def estimate_batch(self, pairs):
        raise MemoryError("cannot allocate 2 GiB")


def test_the_resume_hint_appears_only_where_a_resume_can_help(cli, tmp_path):
    with fakes.registered("hint_fakes", (fakes.Broken, _OutOfMemory)):
        broken = cli.invoke(main, ["run", "-e", "broken", "-d", "tiny:20", "--resolution", "16x16",
                                   "--out", str(tmp_path / "a")])
        memory = cli.invoke(main, ["run", "-e", "out-of-memory", "-d", "tiny:20", "--resolution", "16x16",
                                   "--out", str(tmp_path / "b")])
    assert broken.exit_code == 1 and "--resume" not in broken.output and "start a new run" in broken.output
    assert memory.exit_code == 1 and f"hmbench run --resume {tmp_path / 'b'}" in memory.output
    assert json.loads((tmp_path / "a" / "run.json").read_text())["results"][0]["retryable"] is False
    assert json.loads((tmp_path / "b" / "run.json").read_text())["results"][0]["retryable"] is True


def test_a_lost_worker_and_memory_are_passing_failures_and_a_bug_is_not():
    class Lost(executors.Executor):
        """Every task's worker dies."""

        def submit(self, fn, *args):
            future = concurrent.futures.Future()
            future.set_exception(BrokenProcessPool("a worker died"))
            return future

        def wait_any(self, pending):
            return next(iter(pending))

    (lost,) = executors.run_tasks(Lost(), [("shard", print, ())], retries=0)
    assert not lost.ok and lost.passing
    assert executors.passing(MemoryError()) and not executors.passing(ValueError("bad input"))
    bug = executors.TaskError("RuntimeError: a bug")
    assert not bug.passing and executors.TaskError("MemoryError: no room", passing=True).__reduce__()[1][2]


def test_option_text_is_read_as_the_declared_number_kind():
    """Text for a float option is a float (its cache key's JSON is "3.0", as a float's); an int
    option takes only whole-number text, though a whole float given as a number is accepted."""
    from hmbench.option_schema import EstimatorOption

    as_float = EstimatorOption("x", 0.0, "", type="float")
    as_int = EstimatorOption("n", 0, "", type="int")
    assert repr(as_float.convert("3")) == "3.0" and repr(as_float.convert(3)) == "3"
    assert as_int.convert("4") == 4 and as_int.convert(4.0) == 4
    for text in ("3.0", "1e3", "2.5"):
        with pytest.raises(ValueError):
            as_int.convert(text)
