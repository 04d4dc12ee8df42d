"""Small runs say so: when the test pairs leave bins empty, the WME is not comparable with a full run's."""

import io

import numpy as np
import pytest
from click.testing import CliRunner
from rich.console import Console

from hmbench import results
from hmbench.cli import main
from hmbench.errors import HmbenchError
from hmbench.protocol import Protocol
from hmbench.results import board, compare, leaderboard, terminal
from tests import fakes
from tests.run_fixtures import write_run

PROTOCOL = Protocol()  # ten bins of 5° per Δt below 50
NOTICE = "WME not comparable with a full run's"
EVERY_BIN = (np.arange(220) + 0.5) * 0.25  # 0.125 ... 54.9 degrees per Δt: every bin and the overflow
SLOW = np.linspace(0.1, 4.9, 50)  # what --limit 50 keeps of a recording that starts still: the 0-5 bin only


def _run(tmp_path, name, truth, limit=None):
    predictions = {"zero": np.zeros_like(truth), "homography": truth * 0.9, "linreg": truth + 1.0}
    return write_run(tmp_path / name, predictions, truth_deg=truth, protocol=PROTOCOL, limit=limit)


def _terminal(meta, width=120) -> str:
    console = Console(width=width, record=True, file=io.StringIO())
    console.print(terminal.fitted(board.build([(None, meta)], "toy"), width))
    return " ".join(console.export_text().split())


def test_a_limited_run_says_once_per_dataset_which_bins_are_empty_and_what_to_do(tmp_path):
    meta = results.load(_run(tmp_path, "small", SLOW, limit=50)).meta
    empty = ", ".join(PROTOCOL.bin_labels()[1:-1])
    for text in (leaderboard.markdown_report(meta), _terminal(meta), terminal.plain(board.build([(None, meta)],
                                                                                                  "toy"))):
        assert text.count(NOTICE) == 1  # once for the dataset, not once per row
        assert f"9 of the 10 bins below 50° per Δt empty ({empty})" in text
        assert "run without --limit" in text and "reach every bin" in text
    assert f"> **{NOTICE}:** the test pairs of toy leave 9" in leaderboard.markdown_report(meta)


def test_a_run_whose_pairs_reach_every_bin_has_no_notice(tmp_path):
    meta = results.load(_run(tmp_path, "full", EVERY_BIN)).meta
    assert NOTICE not in leaderboard.markdown_report(meta)
    assert NOTICE not in _terminal(meta) and NOTICE not in terminal.plain(board.build([(None, meta)], "toy"))


def test_without_a_limit_the_notice_asks_for_a_dataset_that_reaches_every_bin(tmp_path):
    meta = results.load(_run(tmp_path, "slow", SLOW)).meta
    text = leaderboard.markdown_report(meta)
    assert text.count(NOTICE) == 1 and "--limit" not in text.split(NOTICE)[1].split("\n")[0]
    assert "score a dataset whose test pairs reach every bin" in text


def test_compare_says_so_once_per_dataset_and_when_the_runs_average_different_bins(tmp_path):
    small_a = results.load(_run(tmp_path, "a", SLOW, limit=50))
    small_b = results.load(_run(tmp_path, "b", SLOW, limit=50))
    (warning,) = [w for w in compare.compare_runs(small_a, small_b).warnings if "not comparable" in w]
    assert warning.startswith("toy: in both runs the test pairs leave 9 of the 10 bins") and "--limit" in warning

    full_a, full_b = results.load(_run(tmp_path, "c", EVERY_BIN)), results.load(_run(tmp_path, "d", EVERY_BIN))
    assert not [w for w in compare.compare_runs(full_a, full_b).warnings if "bins" in w]

    # Same fingerprint and --limit, but other pairs (a dataset without a real fingerprint): the paired test
    # refuses them, and the bins' warnings say why their WMEs would not compare.
    slow = results.load(_run(tmp_path, "e", SLOW))
    with pytest.raises(HmbenchError, match="scored on other pairs .* the paired comparison needs the same pairs"):
        compare.compare_runs(full_a, slow)
    warnings = compare.bin_warnings(full_a.meta, slow.meta)
    assert any("the runs' WMEs average different bins" in w for w in warnings)
    assert [w for w in warnings if "not comparable" in w] == [
        next(w for w in warnings if w.startswith("toy: in the new run the test pairs leave 9 of the 10 bins"))]


@pytest.fixture
def every_bin_dataset():
    with fakes.registered("every_bin_fakes", datasets=(fakes.EveryBinDataset,)):
        yield


def test_the_commands_say_so_for_a_limit_50_run_and_not_for_a_full_one(every_bin_dataset, tmp_path):
    cli = CliRunner()
    args = ["run", "-e", "zero", "-d", "every-bin", "--resolution", "16x16"]
    small = cli.invoke(main, [*args, "--limit", "50", "--out", str(tmp_path / "small")])
    full = cli.invoke(main, [*args, "--out", str(tmp_path / "full")])
    assert small.exit_code == 0 and full.exit_code == 0, small.output + full.output
    assert small.stdout.count(NOTICE) == 1 and NOTICE not in full.stdout
    assert (tmp_path / "small" / "leaderboard.md").read_text().count(NOTICE) == 1
    assert NOTICE not in (tmp_path / "full" / "leaderboard.md").read_text()
    assert cli.invoke(main, ["report", str(tmp_path / "small")]).stdout.count(NOTICE) == 1

    same = cli.invoke(main, ["compare", str(tmp_path / "small"), str(tmp_path / "small")])
    assert same.exit_code == 0 and "warning: every-bin: in both runs the test pairs leave 9 of the 10 bins" in \
        " ".join(same.stderr.split())
    assert "not comparable" not in cli.invoke(main, ["compare", str(tmp_path / "full"), str(tmp_path / "full")]).stderr
