"""`hmbench report`: leaderboard layout, paper reference rows, several runs, bad run directories."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hmbench import results
from hmbench.cli import main
from hmbench.estimator import PaperResult
from hmbench.protocol import Protocol
from hmbench.results import leaderboard
from tests.run_fixtures import write_run

# Degrees per Δt: 0-5 holds 1 and 3, 5-10 holds 7, 10-15 is empty, 20 is overflow (>= 15).
TRUTH = np.array([1.0, 3.0, 7.0, 20.0])
PREDICTIONS = {
    "zero": np.zeros(4),                      # 2.0 ± 1.0 | 7.0 ± 0.0 | – | 20.0 ± 0.0, WME 4.5
    "good": np.array([1.5, 1.5, 9.0, np.nan]),  # 1.0 ± 0.5 | 2.0 ± 0.0 | – | 20.0 ± 0.0, WME 1.5, coverage 75%
    "fair": np.array([0.0, 3.0, 4.0, 20.0]),  # 0.5 ± 0.5 | 3.0 ± 0.0 | – | 0.0 ± 0.0, WME 1.75
}


@pytest.fixture
def cli():
    return CliRunner()


#: What "good" and "fair" re-implement (made-up rows of the paper's Table 1, in its format).
PAPERS = {"good": PaperResult("Flow", 3, tuple((1.0, 0.5) for _ in range(10)), 1.0).to_dict(),
          "fair": PaperResult("Linear Regression", 1, tuple((2.0, 1.0) for _ in range(10)), 2.0).to_dict()}


@pytest.fixture
def run_dir(tmp_path):
    return write_run(tmp_path / "run", PREDICTIONS, truth_deg=TRUTH, failed={"broken": "RuntimeError: boom"},
                     status="failed", papers=PAPERS)


def _table(text: str) -> list[list[str]]:
    """The first Markdown table of ``text`` as cells, header first, alignment row dropped."""
    rows: list[str] = []
    for line in text.splitlines():
        if line.startswith("|"):
            rows.append(line)
        elif rows:
            break
    return [[c.strip() for c in row.strip("|").split(" | ")] for i, row in enumerate(rows) if i != 1]


def test_leaderboard_columns_bins_and_sorting(run_dir):
    text = leaderboard.markdown_report(results.load(run_dir).meta)
    header, *rows = _table(text)
    assert header == ["Estimator", "0-5 (2)", "5-10 (1)", "10-15 (0)", ">=15 (1) †", "WME [95% CI]", "MAE",
                      "Bins used", "Input frames", "Coverage (%)", "ms/pair", "pairs/s"]
    assert [r[0] for r in rows] == ["good", "fair", "zero"]  # by WME: 1.5 < 1.75 < 4.5
    good = rows[0]
    assert good[1:5] == ["1.0 ± 0.5", "2.0 ± 0.0", "–", "20.0 ± 0.0"]
    assert re.fullmatch(r"1\.5 \[\d\.\d, \d\.\d\]", good[5]), good[5]
    assert good[6:10] == ["6.00", "2/3", "2", "75.0"]  # MAE over all four pairs: (0.5 + 1.5 + 2 + 20) / 4
    lo, hi = (float(v) for v in re.findall(r"\d+\.\d", good[5])[1:])
    assert lo <= 1.5 <= hi
    assert "- `broken`: failed — RuntimeError: boom" in text


def test_header_states_what_makes_the_numbers_reproducible(tmp_path):
    run = write_run(tmp_path / "run", PREDICTIONS, truth_deg=TRUTH, limit=300)
    text = leaderboard.markdown_report(results.load(run).meta)
    for needle in ("Dataset `toy`: fingerprint `f00dfeed`", "Δt = 5 frames, frames resized to 128×128",
                   "Seed: 0; bootstrap resamples: 200", "Limit: first 300 pairs per split",
                   "torch 2.13.0", "Git commit: `abc123`", "CPU: Test CPU, 2 logical CPUs; torch threads 2",
                   "Date: ", "## toy (fingerprint `f00dfeed`, first 300 pairs per split)"):
        assert needle in text, needle


def test_paper_rows_are_a_separate_labelled_table(run_dir):
    text = leaderboard.markdown_report(results.load(run_dir).meta, with_paper=True)
    ours, paper = text.split("## Reference: the paper's Table 1 (not hmbench results)")
    assert "(paper)" not in ours
    assert "reported by Tsutsui et al. 2018 on their private child-parent lab dataset; not comparable pair for pair" \
        in paper
    lines = [line for line in paper.splitlines() if line.startswith("|")]
    assert lines[0].startswith("| Reported in the paper | 0-5 (7261) | 5-10 (790) |") and lines[0].endswith("| WME |")
    # The rows the runs' estimators declare, in the paper's order, naming the estimator.
    assert lines[2].startswith("| Linear Regression (paper; `fair`) | 2.0 ± 1.0 |")
    assert lines[3].startswith("| Flow (paper; `good`) | 1.0 ± 0.5 |") and len(lines) == 4
    assert "another protocol" in paper  # the fixture's bins are not the paper's
    assert "(paper" not in leaderboard.markdown_report(results.load(run_dir).meta)


def test_a_run_without_paper_methods_gets_a_reference_table_that_says_so(tmp_path):
    run = write_run(tmp_path / "run", {"zero": np.zeros(4)}, truth_deg=TRUTH, protocol=Protocol())
    paper = leaderboard.markdown_report(results.load(run).meta, with_paper=True).split("## Reference")[1]
    assert "None of these estimators re-implements a method of the paper" in paper
    assert "another protocol" not in paper


def test_report_cli_writes_markdown_with_figures(cli, run_dir, tmp_path):
    out = tmp_path / "reports" / "toy.md"
    result = cli.invoke(main, ["report", str(run_dir), "--out", str(out), "--with-paper"])
    assert result.exit_code == 0, result.output
    text = out.read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert links and all((out.parent / link).is_file() for link in links)
    assert all(link.startswith("toy-figures/") for link in links)
    assert "Figure not drawn: Mode of the optical-flow magnitude" in text  # the fixture's dataset cannot reopen
    assert "## Reference: the paper's Table 1" in text


def test_report_cli_to_stdout_without_figures(cli, run_dir):
    result = cli.invoke(main, ["report", str(run_dir)])
    assert result.exit_code == 0 and "| good | 1.0 ± 0.5 |" in result.stdout and "![" not in result.stdout
    result = cli.invoke(main, ["report", str(run_dir), "--figures"])
    assert result.exit_code == 2 and "--figures needs --out" in result.output


def test_several_runs_give_one_leaderboard_per_dataset(cli, tmp_path):
    a = write_run(tmp_path / "a", {"zero": np.zeros(4)}, truth_deg=TRUTH)
    b = write_run(tmp_path / "b", {"good": PREDICTIONS["good"]}, truth_deg=TRUTH)
    other = write_run(tmp_path / "c", {"zero": np.zeros(4)}, truth_deg=TRUTH, limit=10)
    result = cli.invoke(main, ["report", str(a), str(b), str(other)])
    assert result.exit_code == 0, result.output
    text = result.stdout
    assert "### Run `a`" in text and "### Run `b`" in text
    first = text.split("## toy (fingerprint `f00dfeed`)")[1]
    assert [r[0] for r in _table(first)[1:]] == ["good (b)", "zero (a)"]
    # Another --limit scored other pairs: its own leaderboard, not rows mixed into the first.
    assert "## toy (fingerprint `f00dfeed`, first 10 pairs per split)" in text
    assert len(leaderboard.dataset_groups([(t, results.load(d).meta) for t, d in (("a", a), ("c", other))])) == 2


def test_report_refuses_runs_of_different_protocols(cli, tmp_path):
    a = write_run(tmp_path / "a", {"zero": np.zeros(4)}, truth_deg=TRUTH)
    b = write_run(tmp_path / "b", {"zero": np.zeros(4)}, truth_deg=TRUTH,
                  protocol=Protocol(frame_step=3, bin_edges_deg=(0.0, 5.0, 10.0, 15.0)))
    result = cli.invoke(main, ["report", str(a), str(b)])
    assert result.exit_code == 2
    assert f"{b / 'run.json'} was scored under another protocol" in result.output
    assert "Traceback" not in result.output


def _corrupt(run_dir: Path, how: str) -> Path:
    run_json = run_dir / "run.json"
    if how == "missing run.json":
        run_json.unlink()
        return run_json
    if how == "missing predictions.csv":
        (run_dir / "predictions.csv").unlink()
        return run_dir / "predictions.csv"
    if how == "half-written":
        text = run_json.read_text()
        run_json.write_text(text[: len(text) // 2])
        return run_json
    if how == "newer schema":
        doc = json.loads(run_json.read_text())
        doc["schema_version"] = results.SCHEMA_VERSION + 1
        run_json.write_text(json.dumps(doc))
        return run_json
    raise AssertionError(how)


@pytest.mark.parametrize("how", ["missing run.json", "missing predictions.csv", "half-written", "newer schema"])
def test_bad_run_directory_is_one_clear_error_naming_the_file(cli, run_dir, how):
    path = _corrupt(run_dir, how)
    result = cli.invoke(main, ["report", str(run_dir)])
    assert result.exit_code == 2
    error_lines = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(error_lines) == 1 and str(path) in result.output.replace("\n", "")
    assert "Traceback" not in result.output


def test_missing_run_directory(cli, tmp_path):
    result = cli.invoke(main, ["report", str(tmp_path / "nowhere")])
    assert result.exit_code == 2 and "nowhere" in result.output
