"""``--profile``, ``--weights``, ``--seed`` reach learned estimators; ``hmbench train`` fills the cache."""

import json
import types

import pytest
from click.testing import CliRunner

import hmbench
from hmbench import cache, plugins
from hmbench.cli import main
from hmbench.engine import options
from hmbench.registry import Entry
from tests import fakes

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY_RUN = ["--datasets", "tiny:48", "--resolution", "32x32", "--profile", "tiny"]


@pytest.fixture(autouse=True)
def tiny_dataset():
    module = types.ModuleType("cnn_test_plugin")
    module.register_datasets = hmbench.hookimpl(lambda register: register(fakes.TinyDataset))
    plugins.register_plugin(module, "cnn_test_plugin", "cnn-test-dist")
    yield
    plugins.unregister_plugin("cnn_test_plugin")


@pytest.fixture
def cli():
    return CliRunner()


def _jobs(out_dir):
    return {j["estimator"]: j for j in json.loads((out_dir / "run.json").read_text())["results"]}


class _TakesProfile(hmbench.Estimator):
    name = "takes-profile"

    def __init__(self, profile="cpu", seed=0):
        super().__init__(profile=profile, seed=seed)


def test_options_go_only_to_factories_that_name_them():
    given = {"*": {"profile": "tiny", "seed": 3}, "takes-profile": {"seed": 4}}
    takes = options.construct_estimator(Entry("takes-profile", "estimator", _TakesProfile, "p"), given)
    assert takes.config == {"profile": "tiny", "seed": 4}
    mean = options.construct_estimator(Entry("counting-mean", "estimator", fakes.CountingMean, "p"), given)
    assert mean.config == {}  # **config does not swallow options meant for others


def test_run_trains_with_the_profile_and_records_it(cli, tmp_path):
    out = tmp_path / "run"
    result = cli.invoke(main, ["run", "-e", "vgg-flow,zero", *TINY_RUN, "--out", str(out)])
    assert result.exit_code == 0, result.output
    job = _jobs(out)["vgg-flow"]
    assert job["status"] == "ok" and job["timing"]["fit_cache"] == "miss"
    assert job["estimator_info"]["training"]["name"] == "tiny"
    assert job["estimator_info"]["config"] == {"profile": "tiny", "weights": None, "seed": 0}
    assert "vgg-flow epoch 4/4" in result.output  # per-epoch lines on stderr


def test_train_then_run_uses_the_cache(cli, tmp_path):
    result = cli.invoke(main, ["train", "vgg-flow,vgg-double-visual,zero", *TINY_RUN])
    assert result.exit_code == 0, result.output
    assert "miss" in result.output and "skipped" in result.output  # zero has nothing to train
    out = tmp_path / "run"
    result = cli.invoke(main, ["run", "-e", "vgg-flow,vgg-double-visual", *TINY_RUN, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert {j["timing"]["fit_cache"] for j in _jobs(out).values()} == {"hit"}


def test_weights_replace_training_and_a_mismatch_fails_that_job(cli, tmp_path):
    assert cli.invoke(main, ["train", "vgg-flow", *TINY_RUN]).exit_code == 0
    ckpt = next(cache.cache_dir().glob("fitted/vgg-flow/*/model.pt"))
    out = tmp_path / "run"
    result = cli.invoke(main, ["run", "-e", "vgg-flow,zero", *TINY_RUN, "--weights", str(ckpt), "--out", str(out)])
    assert result.exit_code == 0, result.output
    job = _jobs(out)["vgg-flow"]
    assert job["timing"]["fit_s"] == 0.0 and "fit_cache" not in job["timing"]
    assert job["estimator_info"]["weights_sha256"]

    out2 = tmp_path / "run2"
    result = cli.invoke(main, ["run", "-e", "vgg-flow-visual,zero", *TINY_RUN, "--weights",
                               f"vgg-flow-visual={ckpt}", "--out", str(out2)])
    assert result.exit_code == 1
    failed = _jobs(out2)["vgg-flow-visual"]
    assert failed["status"] == "failed" and "architecture 'vgg-flow', not 'vgg-flow-visual'" in failed["error"]
    assert failed.get("traceback") is None  # a user error, not a bug


def test_weights_usage_errors(cli, tmp_path):
    ckpt = tmp_path / "w.pt"
    ckpt.write_bytes(b"x")
    result = cli.invoke(main, ["run", "-e", "vgg-flow,vgg-flow-visual", *TINY_RUN, "--weights", str(ckpt)])
    assert result.exit_code == 2 and "NAME=PATH" in result.output
    result = cli.invoke(main, ["run", "-e", "vgg-flow", *TINY_RUN, "--weights", "linreg=" + str(ckpt)])
    assert result.exit_code == 2 and "not among the selected" in result.output
    result = cli.invoke(main, ["run", "-e", "vgg-flow", *TINY_RUN, "--weights", str(tmp_path / "none.pt")])
    assert result.exit_code == 2 and "no file at" in result.output


def test_unknown_profile_is_refused_before_training_with_the_valid_ones(cli, tmp_path):
    result = cli.invoke(main, ["train", "vgg-flow", "--datasets", "tiny:8", "--profile", "huge"])
    assert result.exit_code == 2
    assert "profile='huge' must be one of paper, cpu, tiny" in result.output


def test_train_with_flownet_weights_fills_the_cache_run_uses(cli, tmp_path):
    """``hmbench train`` takes --flownet-weights and --option like ``run``, and keys the cache the same way."""
    import torch

    from hmbench_estimators.cnn import pretrain

    path = tmp_path / "flownets.pth"
    torch.save(pretrain.new_flownets(pretrain.SETTINGS["tiny"]).state_dict(), path)
    result = cli.invoke(main, ["train", "flownet-last", *TINY_RUN, "--flownet-weights", str(path)])
    assert result.exit_code == 0, result.output
    out = tmp_path / "run"
    result = cli.invoke(main, ["run", "-e", "flownet-last", *TINY_RUN, "--out", str(out),
                               "--option", f"flownet-last.flownet_weights={path}"])
    assert result.exit_code == 0, result.output
    job = _jobs(out)["flownet-last"]
    assert job["timing"]["fit_cache"] == "hit"
    assert job["estimator_info"]["training"]["flownets"]["file_sha256"]
    result = cli.invoke(main, ["train", "flownet-last", *TINY_RUN, "--option", "nope.key=1"])
    assert result.exit_code == 2 and "not among the selected estimators" in result.output


def test_transfer_flags_reach_every_learned_estimator_and_key_its_training(cli, tmp_path):
    """--speed-loss, --natural-share and --input-camera are one flag each for all nine, not --option per estimator."""
    out = tmp_path / "run"
    result = cli.invoke(main, ["run", "-e", "vgg-flow,zero", *TINY_RUN, "--out", str(out), "--speed-loss", "log",
                               "--natural-share", "0.5"])
    assert result.exit_code == 0, result.output
    jobs = _jobs(out)
    config = jobs["vgg-flow"]["estimator_info"]["config"]
    assert config["speed_loss"] == "log" and config["natural_share"] == 0.5
    assert jobs["zero"]["status"] == "ok"  # an estimator that takes none of them is built as before
    # A value out of range is refused before the run (exit 2), naming the allowed ones.
    result = cli.invoke(main, ["run", "-e", "vgg-flow", *TINY_RUN, "--natural-share", "1.5"])
    assert result.exit_code == 2 and "natural_share='1.5' must be a number >= 0 and < 1" in result.output
    result = cli.invoke(main, ["run", "-e", "vgg-flow", *TINY_RUN, "--input-camera", "fisheye"])
    assert result.exit_code == 2 and "input_camera='fisheye' must be one of native, canonical" in result.output
