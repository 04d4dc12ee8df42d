"""Figures: valid PNGs, the flow-mode figure when the dataset reopens, notes when it cannot, run dirs."""

from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from click.testing import CliRunner

from hmbench import plugins, results
from hmbench.cli import main
from hmbench.protocol import Protocol
from hmbench.results import figures
from tests import fakes
from tests.run_fixtures import RotatingDataset, register_rotating_dataset, toy_truth_deg, write_run

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _assert_png(path: Path) -> None:
    assert path.read_bytes()[:8] == PNG_SIGNATURE, path
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 200


@pytest.fixture
def rotating_plugin():
    name = register_rotating_dataset()
    yield
    plugins.unregister_plugin(name)


def _rotating_run(tmp_path, fingerprint=None):
    dataset = RotatingDataset("24")
    truth = np.array([p.truth * p.dt for p in dataset.pairs("test", Protocol())])
    rng = np.random.default_rng(0)
    return write_run(tmp_path / "run", {"zero": np.zeros_like(truth), "noisy": np.abs(truth + rng.normal(0, 1, 24))},
                     truth_deg=truth, protocol=Protocol(), dataset=dataset.label,
                     dataset_meta={"name": dataset.name, "arg": dataset.arg, "dt_s": 5 / 30,
                                   "fingerprint": fingerprint or dataset.fingerprint()})


def test_figures_are_valid_pngs_and_the_flow_figure_needs_the_dataset(tmp_path):
    truth = toy_truth_deg()
    preds = {"zero": np.zeros_like(truth), "good": truth + 0.5,
             "wild": np.where(np.arange(truth.size) % 5 == 0, np.nan, truth * 9.0)}  # NaNs and off-scale values
    run = results.load(write_run(tmp_path / "run", preds, truth_deg=truth))
    refs = figures.write_figures([(None, run)], tmp_path / "figs", tmp_path)
    by_caption = {r.caption.split()[0]: r for r in refs["toy"]}
    assert set(by_caption) == {"Ground-truth", "Mode", "Mean", "Prediction"}
    assert by_caption["Mode"].link is None and "does not record which dataset plugin" in by_caption["Mode"].note
    drawn = [r for r in refs["toy"] if r.link]
    assert len(drawn) == 3
    for ref in drawn:
        assert ref.link.startswith("figs/")
        _assert_png(tmp_path / ref.link)
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == [
        "toy-gt-histogram.png", "toy-per-bin-mae.png", "toy-scatter.png"]  # no temporary files left


def test_flow_mode_figure_is_drawn_with_pearson_r_when_the_dataset_reopens(tmp_path, rotating_plugin):
    run = results.load(_rotating_run(tmp_path))
    refs = figures.write_figures([(None, run)], tmp_path / "figs", tmp_path, max_flow_pairs=16)
    flow = next(r for r in refs["rotating-toy_24"] if r.caption.startswith("Mode"))
    assert flow.link == "figs/rotating-toy_24-flow-mode.png", flow
    assert "first 16 test pairs" in flow.note and "Pearson r = 0." in flow.note  # rotating scenes correlate
    _assert_png(tmp_path / flow.link)


def test_the_flow_modes_are_computed_once_per_run_and_pair_count(tmp_path, rotating_plugin, monkeypatch):
    run = results.load(_rotating_run(tmp_path))
    first = figures.write_figures([(None, run)], tmp_path / "a", tmp_path, max_flow_pairs=16)
    assert (run.path / figures.FIGURE_DATA / "rotating-toy_24-flow-mode.json").is_file()
    reopened = []
    monkeypatch.setattr(figures, "_reopen", lambda *args: reopened.append(args) or RotatingDataset("24"))
    again = figures.write_figures([(None, run)], tmp_path / "b", tmp_path, max_flow_pairs=16)  # hmbench report
    assert reopened == []
    notes = [next(r.note for r in refs["rotating-toy_24"] if r.caption.startswith("Mode")) for refs in (first, again)]
    assert notes[0] == notes[1] and "first 16 test pairs" in notes[1]
    more = figures.write_figures([(None, run)], tmp_path / "c", tmp_path, max_flow_pairs=20)
    assert len(reopened) == 1  # another pair count: computed afresh
    assert "first 20 test pairs" in next(r.note for r in more["rotating-toy_24"] if r.caption.startswith("Mode"))


def test_flow_mode_figure_is_skipped_when_the_dataset_changed(tmp_path, rotating_plugin):
    run = results.load(_rotating_run(tmp_path, fingerprint="0000000000000000"))
    refs = figures.write_figures([(None, run)], tmp_path / "figs", tmp_path)
    flow = next(r for r in refs["rotating-toy_24"] if r.caption.startswith("Mode"))
    assert flow.link is None and "has changed since the run" in flow.note


def test_flow_mode_figure_is_skipped_when_the_plugin_is_gone(tmp_path):
    run = results.load(_rotating_run(tmp_path))  # rotating-toy is not registered in this test
    refs = figures.write_figures([(None, run)], tmp_path / "figs", tmp_path)
    flow = next(r for r in refs["rotating-toy_24"] if r.caption.startswith("Mode"))
    assert flow.link is None and "cannot be reopened here" in flow.note


@pytest.fixture
def tiny_plugin():
    with fakes.registered("tiny_figures_plugin", (fakes.Oracle,)):
        yield


def _run_cli(tmp_path):
    out = tmp_path / "run"
    # At the default 128x128: hmbench.flow's per-thread DIS objects keep state from other frame sizes.
    result = CliRunner().invoke(main, ["run", "--estimators", "oracle,zero", "--datasets", "tiny:12",
                                       "--out", str(out)])
    return out, result


def test_hmbench_run_writes_figures_into_its_directory(tmp_path, tiny_plugin):
    out, result = _run_cli(tmp_path)
    assert result.exit_code == 0, result.output
    pngs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert pngs == ["tiny_12-flow-mode.png", "tiny_12-gt-histogram.png", "tiny_12-per-bin-mae.png",
                    "tiny_12-scatter.png"]
    for name in pngs:
        _assert_png(out / "figures" / name)
    board = (out / "leaderboard.md").read_text()
    assert "![Ground-truth head speed of the tiny:12 test pairs](figures/tiny_12-gt-histogram.png)" in board


def test_a_figure_failure_is_a_warning_not_a_failed_run(tmp_path, tiny_plugin, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("no fonts")

    monkeypatch.setattr(figures, "write_figures", broken)
    out, result = _run_cli(tmp_path)
    assert result.exit_code == 0, result.output
    assert "warning: figures not written: RuntimeError: no fonts" in result.output
    assert (out / "leaderboard.md").is_file() and not (out / "figures").exists()
