"""The command line as a user meets it: exit codes, one-line errors, outputs."""

import json

import pytest
from click.testing import CliRunner

import hmbench
from hmbench.cli import main


@pytest.fixture
def cli():
    return CliRunner()


def test_version(cli):
    result = cli.invoke(main, ["--version"])
    assert result.exit_code == 0 and hmbench.__version__ in result.output


def test_unknown_estimator_is_a_usage_error_with_did_you_mean(cli, tmp_path):
    result = cli.invoke(main, ["run", "--estimators", "homograpy", "--out", str(tmp_path / "r")])
    assert result.exit_code == 2
    assert "unknown estimator 'homograpy'" in result.output
    assert "did you mean 'homography'" in result.output
    assert "Traceback" not in result.output


def test_unknown_dataset_lists_the_valid_ones(cli, tmp_path):
    result = cli.invoke(main, ["run", "--datasets", "nope", "--out", str(tmp_path / "r")])
    assert result.exit_code == 2
    assert "synthetic" in result.output


def test_repeated_datasets_add_up(cli, tmp_path):
    out = tmp_path / "r"
    result = cli.invoke(main, ["run", "-e", "zero", "-d", "synthetic:lab:test_pairs=8", "-d",
                               "synthetic:blank:test_pairs=6", "--out", str(out)])
    assert result.exit_code == 0, result.output
    datasets = [job["dataset"] for job in json.loads((out / "run.json").read_text())["results"]]
    assert datasets == ["synthetic:lab:test_pairs=8", "synthetic:blank:test_pairs=6"]


def test_bad_resolution_is_a_usage_error(cli, tmp_path):
    result = cli.invoke(main, ["run", "--resolution", "big", "--out", str(tmp_path / "r")])
    assert result.exit_code == 2 and "WIDTHxHEIGHT" in result.output


def test_list_json_shows_needs_and_plugin(cli):
    result = cli.invoke(main, ["list", "--json"])
    rows = {r["name"]: r for r in json.loads(result.output)}
    assert rows["homography"]["needs"] == ["camera"]
    assert rows["zero"]["plugin"] == "hmbench"


def test_plugins_lists_the_builtins(cli):
    result = cli.invoke(main, ["plugins", "--json"])
    assert result.exit_code == 0
    assert {r["name"] for r in json.loads(result.output)} >= {"builtin_estimators", "builtin_datasets"}


def test_report_of_a_missing_run_names_the_file(cli, tmp_path):
    result = cli.invoke(main, ["report", str(tmp_path / "nowhere")])
    assert result.exit_code == 2
    assert "nowhere" in result.output


def test_option_reaches_one_estimator_and_a_bad_one_is_refused_before_the_run(cli, tmp_path):
    ok = cli.invoke(main, ["run", "-e", "kornia-rotation,zero", "-d", "synthetic:lab:test_pairs=30", "--limit", "8",
                           "--option", "kornia-rotation.assume_hfov_deg=70", "--out", str(tmp_path / "a")])
    assert ok.exit_code == 0, ok.output
    meta = json.loads((tmp_path / "a" / "run.json").read_text())
    assert meta["results"][0]["estimator_info"]["config"]["assume_hfov_deg"] == 70
    bad = cli.invoke(main, ["run", "-e", "kornia-rotation,zero", "-d", "synthetic:lab:test_pairs=30", "--limit", "8",
                            "--option", "kornia-rotation.no_such_option=1", "--out", str(tmp_path / "b")])
    assert bad.exit_code == 2 and "kornia-rotation has no option 'no_such_option'" in bad.output
    assert not (tmp_path / "b").exists()


def test_option_must_name_a_selected_estimator(cli, tmp_path):
    result = cli.invoke(main, ["run", "-e", "zero", "--option", "homography.x=1", "--out", str(tmp_path / "r")])
    assert result.exit_code == 2 and "not among the selected" in result.output
