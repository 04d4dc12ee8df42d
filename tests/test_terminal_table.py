"""The leaderboard in a terminal of any width, piped as plain text, and as JSON, CSV and Markdown for scripts."""

import csv
import io
import json
import re

import numpy as np
import pytest
from click.testing import CliRunner
from rich.console import Console

from hmbench import results
from hmbench.cli import main
from hmbench.protocol import Protocol
from hmbench.results import board, leaderboard, terminal
from tests.run_fixtures import write_run

PROTOCOL = Protocol()  # the paper's ten bins of 5° per Δt and the overflow
WIDTHS = (60, 80, 100, 120, 160, 200, 240)
LONG_NAME = "a-third-party-estimator-with-a-long-name"  # 40 characters
KEY_HEADERS = ("Estimator", "WME [95% CI]", "MAE", "Coverage (%)", "pairs/s")
BOX = re.compile("[\u2500-\u257f]")  # box-drawing characters


def _truth(n: int = 220) -> np.ndarray:
    """Degrees per Δt over every bin and the overflow: 0.125, 0.375, ... up to 55."""
    return (np.arange(n) + 0.5) * 55.0 / n


def _predictions(truth: np.ndarray, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    preds = {name: truth + rng.normal(0.0, 1.0 + i, truth.size) for i, name in enumerate(names)}
    preds["zero"] = np.zeros_like(truth)
    return preds


@pytest.fixture
def full_run(tmp_path):
    """Built-in names of several lengths over every bin of the paper's protocol."""
    truth = _truth()
    names = ("kornia-rotation-clip", "vgg-flow-double-visual", "homography")
    return write_run(tmp_path / "full", _predictions(truth, names), truth_deg=truth, protocol=PROTOCOL,
                     speeds={"kornia-rotation-clip": 233.0, "homography": 566.0, "zero": 2435469.0})


@pytest.fixture
def long_run(tmp_path):
    truth = _truth()
    return write_run(tmp_path / "long", _predictions(truth, (LONG_NAME, "linreg")), truth_deg=truth,
                     protocol=PROTOCOL)


def _board(run_dir) -> board.Board:
    return board.build([(None, results.load(run_dir).meta)], "toy")


def _render(b: board.Board, width: int) -> str:
    console = Console(width=width, record=True, file=io.StringIO())
    console.print(terminal.fitted(b, width, see_all="hmbench report RUN_DIR, or --format md"))
    return console.export_text()


def _header(rendered: str) -> str:
    """The table's header lines (between the title or the notice and the rule under the header), joined."""
    lines = rendered.splitlines()
    rule = next(i for i, line in enumerate(lines) if line.startswith("━━━"))
    start = max(i + 1 for i, line in enumerate(lines[:rule]) if line.rstrip().endswith(("sorted by WME", "every bin.")))
    return " ".join(lines[start:rule])


def _shows(header: str, column_header: str) -> bool:
    """Whether every word of a column's header is in the rendered header (headers wrap at spaces)."""
    return all(re.search(rf"(^|\s){re.escape(word)}(\s|$)", header) for word in column_header.split())


def test_at_100_columns_the_key_columns_and_whole_names_show_and_the_caption_says_the_bins_were_left_out(full_run):
    rendered = _render(_board(full_run), 100)
    assert max(len(line) for line in rendered.splitlines()) <= 100
    assert "…" not in rendered
    header = _header(rendered)
    assert all(_shows(header, h) for h in KEY_HEADERS)
    assert not re.search(r"\d+-\d+|>=50", header)  # no bin column
    lines = rendered.splitlines()
    for name in ("kornia-rotation-clip", "vgg-flow-double-visual", "homography", "zero"):
        assert any(re.match(rf"{re.escape(name)}\s+\d", line) for line in lines), name  # whole, then its WME
    words = " ".join(rendered.split())  # the caption wraps at the terminal's width
    assert "Left out to fit 100 columns: the 11 bins (mean ± std per ground-truth bin)" in words
    assert "Every column: hmbench report RUN_DIR, or --format md." in words


def test_at_240_columns_every_column_shows(full_run):
    b = _board(full_run)
    rendered = _render(b, 240)
    assert max(len(line) for line in rendered.splitlines()) <= 240
    header = _header(rendered)
    assert all(_shows(header, c.header) for c in b.columns) and len(b.columns) == 19
    assert "Left out" not in rendered


@pytest.mark.parametrize("width", WIDTHS)
@pytest.mark.parametrize("which", ["full", "long"])
def test_every_width_fits_and_never_cuts_a_name(which, width, full_run, long_run):
    b = _board(full_run if which == "full" else long_run)
    rendered = _render(b, width)
    lines = rendered.splitlines()
    assert max(len(line) for line in lines) <= width
    assert "…" not in rendered
    for row in b.rows:  # the whole name on one line, and its WME (at least its value) beside or under it
        at = next(i for i, line in enumerate(lines) if re.match(rf"{re.escape(row.name)}(\s|$)", line))
        assert board.fmt_1dp(row.scores.wme_deg) in " ".join(lines[at:at + 2])


@pytest.mark.parametrize("which", ["full", "long"])
def test_a_wider_terminal_never_shows_fewer_columns(which, full_run, long_run):
    b = _board(full_run if which == "full" else long_run)
    shown = [len(terminal.choose_columns(b, width)) for width in range(60, 300, 5)]
    assert shown == sorted(shown) and shown[-1] == len(b.columns)


def test_a_forty_character_name_keeps_a_table_and_wraps_the_other_cells(long_run):
    b = _board(long_run)
    assert max(len(r.name) for r in b.rows) == 40
    rendered = _render(b, 80)
    assert "━━━" in rendered  # still a table
    assert any(re.match(rf"{re.escape(LONG_NAME)}\s+\d", line) for line in rendered.splitlines())
    narrow = _render(b, 60)  # no room for a table: one line per estimator, its key values under it
    assert LONG_NAME in narrow.splitlines() and "WME [95% CI]" in narrow


def test_plain_text_has_every_column_aligned_one_line_per_row_and_no_box_drawing(full_run):
    b = _board(full_run)
    text = terminal.plain(b)
    assert not BOX.search(text) and "\x1b" not in text
    lines = text.splitlines()
    header = next(line for line in lines if line.startswith("Estimator"))
    assert re.split(r"\s{2,}", header) == [c.header for c in b.columns]
    rows = lines[lines.index(header) + 1:][:len(b.rows)]
    for line, row in zip(rows, b.rows):  # one line per row, its cells split by two spaces or more
        assert re.split(r"\s{2,}", line) == [c.cell(row) for c in b.columns]


def _run_numbers(run_dir) -> dict[str, dict]:
    """run.json's jobs by estimator."""
    return {job["estimator"]: job for job in results.load(run_dir).meta["results"]}


def _check_json(text: str, run_dir) -> None:
    (group,) = json.loads(text)
    jobs = _run_numbers(run_dir)
    assert group["dataset"] == "toy" and group["fingerprint"] == "f00dfeed" and group["comparable"] is True
    assert [b["label"] for b in group["bins"]] == PROTOCOL.bin_labels()
    ranked = [r for r in group["rows"] if r["status"] == "ok"]
    assert [r["rank"] for r in ranked] == list(range(1, len(ranked) + 1))
    assert [r["wme_deg"] for r in ranked] == sorted(r["wme_deg"] for r in ranked)
    for row in ranked:
        metrics, timing = jobs[row["estimator"]]["metrics"], jobs[row["estimator"]]["timing"]
        assert row["wme_deg"] == metrics["wme_deg"] and row["mae_deg"] == metrics["mae_deg"]
        assert [row["wme_ci95_lo_deg"], row["wme_ci95_hi_deg"]] == metrics["wme_ci95_deg"]
        assert row["coverage_pct"] == pytest.approx(100 * metrics["coverage"])
        assert row["pairs_per_s"] == timing["pairs_per_s"] and row["ms_per_pair"] == timing["ms_per_pair_wall"]
        assert row["per_bin"] == metrics["per_bin"] and row["overflow"] == metrics["overflow"]
        assert row["bins_used"] == metrics["nonempty_bins"] == 10 and row["pairs"] == metrics["n"]
    (broken,) = [r for r in group["rows"] if r["status"] != "ok"]
    assert broken["estimator"] == "broken" and broken["reason"] == "RuntimeError: boom" and broken["wme_deg"] is None


def _check_csv(text: str, run_dir) -> None:
    rows = list(csv.DictReader(io.StringIO(text)))
    jobs = _run_numbers(run_dir)
    assert {r["estimator"] for r in rows} == set(jobs)
    for row in rows:
        assert row["dataset"] == "toy" and row["empty_bins"] == "0"
        if row["status"] != "ok":
            assert row["wme_deg"] == "" and row["reason"]
            continue
        metrics = jobs[row["estimator"]]["metrics"]
        assert float(row["wme_deg"]) == metrics["wme_deg"] and float(row["mae_deg"]) == metrics["mae_deg"]
        assert float(row["wme_ci95_hi_deg"]) == metrics["wme_ci95_deg"][1]
        assert int(row["bin_45_50_count"]) == metrics["per_bin"][-1]["count"]
        assert float(row["bin_0_5_mae_deg"]) == metrics["per_bin"][0]["mae_deg"]
        assert int(row["overflow_count"]) == metrics["overflow"]["count"]


@pytest.fixture
def scored_run(tmp_path):
    truth = _truth()
    return write_run(tmp_path / "run", _predictions(truth, ("homography", "linreg")), truth_deg=truth,
                     protocol=PROTOCOL, failed={"broken": "RuntimeError: boom\nmore"}, status="failed")


def test_report_formats_parse_and_agree_with_run_json(scored_run):
    cli = CliRunner()
    for fmt, check in (("json", _check_json), ("csv", _check_csv)):
        result = cli.invoke(main, ["report", str(scored_run), "--format", fmt])
        assert result.exit_code == 0, result.output
        check(result.stdout, scored_run)
    md = cli.invoke(main, ["report", str(scored_run), "--format", "md"])
    assert md.exit_code == 0 and md.stdout == leaderboard.markdown_report(results.load(scored_run).meta) + "\n"
    table = cli.invoke(main, ["report", str(scored_run), "--format", "table"])  # piped: plain
    assert table.exit_code == 0 and not BOX.search(table.stdout) and "homography" in table.stdout
    refused = cli.invoke(main, ["report", str(scored_run), "--format", "json", "--with-paper"])
    assert refused.exit_code == 2 and "--with-paper" in refused.output


def test_run_prints_its_leaderboard_in_each_format_and_messages_on_stderr(tmp_path):
    cli = CliRunner()
    base = ["run", "-e", "zero", "-d", "synthetic:lab:test_pairs=8"]
    piped = cli.invoke(main, [*base, "--out", str(tmp_path / "table")])
    assert piped.exit_code == 0, piped.output
    assert not BOX.search(piped.stdout) and "\x1b" not in piped.stdout
    header = next(line for line in piped.stdout.splitlines() if line.startswith("Estimator"))
    assert "WME [95% CI]" in header and "0-5 (" in header  # piped: every column
    for fmt in ("json", "csv", "md"):
        out = tmp_path / fmt
        result = cli.invoke(main, [*base, "--format", fmt, "--out", str(out)])
        assert result.exit_code == 0, result.output
        assert "hmbench" in result.stderr and "results:" in result.stderr  # messages stay on stderr
        meta = results.load(out).meta
        (job,) = meta["results"]
        if fmt == "json":
            (group,) = json.loads(result.stdout)
            assert group["rows"][0]["wme_deg"] == job["metrics"]["wme_deg"]
        elif fmt == "csv":
            (row,) = csv.DictReader(io.StringIO(result.stdout))
            assert float(row["wme_deg"]) == job["metrics"]["wme_deg"]
        else:
            assert result.stdout == leaderboard.markdown_report(meta)


def test_python_run_takes_the_format_as_the_command_does(tmp_path, capsys):
    import hmbench

    run = hmbench.run("zero", "synthetic:lab:test_pairs=8", format="csv", out=tmp_path / "py")
    (row,) = csv.DictReader(io.StringIO(capsys.readouterr().out))
    assert float(row["wme_deg"]) == run.meta["results"][0]["metrics"]["wme_deg"]
