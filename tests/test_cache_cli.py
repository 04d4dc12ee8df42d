"""``hmbench cache`` and ``hmbench cache clear`` on a made-up cache tree, and a run after a clear."""

import json
import os
import time

import pytest
from click.testing import CliRunner

import hmbench
from hmbench import cache, plugins
from hmbench.cli import main
from hmbench.engine import runner
from hmbench.protocol import Protocol
from tests import fakes

DAY_S = 86400.0


@pytest.fixture
def cli():
    return CliRunner()


@pytest.fixture
def root(tmp_path, monkeypatch):
    """An empty cache root of this test's own."""
    path = tmp_path / "cache"
    monkeypatch.setenv(cache.CACHE_ENV, str(path))
    return path


def _make_entry(root, relative, age_s, files=(("data.bin", 5000),)):
    """A folder entry ``root/relative`` holding ``files`` ((name, bytes) pairs), last written ``age_s`` ago."""
    folder = root / relative
    folder.mkdir(parents=True)
    for name, size in files:
        (folder / name).write_bytes(os.urandom(size))
    when_s = time.time() - age_s
    for path in (*folder.iterdir(), folder):
        os.utime(path, (when_s, when_s))
    return folder


@pytest.fixture
def tree(root):
    """Entries of several kinds and ages, by a short label."""
    return {
        "fitted-vgg": _make_entry(root, "fitted/vgg-flow/k1", 10 * DAY_S, [("model.pt", 20000)]),
        "fitted-mean": _make_entry(root, "fitted/counting-mean/k2", 1 * DAY_S, [("state.json", 100)]),
        "training-vgg": _make_entry(root, "cnn-training/vgg-flow/k3", 3 * 3600, [("resume.pt", 8000)]),
        "data": _make_entry(root, "cnn-data/k4", 5 * DAY_S, [("meta.json", 50), ("flow.u8", 60000)]),
        "data-writing": _make_entry(root, "cnn-data/.k5.x7", 60, [("flow.u8", 30000)]),
        "data-left-over": _make_entry(root, "cnn-data/.k6.y8", 2 * DAY_S, [("flow.u8", 30000)]),
        "frames": _make_entry(root, "synthetic-frames/k7", 0, [("images.u8", 40000), ("done.u8", 10)]),
    }


def _listing(cli):
    result = cli.invoke(main, ["cache", "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def _remaining(tree):
    return {label for label, path in tree.items() if path.exists()}


def test_list_json_gives_kind_estimator_size_age_state_and_total(cli, tree, root):
    listing = _listing(cli)
    rows = {row["path"]: row for row in listing["entries"]}
    assert set(rows) == {str(p) for p in tree.values()}
    assert listing["root"] == str(root)
    vgg = rows[str(tree["fitted-vgg"])]
    assert (vgg["kind"], vgg["estimator"], vgg["key"], vgg["state"]) == ("fitted", "vgg-flow", "k1", "complete")
    assert vgg["size_bytes"] >= 20000
    assert vgg["age_s"] == pytest.approx(10 * DAY_S, abs=60)
    data = rows[str(tree["data"])]
    assert (data["kind"], data["estimator"], data["size_bytes"] >= 60050) == ("cnn-data", None, True)
    assert rows[str(tree["training-vgg"])]["estimator"] == "vgg-flow"
    assert rows[str(tree["data-writing"])]["state"] == "in-progress"
    assert rows[str(tree["data-left-over"])]["state"] == "partial"
    assert listing["total_bytes"] == sum(r["size_bytes"] for r in rows.values())


def test_the_table_shows_human_sizes_ages_and_the_total(cli, tree):
    result = cli.invoke(main, ["cache"])
    assert result.exit_code == 0, result.output
    assert "10 d" in result.stdout and "3 h" in result.stdout and "1 min" in result.stdout
    assert "7 entries" in result.stdout and "kB in total" in result.stdout


def test_a_name_folder_is_told_from_an_entry_by_what_it_holds(root):
    _make_entry(root, "new-kind/some-tool/key-a", 0)  # a folder of folders: a name folder
    _make_entry(root, "new-kind/key-b", 0)  # holds a file: an entry
    (root / "new-kind" / "emptied-tool").mkdir()  # holds nothing: skipped
    found = {(e.estimator, e.key) for e in cache.cache_entries()}
    assert found == {("some-tool", "key-a"), (None, "key-b")}


def test_clear_by_estimator_removes_its_entries_of_every_kind(cli, tree):
    result = cli.invoke(main, ["cache", "clear", "vgg-flow"])
    assert result.exit_code == 0, result.output
    assert _remaining(tree) == set(tree) - {"fitted-vgg", "training-vgg"}
    assert "removed 2 entries, freed" in result.output
    assert str(tree["fitted-vgg"]) in result.stdout


def test_clear_by_kind_keeps_an_entry_another_run_is_writing(cli, tree):
    result = cli.invoke(main, ["cache", "clear", "cnn-data"])
    assert result.exit_code == 0, result.output
    assert _remaining(tree) == set(tree) - {"data", "data-left-over"}
    assert "kept 1 in-progress entry" in result.output


def test_clear_kind_slash_estimator_is_that_kind_of_that_estimator_only(cli, tree):
    assert cli.invoke(main, ["cache", "clear", "fitted/vgg-flow"]).exit_code == 0
    assert _remaining(tree) == set(tree) - {"fitted-vgg"}


def test_older_than_keeps_newer_entries(cli, tree):
    result = cli.invoke(main, ["cache", "clear", "--older-than", "4"])
    assert result.exit_code == 0, result.output
    assert _remaining(tree) == set(tree) - {"fitted-vgg", "data"}
    assert cli.invoke(main, ["cache", "clear", "fitted", "--older-than", "0.5"]).exit_code == 0
    assert _remaining(tree) == set(tree) - {"fitted-vgg", "data", "fitted-mean"}


def test_dry_run_removes_nothing_and_says_what_would_go(cli, tree):
    result = cli.invoke(main, ["cache", "clear", "--all", "--dry-run"])
    assert result.exit_code == 0, result.output
    assert _remaining(tree) == set(tree)
    assert "would remove 6 entries" in result.output and str(tree["frames"]) in result.stdout


def test_clear_without_a_selection_removes_nothing_and_asks_for_all(cli, tree):
    result = cli.invoke(main, ["cache", "clear"])
    assert result.exit_code == 2 and "--all" in result.output
    assert _remaining(tree) == set(tree)
    assert cli.invoke(main, ["cache", "clear", "fitted", "--all"]).exit_code == 2
    assert _remaining(tree) == set(tree)


def test_clear_all_spares_in_progress_entries_unless_asked(cli, tree):
    assert cli.invoke(main, ["cache", "clear", "--all"]).exit_code == 0
    assert _remaining(tree) == {"data-writing"}
    assert cli.invoke(main, ["cache", "clear", "--all", "--include-in-progress"]).exit_code == 0
    assert _remaining(tree) == set()
    assert _listing(cli)["entries"] == []


def test_a_failed_removal_is_reported_the_rest_go_on_and_the_exit_code_is_1(cli, tree, monkeypatch):
    rename = os.rename

    def refuse_one(source, target):
        if os.fspath(source) == str(tree["fitted-vgg"]):
            raise PermissionError(13, "Permission denied", os.fspath(source))
        rename(source, target)

    monkeypatch.setattr(cache.os, "rename", refuse_one)
    result = cli.invoke(main, ["cache", "clear", "fitted"])
    assert result.exit_code == 1
    assert "not removed" in result.output and "Permission denied" in result.output
    assert _remaining(tree) == set(tree) - {"fitted-mean"}


def test_a_name_that_matches_nothing_is_an_error_unless_it_is_an_estimator(cli, tree):
    typo = cli.invoke(main, ["cache", "clear", "vgg-flw"])
    assert typo.exit_code == 2 and "vgg-flw" in typo.output and "vgg-flow" in typo.output
    nothing_cached = cli.invoke(main, ["cache", "clear", "homography"])
    assert nothing_cached.exit_code == 0 and "removed 0 entries" in nothing_cached.output
    assert _remaining(tree) == set(tree)


def test_links_are_listed_but_never_followed_or_removed(cli, root, tmp_path):
    outside = _make_entry(tmp_path, "precious", 10 * DAY_S)
    (root / "cnn-data").mkdir(parents=True)
    (root / "cnn-data" / "linked").symlink_to(outside)
    (root / "fitted").symlink_to(tmp_path)  # a linked kind folder is not walked either
    assert [r["state"] for r in _listing(cli)["entries"]] == ["link"]
    result = cli.invoke(main, ["cache", "clear", "--all"])
    assert result.exit_code == 0 and "kept 1 link" in result.output
    assert (outside / "data.bin").is_file() and (root / "cnn-data" / "linked").is_symlink()


def test_remove_entry_refuses_paths_outside_the_cache_or_through_links(root, tmp_path):
    outside = cache.CacheEntry("fitted", None, "x", _make_entry(tmp_path, "elsewhere/x", 0), 0, 0.0)
    with pytest.raises(hmbench.HmbenchError, match="outside"):
        cache.remove_entry(outside)
    kind_folder = cache.CacheEntry("fitted", None, "fitted", _make_entry(root, "fitted", 0), 0, 0.0)
    with pytest.raises(hmbench.HmbenchError, match="not a cache entry"):
        cache.remove_entry(kind_folder)
    (root / "linked-kind").symlink_to(tmp_path / "elsewhere")
    through_link = cache.CacheEntry("linked-kind", None, "x", root / "linked-kind" / "x", 0, 0.0)
    with pytest.raises(hmbench.HmbenchError, match="through a link"):
        cache.remove_entry(through_link)
    assert (tmp_path / "elsewhere" / "x" / "data.bin").is_file() and (root / "fitted" / "data.bin").is_file()


def test_an_interrupted_removal_leaves_only_a_partial_entry(root, monkeypatch):
    _make_entry(root, "fitted/vgg-flow/k1", 2 * DAY_S, [("a", 10), ("b", 10)])
    [entry] = cache.cache_entries()

    def interrupted(path, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cache.shutil, "rmtree", interrupted)
    with pytest.raises(KeyboardInterrupt):
        cache.remove_entry(entry)
    [left] = cache.cache_entries()
    assert not entry.path.exists()  # no reader finds a half entry under the real name
    assert left.key.startswith(".k1.") and left.partial


@pytest.fixture
def fake_plugin():
    with fakes.registered("cache_cli_fakes", (fakes.CountingMean,)):
        yield


def _run_counting_mean(tmp_path):
    plan = runner.RunPlan(estimators=plugins.estimator_registry().select("counting-mean"),
                          datasets=[(plugins.dataset_registry().get("tiny"), "12")],
                          protocol=Protocol(width=16, height=16), out_dir=tmp_path / "run")
    status, results = runner.run(plan)
    assert status == "complete" and results[0].status == "ok"
    return results[0].timing["fit_cache"]


def test_a_cleared_fitted_state_is_simply_refitted(cli, root, tmp_path, fake_plugin):
    fakes.CountingMean.fits = 0
    assert _run_counting_mean(tmp_path) == "miss"
    assert _run_counting_mean(tmp_path) == "hit"
    entries = _listing(cli)["entries"]
    [row] = [e for e in entries if e["kind"] == "fitted"]
    assert (row["kind"], row["estimator"]) == ("fitted", "counting-mean")
    assert {e["kind"] for e in entries} == {"fitted", "rates"}  # the run's measured times, for the next forecast
    result = cli.invoke(main, ["cache", "clear", "counting-mean"])
    assert result.exit_code == 0 and "removed 1 entry" in result.output
    assert _run_counting_mean(tmp_path) == "miss"
    assert fakes.CountingMean.fits == 2
