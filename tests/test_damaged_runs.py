"""A damaged run folder is named, never read as whole: predictions.csv cut, grown, changed or missing,
seen by ``hmbench.results.load``, ``hmbench report``, ``hmbench compare`` and ``hmbench run --resume``."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from click.testing import CliRunner, Result

from hmbench import results
from hmbench.cli import main
from tests import fakes

ROWS = 30  # per job, as in the issue: a predictions.csv cut to 12 of its 30 rows


@pytest.fixture(autouse=True)
def fake_plugin():
    with fakes.registered("damage_fakes", (fakes.Oracle, fakes.CountingMean)):
        yield


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    out = tmp_path / "run"
    done = CliRunner().invoke(main, ["run", "-e", "oracle,counting-mean", "-d", f"tiny:{ROWS}", "--resolution",
                                     "16x16", "--out", str(out)])
    assert done.exit_code == 0, done.output
    return out


def _meta(run: Path) -> dict:
    return json.loads((run / "run.json").read_text())


def _parts(run: Path) -> list[dict]:
    return _meta(run)["predictions_parts"]


def cut_to_12_rows(run: Path) -> None:
    """Keep the header and the first 12 rows of the first job (oracle)."""
    csv = run / "predictions.csv"
    data = csv.read_bytes()
    oracle = _parts(run)[1]
    lines = data[oracle["offset"]:].split(b"\n")
    csv.write_bytes(data[:oracle["offset"]] + b"\n".join(lines[:12]) + b"\n")


def grow(run: Path) -> None:
    """Whole rows after the recorded ones (what a killed run's append, or a paste, leaves)."""
    csv = run / "predictions.csv"
    data = csv.read_bytes()
    csv.write_bytes(data + data[_parts(run)[1]["offset"]:])


def alter(run: Path) -> None:
    """One digit of counting-mean's rows changed: the same length, other numbers."""
    csv = run / "predictions.csv"
    data = bytearray(csv.read_bytes())
    mean = _parts(run)[2]
    i = next(i for i in range(mean["offset"] + 40, len(data)) if data[i:i + 1].isdigit())
    data[i] = ord("7") if data[i] != ord("7") else ord("3")
    csv.write_bytes(bytes(data))


def remove(run: Path) -> None:
    (run / "predictions.csv").unlink()


DAMAGE: dict[str, tuple[Callable[[Path], None], list[str]]] = {
    "cut": (cut_to_12_rows, ["cut short", f"18 of the {ROWS} rows of oracle on tiny:{ROWS}",
                             f"all {ROWS} rows of counting-mean on tiny:{ROWS}"]),
    "altered": (alter, ["was changed", f"the rows of counting-mean on tiny:{ROWS} ({ROWS} rows"]),
    "missing": (remove, ["is missing", f"{ROWS} rows of oracle on tiny:{ROWS}", f"{ROWS} rows of counting-mean"]),
}


def _says_what_is_damaged(result: Result, words: list[str]) -> None:
    text = " ".join(result.output.split())  # rich wraps long lines
    assert result.exit_code == 2, result.output
    assert "predictions.csv" in text and "Traceback" not in text
    for word in words:
        assert word in text
    assert "restore predictions.csv from a copy" in text and "hmbench run --estimators oracle,counting-mean" in text
    assert "--out NEW_DIR" in text


@pytest.mark.parametrize("damage", DAMAGE)
def test_load_names_the_damage(run_dir: Path, damage: str) -> None:
    make, words = DAMAGE[damage]
    make(run_dir)
    with pytest.raises(results.DamagedRun) as info:
        results.load(run_dir)
    text = str(info.value)
    assert all(word in text for word in words), text
    assert "restore predictions.csv" in (info.value.hint or "")


@pytest.mark.parametrize("damage", DAMAGE)
def test_report_refuses_a_damaged_run(run_dir: Path, damage: str) -> None:
    make, words = DAMAGE[damage]
    make(run_dir)
    _says_what_is_damaged(CliRunner().invoke(main, ["report", str(run_dir)]), words)


@pytest.mark.parametrize("damage", DAMAGE)
def test_compare_refuses_a_damaged_run(run_dir: Path, tmp_path: Path, damage: str) -> None:
    whole = tmp_path / "whole"
    whole.mkdir()
    for name in ("run.json", "predictions.csv"):
        (whole / name).write_bytes((run_dir / name).read_bytes())
    make, words = DAMAGE[damage]
    make(run_dir)
    result = CliRunner().invoke(main, ["compare", str(whole), str(run_dir)])
    _says_what_is_damaged(result, words)
    assert str(run_dir / "predictions.csv") in result.output and str(whole) not in result.output


@pytest.mark.parametrize("damage", DAMAGE)
def test_resume_refuses_a_damaged_run_and_touches_nothing(run_dir: Path, damage: str) -> None:
    make, words = DAMAGE[damage]
    make(run_dir)
    csv = run_dir / "predictions.csv"
    before = (run_dir / "run.json").read_text(), csv.read_bytes() if csv.exists() else None
    _says_what_is_damaged(CliRunner().invoke(main, ["run", "--resume", str(run_dir)]), words)
    assert ((run_dir / "run.json").read_text(), csv.read_bytes() if csv.exists() else None) == before


def test_a_grown_file_is_read_up_to_the_recorded_rows_everywhere(run_dir: Path, tmp_path: Path) -> None:
    report_before = CliRunner().invoke(main, ["report", str(run_dir)])
    grow(run_dir)
    assert len(results.load(run_dir).predictions) == 2 * ROWS
    report_after = CliRunner().invoke(main, ["report", str(run_dir)])
    assert report_after.exit_code == 0 and report_after.output == report_before.output
    assert CliRunner().invoke(main, ["compare", str(run_dir), str(run_dir)]).exit_code == 0
    resumed = CliRunner().invoke(main, ["run", "--resume", str(run_dir)])
    assert resumed.exit_code == 0, resumed.output
    assert (run_dir / "predictions.csv").stat().st_size == _meta(run_dir)["predictions_bytes"]  # the tail is cut


def test_every_part_is_recorded_in_file_order(run_dir: Path) -> None:
    meta = _meta(run_dir)
    parts = meta["predictions_parts"]
    assert [p.get("estimator") for p in parts] == [None, "oracle", "counting-mean"]
    assert [p["rows"] for p in parts] == [0, ROWS, ROWS]
    assert parts[0]["offset"] == 0 and parts[-1]["offset"] + parts[-1]["bytes"] == meta["predictions_bytes"]
    assert meta["predictions_bytes"] == (run_dir / "predictions.csv").stat().st_size


def _as_old_run(run: Path, keep_bytes: bool) -> None:
    """run.json as an older hmbench wrote it: no parts (and, before that, no predictions_bytes)."""
    meta = _meta(run)
    del meta["predictions_parts"]
    if not keep_bytes:
        del meta["predictions_bytes"]
    (run / "run.json").write_text(json.dumps(meta))


@pytest.mark.parametrize("keep_bytes", [True, False], ids=["with-predictions-bytes", "without"])
def test_an_old_run_loads_and_is_checked_with_what_it_records(run_dir: Path, keep_bytes: bool) -> None:
    _as_old_run(run_dir, keep_bytes)
    assert len(results.load(run_dir).predictions) == 2 * ROWS
    assert CliRunner().invoke(main, ["report", str(run_dir)]).exit_code == 0
    csv = run_dir / "predictions.csv"
    lines = csv.read_bytes().split(b"\n")
    csv.write_bytes(b"\n".join(lines[:13]) + b"\n")  # the header and 12 rows of oracle
    with pytest.raises(results.DamagedRun) as info:
        results.load(run_dir)
    expected = "cut short" if keep_bytes else f"oracle on tiny:{ROWS} has 12 of its {ROWS:,} rows"
    assert expected in str(info.value)


def test_rows_that_do_not_match_a_jobs_metrics_are_named(run_dir: Path) -> None:
    _as_old_run(run_dir, keep_bytes=False)
    csv = run_dir / "predictions.csv"
    lines = csv.read_bytes().split(b"\n")
    csv.write_bytes(b"\n".join(lines[:1] + lines[1:ROWS + 1] * 2 + lines[ROWS + 1:]))  # oracle's rows twice
    with pytest.raises(results.DamagedRun, match=f"oracle on tiny:{ROWS} has {2 * ROWS} of its {ROWS} rows"):
        results.load(run_dir)
