"""FlowNetS, the FlowNet⁺ head, pretraining and the four FlowNet estimators (tiny sizes)."""

import numpy as np
import pytest
import torch

from hmbench.errors import HmbenchError
from hmbench_estimators.cnn import flownet, pretrain, training
from hmbench_estimators.cnn import flownet_estimators as fe
from hmbench_estimators.cnn.profiles import PROFILES
from tests.test_cnn_training import shift_pairs

TINY = PROFILES["tiny"]
FOUR = [fe.FlowNetWhole, fe.FlowNetLast, fe.FlowNetFinetune, fe.FlowNetOnly]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_flownets_shapes_at_every_scale():
    net = flownet.FlowNetS(width=1 / 16).train()
    outs = net(torch.randn(2, 6, 64, 64))
    assert [tuple(o.shape) for o in outs] == [(2, 2, 16, 16), (2, 2, 8, 8), (2, 2, 4, 4), (2, 2, 2, 2), (2, 2, 1, 1)]
    assert tuple(net.eval()(torch.randn(2, 6, 128, 128)).shape) == (2, 2, 32, 32)
    with pytest.raises(ValueError, match="multiple of 64"):
        net(torch.randn(1, 6, 48, 48))


def test_published_strides_and_full_width_channels():
    net = flownet.FlowNetS(width=1.0)
    assert net.conv1[0].kernel_size == (7, 7) and net.conv1[0].stride == (2, 2)
    assert net.conv6_1[0].out_channels == 1024 and net.deconv2[0].out_channels == 64
    assert [getattr(net, n)[0].stride[0] for n, *_ in flownet.CONTRACTING] == [2, 2, 2, 1, 2, 1, 2, 1, 2, 1]


def test_flownet_plus_head_and_resizing():
    model = flownet.FlowNetPlus(width=1 / 16, net_px=64)
    convs = [m for m in model.head.features if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [32, 64, 128]
    assert sum(isinstance(m, torch.nn.MaxPool2d) for m in model.head.features) == 2
    y = model.eval()(torch.randn(3, 6, 32, 32))  # resized to 64 first
    assert y.shape == (3,) and bool(((y >= 0) & (y <= 1)).all())


def test_multiscale_epe_is_zero_for_exact_flow_and_ignores_invalid_pixels():
    target = torch.zeros(1, 2, 64, 64)
    target[:, 0] = 3.0
    preds = [torch.full((1, 2, 64 // s, 64 // s), 0.0) for s in (4, 8, 16, 32, 64)]
    for p in preds:
        p[:, 0] = 3.0 / flownet.DIV_FLOW
    assert float(flownet.multiscale_epe(preds, target)) == pytest.approx(0.0, abs=1e-6)
    bad = target.clone()
    bad[..., :8, :] = 1e6
    valid = torch.ones(1, 64, 64, dtype=torch.bool)
    valid[:, :8, :] = False
    assert float(flownet.multiscale_epe(preds, bad, valid)) == pytest.approx(0.0, abs=1e-5)


@pytest.mark.parametrize("cls,trained_prefix", [(fe.FlowNetWhole, ("flownet.", "head.")),
                                                (fe.FlowNetLast, ("head.",)),
                                                (fe.FlowNetFinetune, ("flownet.", "head.")),
                                                (fe.FlowNetOnly, ("flownet.",))])
def test_which_parameters_train_in_each_mode(cls, trained_prefix):
    """The shared trainer leaves frozen parameters exactly as they were and moves the others."""
    torch.manual_seed(0)
    model = cls(profile="tiny").build_model()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.uniform(-0.5, 0.5, (24, 6, 32, 32)).astype(np.float32))
    data = training.TrainingData(deg_per_dt=rng.uniform(0, 20, 24), is_val=np.zeros(24, bool),
                                 inputs=lambda idx: x[torch.from_numpy(idx)])
    profile = TINY.__class__(**{**TINY.to_dict(), "epochs": 1, "batch_size": 8, "learning_rate": 1e-2})
    training.train(model, data, profile, 20.0, trainable=fe.TRAINABLE[cls.trains],
                   learning_rate_factor=cls.learning_rate_factor * 10)
    for name, param in model.named_parameters():
        should = name.startswith(trained_prefix)
        assert param.requires_grad == should, name
    for name, value in model.state_dict().items():  # buffers too: frozen batch norm keeps its statistics
        if not name.startswith(trained_prefix):
            assert torch.equal(value, before[name]), name
    assert any(not torch.equal(p.detach(), before[n]) for n, p in model.named_parameters() if p.requires_grad)


def test_learning_rate_rule():
    assert fe.FlowNetFinetune.learning_rate_factor == 0.01
    assert {c.learning_rate_factor for c in FOUR if c is not fe.FlowNetFinetune} == {1.0}
    seen = []

    def factory(model, profile):
        seen.append(profile.learning_rate)
        return training.default_optimizer(model, profile)

    model = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(4, 1), torch.nn.Sigmoid(), torch.nn.Flatten(0))
    data = training.TrainingData(deg_per_dt=np.linspace(0, 9, 8), is_val=np.zeros(8, bool),
                                 inputs=lambda idx: torch.ones(len(idx), 4))
    profile = TINY.__class__(**{**TINY.to_dict(), "epochs": 1})
    training.train(model, data, profile, 10.0, optimizer_factory=factory, learning_rate_factor=0.01)
    assert seen == [pytest.approx(TINY.learning_rate / 100)]


def test_tiny_pretraining_lowers_endpoint_error():
    state, report = pretrain.pretrain(pretrain.SETTINGS["tiny"], seed=0)
    epe = report["epe_px"]
    assert epe["pretrained"] < 0.7 * epe["untrained"]
    assert {"dis", "zero_flow"} <= set(epe) and report["held_out_pairs"] > 0
    slow_and_fast = report["epe_px_by_speed"]["pretrained"]
    assert slow_and_fast["all"] == pytest.approx(epe["pretrained"]) and set(slow_and_fast) == {"all", "slow", "fast"}
    assert len(report["history"]) == 10 and report["history"][-1]["step"] == pretrain.SETTINGS["tiny"].steps
    bands = report["epe_px_by_band"]["pretrained"]
    assert sum(band["pairs"] for band in bands.values()) == report["held_out_pairs"]
    assert set(bands) == set(report["epe_px_by_band"]["dis"]) and "0-1px" in bands and ">=20px" in bands
    assert report["train_cpu_s"] > 0 and report["render_cpu_s"] > 0
    pretrain.new_flownets(pretrain.SETTINGS["tiny"]).load_state_dict(state)


def test_motion_bands_of_the_report():
    per_pair, mean_flow = np.array([1.0, 2.0, 3.0, 9.0]), np.array([0.5, 0.7, 3.0, 25.0])
    bands = pretrain._by_band(per_pair, mean_flow)
    assert bands["0-1px"] == {"pairs": 2, "epe": pytest.approx(1.5)} and bands["2-5px"]["epe"] == 3.0
    assert bands[">=20px"]["pairs"] == 1 and bands["5-10px"] == {"pairs": 0, "epe": None}


def test_pretraining_balances_octave_bands_of_motion():
    mean_flow_px = np.array([0.5] * 60 + [3.0] * 30 + [5.0] * 5 + [100.0] * 5)  # bands [0,2) [2,4) [4,8) [64,128)
    p = pretrain._batch_weights(mean_flow_px, balance_px=2.0, balanced_share=1.0)
    for speed in (0.5, 3.0, 5.0, 100.0):
        assert p[mean_flow_px == speed].sum() == pytest.approx(0.25)


def test_coarse_stage_pairs_are_down_sampled_with_their_flow():
    rng = np.random.default_rng(0)
    flow_px = np.full((1, 8, 8, 2), [4.0, -2.0], np.float32)
    valid = np.ones((1, 8, 8), bool)
    valid[0, 0, 0] = False
    data = {"first": rng.integers(0, 256, (1, 8, 8, 3), dtype=np.uint8), "second": np.zeros((1, 8, 8, 3), np.uint8),
            "flow": np.where(valid[..., None], flow_px, 0.0).astype(np.float32), "valid": valid,
            "mean_flow_px": np.ones(1), "held_out": np.zeros(1, bool)}
    small = pretrain.downsampled_pairs(data, 2)
    assert small["first"].shape == (1, 4, 4, 3) and small["first"].dtype == np.uint8
    assert small["first"][0, 1, 1, 0] == round(data["first"][0, 2:4, 2:4, 0].mean())
    assert not small["valid"][0, 0, 0] and small["valid"].sum() == 15
    assert np.allclose(small["flow"][small["valid"]], [2.0, -1.0])
    assert small["mean_flow_px"][0] == pytest.approx(np.hypot(2.0, 1.0))


def test_pretraining_starts_from_zero_flow():
    net = pretrain.new_flownets(pretrain.SETTINGS["tiny"])
    pretrain._zero_flow_predictions(net)
    flow2 = net.eval()(torch.randn(2, 6, 64, 64))
    assert torch.count_nonzero(flow2) == 0


def test_fast_motion_is_oversampled_in_pretraining_batches():
    mean_flow_px = np.array([0.5] * 90 + [30.0] * 10)
    p = pretrain._batch_weights(mean_flow_px, balance_px=4.0, balanced_share=1.0)
    assert p[mean_flow_px > 5].sum() == pytest.approx(0.5)  # two bands, equally likely
    half = pretrain._batch_weights(mean_flow_px, balance_px=4.0, balanced_share=0.5)
    assert half.sum() == pytest.approx(1.0) and half[mean_flow_px > 5].sum() == pytest.approx(0.5 * 0.5 + 0.5 * 0.1)
    assert pretrain._batch_weights(mean_flow_px, None, 0.5) is None


def test_flownets_bn_layout_loads_and_rejects_the_other_kind(tmp_path):
    saved = flownet.FlowNetS(1 / 16, batch_norm=True).state_dict()
    assert "conv1.1.running_mean" in saved and "conv1.0.bias" not in saved
    path = tmp_path / "bn.pth"
    torch.save(saved, path)
    assert set(flownet.load_flownets_state(path, 1 / 16, batch_norm=True)) == set(saved)
    with pytest.raises(HmbenchError, match="FlowNetS of width"):
        flownet.load_flownets_state(path, 1 / 16, batch_norm=False)


def test_four_estimators_train_tiny_and_round_trip(tmp_path):
    pairs = shift_pairs(96)
    test = [p.blind() for p in shift_pairs(6, seed=5)]
    preds = {}
    for cls in FOUR:
        est = cls(profile="tiny")
        est.fit(iter(pairs))
        preds[cls.name] = est.estimate_batch(test)
        assert preds[cls.name].shape == (6,) and np.isfinite(preds[cls.name]).all()
        if cls in (fe.FlowNetLast, fe.FlowNetFinetune):
            assert est.pretrain_report.get("cache") in ("hit", "miss")
        est.save_fitted(tmp_path / cls.name)
        again = cls(profile="tiny")
        again.load_fitted(tmp_path / cls.name)
        assert np.allclose(again.estimate_batch(test), preds[cls.name], atol=1e-5)
    assert "first_stage" in est.training_summary  # flownet-only started from the trained flownet-last


def test_flownet_only_starts_from_flownet_lasts_head(monkeypatch):
    pairs = shift_pairs(64)
    last = fe.FlowNetLast(profile="tiny")
    last.fit(iter(pairs))
    only = fe.FlowNetOnly(profile="tiny")
    only.fit(iter(pairs))
    assert only.training_summary["first_stage"]["cache"] == "hit"
    for k, v in last.model.head.state_dict().items():
        assert torch.equal(v, only.model.head.state_dict()[k]), k  # frozen head: unchanged


def test_flownet_weights_from_a_state_dict_file(tmp_path):
    width = pretrain.SETTINGS["tiny"].width
    torch.manual_seed(3)
    saved = flownet.FlowNetS(width, batch_norm=pretrain.SETTINGS["tiny"].batch_norm).state_dict()
    path = tmp_path / "flownets.pth"
    torch.save({"state_dict": saved}, path)  # the PyTorch port's checkpoint form
    loaded = flownet.load_flownets_state(path, width, batch_norm=True)
    assert set(loaded) == set(saved) and "conv1.0.weight" in loaded and "predict_flow2.weight" in loaded
    assert all(torch.equal(loaded[k], saved[k]) for k in saved)
    with pytest.raises(HmbenchError, match="do not fit"):
        flownet.load_flownets_state(path, 1.0, batch_norm=True)
    with pytest.raises(HmbenchError, match="no FlowNetS weights"):
        fe.FlowNetLast(profile="tiny", flownet_weights=tmp_path / "missing.pth")
    est = fe.FlowNetLast(profile="tiny", flownet_weights=path)
    assert est.describe()["training"]["flownets"]["file_sha256"]
    est.fit(iter(shift_pairs(48)))
    for k, v in saved.items():  # frozen in flownet-last: the file's weights, unchanged
        assert torch.equal(est.model.flownet.state_dict()[k], v), k


def test_pretrain_command_reports_and_caches():
    import json

    from click.testing import CliRunner

    from hmbench.cli import main

    runner = CliRunner()
    first = runner.invoke(main, ["pretrain", "flownet", "--profile", "tiny", "--json"])
    assert first.exit_code == 0, first.output
    report = json.loads(first.stdout[first.stdout.index("{"):])
    assert report["cache"] == "miss" and set(report["epe_px"]) >= {"untrained", "pretrained", "dis"}
    again = runner.invoke(main, ["pretrain", "flownet", "--profile", "tiny"])
    assert again.exit_code == 0 and "pretrained FlowNetS" in again.stdout


def test_flownet_whole_ignores_flownet_weights(tmp_path):
    path = tmp_path / "w.pth"
    torch.save(pretrain.new_flownets(pretrain.SETTINGS["tiny"]).state_dict(), path)
    assert "flownet_weights" not in fe.FlowNetWhole(profile="tiny", flownet_weights=path).describe()["config"]
    assert fe.FlowNetOnly(profile="tiny", flownet_weights=path).describe()["config"]["flownet_weights"] == str(path)


def test_flownet_only_trains_flownet_last_first_when_it_is_not_cached():
    only = fe.FlowNetOnly(profile="tiny")
    only.fit(iter(shift_pairs(48)))
    stage = only.training_summary["first_stage"]
    assert stage["cache"] == "miss" and stage["best_epoch"] >= 1
    assert only.pretrain_report["cache"] == "miss"  # the stage pretrained FlowNetS on the way


def test_flow_difference_figure_from_trained_estimators(tmp_path):
    from click.testing import CliRunner

    from hmbench.cli import main

    spec = "synthetic:lab:train_pairs=90:test_pairs=12"
    runner = CliRunner()
    trained = runner.invoke(main, ["train", "flownet-last,flownet-only", "--profile", "tiny", "--datasets", spec])
    assert trained.exit_code == 0, trained.output
    out = tmp_path / "fd.png"
    fig = runner.invoke(main, ["figure", "flow-difference", "--profile", "tiny", "--datasets", spec, "--out", str(out)])
    assert fig.exit_code == 0, fig.output
    # whether any pixel is suppressed depends on the tiny networks (pretraining starts from zero
    # flow, so they may agree to 0.5 px everywhere); the hand share is checked with fixed flows below
    assert out.stat().st_size > 1000 and "12 test pairs" in fig.stdout


class _FixedFlow(torch.nn.Module):
    """A stand-in FlowNet⁺ whose FlowNetS flow is 2 px everywhere but the left ``zero_cols`` of 16."""

    net_px = 64

    def __init__(self, zero_cols: int) -> None:
        super().__init__()
        self.zero_cols = zero_cols

    def flow2(self, x: torch.Tensor) -> torch.Tensor:
        out = torch.full((x.shape[0], 2, 16, 16), 2.0 / flownet.DIV_FLOW / 2 ** 0.5)
        out[..., :self.zero_cols] = 0.0
        return out


def test_flow_difference_counts_suppressed_pixels_on_hands():
    from hmbench_estimators.cnn import flow_difference as fd

    pairs = shift_pairs(3, size_px=64)
    for pair in pairs:
        hand = np.zeros((64, 64), bool)
        hand[:, :16] = True  # the left quarter, inside the suppressed left half
        pair.truth_extra = {**(pair.truth_extra or {}), "hand_mask": hand}
    result = fd.flow_difference(_FixedFlow(8), _FixedFlow(0), pairs, 64)
    assert result["pairs"] == 3 and result["hand_area_share"] == pytest.approx(0.25)
    assert result["suppressed_px"] > 0 and 0.4 < result["suppressed_on_hands"] < 0.6
    assert result["heatmap_px"][:, :16] == pytest.approx(-2.0, abs=1e-4)
    assert fd.flow_difference(_FixedFlow(0), _FixedFlow(0), pairs, 64)["suppressed_on_hands"] is None


def test_flow_difference_figure_refuses_untrained():
    from click.testing import CliRunner

    from hmbench.cli import main

    res = CliRunner().invoke(main, ["figure", "flow-difference", "--profile", "tiny", "--datasets",
                                    "synthetic:lab:train_pairs=90:test_pairs=12"])
    assert res.exit_code != 0 and "not trained" in res.output


@pytest.mark.parametrize("k", range(8))
def test_dihedral_augmentation_keeps_the_pair_exact(k):
    """A pair whose second frame is the first shifted by (dx, dy) stays a pair shifted by its new flow."""
    rng = np.random.default_rng(k)
    first = torch.from_numpy(rng.uniform(-0.5, 0.5, (1, 3, 16, 16)).astype(np.float32))
    dx, dy = 3, -2
    second = torch.roll(first, shifts=(dy, dx), dims=(-2, -1))
    flow_px = torch.tensor([float(dx), float(dy)]).view(1, 2, 1, 1).expand(1, 2, 16, 16)
    frames, new_flow, valid = pretrain.dihedral(torch.cat([first, second], 1), flow_px,
                                                torch.ones(1, 16, 16, dtype=torch.bool), k)
    ndx, ndy = (int(v) for v in new_flow[0, :, 0, 0])
    assert torch.equal(torch.roll(frames[:, :3], shifts=(ndy, ndx), dims=(-2, -1)), frames[:, 3:])
    assert bool(valid.all()) and {abs(ndx), abs(ndy)} == {3, 2}


def test_pretraining_cache_follows_the_generator_version(monkeypatch):
    """Other renders are other pretraining data: a new generator version must not reuse old weights."""
    from hmbench_datasets.synthetic.dataset import SyntheticDataset

    settings = pretrain.SETTINGS["tiny"]
    before = pretrain.cache_directory(settings, 0)
    monkeypatch.setattr(SyntheticDataset, "version", SyntheticDataset.version + "-next")
    assert pretrain.cache_directory(settings, 0) != before


def test_the_cpu_pretraining_path_is_deterministic():
    """Two pretrainings from nothing give the same weights bit for bit: the cpu profile's path
    (BN, the coarse 64-px stage, octave-balanced batches), shortened. A clean clone's make run
    can then reproduce the committed board's FlowNet⁺ rows on the machine kind that made it."""
    import dataclasses

    settings = dataclasses.replace(pretrain.SETTINGS["cpu"], worlds=2, train_pairs=64, held_out_pairs=16, steps=6,
                                   coarse_steps=12, batch_size=8)
    first, report = pretrain.pretrain(settings, seed=3)
    second, _ = pretrain.pretrain(settings, seed=3)
    assert report["history"] and set(first) == set(second)
    assert all(torch.equal(first[k], second[k]) for k in first)


def test_a_flownet_estimator_is_keyed_by_what_its_pretrained_flownets_came_from(monkeypatch):
    """A fitted state (and the cached flownet-last stage) must not outlive its pretraining's data."""
    from hmbench_datasets.synthetic.dataset import SyntheticDataset

    before = fe.FlowNetLast(profile="tiny").describe()
    monkeypatch.setattr(SyntheticDataset, "version", SyntheticDataset.version + "-next")
    assert fe.FlowNetLast(profile="tiny").describe() != before
    assert fe.FlowNetWhole(profile="tiny").describe()["training"].get("flownets") is None  # random start


def test_training_seeds_share_one_pretrained_flownets(monkeypatch):
    """--seeds 0,1,2 pretrains once (seed 0); the pretraining seed keys what it changes, and
    nothing else: keys made before pretrain_seed existed (pretraining seed = training seed) hold."""
    used = []

    def fake_pretrained(profile, seed, log=None):
        used.append(seed)
        return fe.FlowNetLast(profile="tiny").build_model().flownet.state_dict(), {
            "cache": "hit", "epe_px": {"pretrained": 1.0, "untrained": 2.0, "dis": 0.5}}

    monkeypatch.setattr(fe.pretrain, "pretrained_flownets", fake_pretrained)
    for seed in (0, 1, 2):
        fe.FlowNetFinetune(profile="tiny", seed=seed)._flownets_state(fe.TrainingProgress())
    fe.FlowNetFinetune(profile="tiny", seed=1, pretrain_seed=4)._flownets_state(fe.TrainingProgress())
    assert used == [0, 0, 0, 4]

    def pretraining(**config):
        return fe.FlowNetLast(profile="tiny", **config).describe()["training"]["flownets"]["pretraining"]
    assert "seed" not in pretraining(seed=0) and "seed" not in pretraining(seed=3, pretrain_seed=3)
    assert pretraining(seed=1)["seed"] == 0
    assert fe.FlowNetLast(profile="tiny", seed=1).describe() != fe.FlowNetLast(profile="tiny", seed=1,
                                                                                pretrain_seed=1).describe()
    assert "pretrain_seed" not in fe.FlowNetWhole(profile="tiny", pretrain_seed=2).describe()["config"]


def test_tiny_training_is_deterministic_from_empty_caches(tmp_path, monkeypatch):
    pairs = shift_pairs(64)
    test = [p.blind() for p in shift_pairs(6, seed=5)]
    predictions = []
    for k in range(2):
        monkeypatch.setenv("HMBENCH_CACHE_DIR", str(tmp_path / f"cache-{k}"))
        est = fe.FlowNetOnly(profile="tiny")
        est.fit(iter(pairs))
        predictions.append(est.estimate_batch(test))
    np.testing.assert_array_equal(predictions[0], predictions[1])
