"""A newcomer's run is safe: nothing is lost to a second run, and a run says what it will cost first."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest
from click.testing import CliRunner

import hmbench
from hmbench.cli import main
from hmbench.engine import rates
from hmbench.results import folders

SPEC = "synthetic:lab:test_pairs=16:train_pairs=16"


def _run(*args: str) -> object:
    return CliRunner().invoke(main, ["run", "-d", SPEC, *args])


def _jobs(run_dir: Path) -> list[str]:
    return [job["estimator"] for job in json.loads((run_dir / "run.json").read_text())["results"]]


def test_a_second_run_into_the_same_out_is_refused_and_the_first_is_kept(tmp_path):
    out = tmp_path / "a"
    first = _run("-e", "zero,homography", "--out", str(out))
    assert first.exit_code == 0, first.output
    before = {p.name: p.stat().st_mtime_ns for p in out.rglob("*")}
    second = _run("-e", "zero", "--out", str(out))
    assert second.exit_code == 2, second.output
    assert "already holds a run" in second.output and f"--resume {out}" in second.output
    assert "--overwrite" in second.output
    assert _jobs(out) == ["zero", "homography"]
    assert {p.name: p.stat().st_mtime_ns for p in out.rglob("*")} == before  # not one file touched


def test_overwrite_replaces_the_old_run_whole(tmp_path):
    out = tmp_path / "a"
    assert _run("-e", "zero,homography", "--out", str(out)).exit_code == 0
    (out / "figures" / "stale-by-hand.png").write_bytes(b"x")  # anything of the old run must go
    again = _run("-e", "zero", "--out", str(out), "--overwrite")
    assert again.exit_code == 0, again.output
    assert _jobs(out) == ["zero"]
    assert not (out / "figures" / "stale-by-hand.png").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # nothing left aside
    recorded = json.loads((out / "run.json").read_text())["command"]
    assert "--overwrite" not in recorded  # a --resume must not replay it


def test_a_folder_that_is_not_a_run_is_never_written_into(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "000000.png").write_bytes(b"not really a png")
    for extra in ((), ("--overwrite",)):
        result = _run("-e", "zero", "--out", str(frames), *extra)
        assert result.exit_code == 2 and "holds other files (000000.png)" in result.output, result.output
    assert sorted(p.name for p in frames.iterdir()) == ["000000.png"]


def test_a_wrong_out_fails_before_anything_slow(tmp_path):
    file = tmp_path / "a-file"
    file.write_text("x")
    result = _run("-e", "zero", "--out", str(file))
    assert result.exit_code == 2 and "is a file" in result.output


def test_default_folders_are_unique_within_one_second(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    made = {folders.new_run_dir(None) for _ in range(5)}
    assert len(made) == 5 and all(p.is_dir() and p.parent == Path("results") for p in made)


def test_the_python_api_refuses_too_with_the_hint_in_the_message(tmp_path):
    out = tmp_path / "a"
    hmbench.run(estimators="zero", datasets=SPEC, out=out, quiet=True)
    with pytest.raises(hmbench.HmbenchError) as caught:
        hmbench.run(estimators="zero", datasets=SPEC, out=out, quiet=True)
    assert "already holds a run" in str(caught.value) and "--overwrite" in str(caught.value)
    replaced = hmbench.run(estimators="homography", datasets=SPEC, out=out, overwrite=True, quiet=True)
    assert replaced is not None and list(replaced.results["estimator"]) == ["homography"]


def test_the_python_api_takes_the_flags_names_and_says_did_you_mean(tmp_path, capsys):
    with pytest.raises(hmbench.HmbenchError, match=r"outt.*did you mean out="):
        hmbench.run(estimators="zero", datasets=SPEC, outt=tmp_path / "x")
    with pytest.raises(hmbench.HmbenchError, match=r"hfv.*did you mean hfov="):
        hmbench.predict("clip.mp4", estimator="zero", hfv=90)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        old = hmbench.run(estimators="zero", datasets=SPEC, out_dir=tmp_path / "old", quiet=True)
    assert old is not None and any("is now out=" in str(w.message) for w in caught)
    capsys.readouterr()
    hmbench.run(estimators="zero", datasets=SPEC, out=tmp_path / "q", quiet=True)
    printed = capsys.readouterr()
    assert printed.out == "" and printed.err == ""


def test_dry_run_prints_the_plan_and_writes_nothing(tmp_path):
    out = tmp_path / "never"
    result = _run("-e", "zero,linreg", "--out", str(out), "--dry-run")
    assert result.exit_code == 0, result.output
    assert "linreg" in result.output and "train" in result.output and "nothing was run" in result.output
    assert not out.exists()
    assert not list(Path(hmbench.cache.cache_root()).glob("fitted/*/*"))


def test_a_run_says_what_will_train_and_then_knows_its_time(tmp_path):
    first = _run("-e", "zero,linreg", "--out", str(tmp_path / "a"))
    assert first.exit_code == 0 and "1 train first (linreg)" in first.output, first.output
    plan = _run("-e", "zero,linreg", "--dry-run").output
    assert "cached" in plan and "measured here" in plan and "train first" not in plan


def test_a_training_rate_measured_here_beats_the_typical_one(tmp_path):
    from hmbench.estimator import Estimator

    class Slow(Estimator):
        name = "slow"

        def fit(self, train_pairs):  # pragma: no cover - never called
            pass

        def typical_fit_s(self, profile):
            return 100.0

    slow = Slow()
    typical_s, basis = rates.expected_fit_s(slow, rates.REFERENCE_TRAIN_PAIRS)
    assert basis == "typical × machine" and typical_s > 0
    half_s, _ = rates.expected_fit_s(slow, rates.REFERENCE_TRAIN_PAIRS // 2)  # no profiles: grows with the split
    assert half_s == pytest.approx(typical_s / 2, rel=1e-3)
    rates.record_fit(slow, 7.0, 50)
    rates.record_fit(slow, 30.0, 50)  # a later, slower fit (it also built what others share) does not replace it
    assert rates.expected_fit_s(slow, 100) == (14.0, "measured here")


def test_a_first_run_on_a_new_machine_is_forecast_from_the_reference_rates(tmp_path):
    """No rates measured here (a fresh cache): the built-in estimators' reference times, scaled."""
    plan = _run("-e", "zero,homography,linreg,vgg-flow", "--dry-run").output
    assert "typical × machine" in plan and "expected time unknown" not in plan, plan
    assert "plan: 4 job(s), 2 train first" in plan and "about" in plan, plan


def test_every_built_in_estimator_has_reference_rates():
    from hmbench import plugins
    from hmbench_estimators.cnn.profiles import DEFAULT_PROFILE

    registry = plugins.estimator_registry()
    for name, entry in registry.entries.items():
        if entry.plugin != plugins.BUILTIN_DISTRIBUTION:
            continue
        estimator = entry.load()()
        assert estimator.typical_estimate_s_per_pair() > 0, name
        if estimator.trainable:
            profile = estimator.resolved_config().get("profile", "-")
            assert profile in ("-", DEFAULT_PROFILE) and estimator.typical_fit_s(profile) > 0, name


def test_a_training_that_several_datasets_share_is_forecast_once(tmp_path):
    """--train-on: the jobs of every --datasets entry use one training (the first job's)."""
    plan = _run("-e", "zero,linreg", "--train-on", SPEC, "-d", "synthetic:lab:test_pairs=8:train_pairs=16",
                "--dry-run").output
    line = " ".join(plan.split())
    assert "plan: 4 job(s), 1 train first (linreg), 1 use a cached training" in line, plan


def test_a_run_written_to_a_log_says_each_step_as_it_starts(tmp_path):
    """No progress bar off a terminal: a line as each fit and estimate step starts."""
    result = _run("-e", "zero,linreg", "--out", str(tmp_path / "logged"))
    assert result.exit_code == 0, result.output
    lines = [" ".join(line.split()) for line in result.stderr.splitlines()]
    started = [i for i, line in enumerate(lines) if line.startswith(("fit linreg on", "estimate linreg on"))]
    finished = next(i for i, line in enumerate(lines) if line.startswith("ok linreg on"))
    assert len(started) == 2 and max(started) < finished, result.stderr
