"""The shared training pipeline: undersampler, store, tiny training, resumption."""

import dataclasses

import numpy as np
import pytest
import torch

from hmbench.errors import HmbenchError
from hmbench_estimators.cnn import estimators, inputs, sampling, store, training
from hmbench_estimators.cnn.profiles import PROFILES
from tests.helpers_images import shifted_pair

TINY = PROFILES["tiny"]
DT_S = 5 / 30


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def shift_pairs(n, seed=0, size_px=32):
    """Pairs whose content shifts by up to 8 px; truth grows with the shift (0 to ~17° per Δt)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        dx, dy = (int(v) for v in rng.integers(-8, 9, 2))
        p = shifted_pair((dx, dy), seed=i % 5, size_px=size_px, truth_deg_s=float(np.hypot(dx, dy)) * 1.5 / DT_S)
        p.pair_id = f"train/{i:04d}"
        out.append(p)
    return out


@pytest.fixture(scope="module")
def pairs():
    return shift_pairs(160)


def test_speed_bins_are_5_degrees_and_fast_pairs_share_the_top_bin():
    deg = np.array([0.0, 4.99, 5.0, 12.0, 49.9, 50.0, 80.0, 300.0])
    assert sampling.speed_bins(deg).tolist() == [0, 0, 1, 2, 9, 10, 10, 10]


def test_undersampler_balances_bins():
    rng = np.random.default_rng(0)
    bins = np.concatenate([np.zeros(1000, int), np.ones(100, int), np.full(7, 3)])
    idx = sampling.balanced_epoch(bins, 50, rng)
    assert idx.size == 150
    counts = np.bincount(bins[idx], minlength=4)
    assert counts.tolist() == [50, 50, 0, 50]
    assert np.unique(idx[bins[idx] == 0]).size == 50  # crowded bins: distinct pairs
    assert set(idx[bins[idx] == 3]) == set(np.flatnonzero(bins == 3))  # a small bin: all of it, repeated
    again = sampling.balanced_epoch(bins, 50, np.random.default_rng(0))
    assert np.array_equal(idx, again)  # seeded


def test_mixed_epoch_adds_the_stream_distribution_and_keeps_the_epoch_length():
    bins = np.concatenate([np.zeros(300, int), np.ones(300, int), np.full(300, 4)])
    stream = {0: 9000, 1: 900, 4: 100}  # the stream was mostly still; the kept pairs are balanced
    paper = sampling.mixed_epoch(bins, 100, np.random.default_rng(3))
    assert np.array_equal(paper, sampling.balanced_epoch(bins, 100, np.random.default_rng(3)))
    mixed = sampling.mixed_epoch(bins, 100, np.random.default_rng(3), 0.5, stream)
    assert mixed.size == 300
    counts = np.bincount(bins[mixed], minlength=5)
    # 50 per bin balanced, then 150 at 90 % / 9 % / 1 %: about 185 / 64 / 51
    assert 170 <= counts[0] <= 200 and 50 <= counts[1] <= 80 and 50 <= counts[4] <= 56
    assert np.array_equal(mixed, sampling.mixed_epoch(bins, 100, np.random.default_rng(3), 0.5, stream))
    # a bin the stream had but the store kept nothing of is simply left out
    assert set(bins[sampling.natural_draw(bins, {0: 1, 7: 10**6}, 20, np.random.default_rng(0))]) == {0}


def test_natural_share_is_checked_and_trains():
    for bad in (-0.1, 1.0, float("nan"), "half", True, None):
        with pytest.raises(HmbenchError, match="natural_share"):
            training.check_natural_share(bad)
    assert training.check_natural_share("0.5") == 0.5  # as --natural-share gives it
    deg = np.linspace(0, 20, 64)
    data = training.TrainingData(deg_per_dt=deg, is_val=np.arange(64) % 8 == 0,
                                 inputs=lambda idx: torch.zeros(len(idx), 1, 4, 4))
    profile = dataclasses.replace(TINY, epochs=1, samples_per_bin=8)
    model = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(16, 1), torch.nn.Flatten(0), torch.nn.Sigmoid())
    with pytest.raises(HmbenchError, match="bin counts"):
        training.train(model, data, profile, scale_deg_per_dt=20.0, natural_share=0.3)
    result = training.train(model, data, profile, scale_deg_per_dt=20.0, natural_share=0.3,
                            stream_bin_counts={"0": 50, "1": 10, "2": 4, "3": 1})
    assert result.best_epoch == 1 and "val_natural_mae_deg" in result.history[0]


def test_natural_mae_weighs_the_balanced_validation_bins_by_the_stream():
    truth = np.array([1.0, 2.0, 7.0, 8.0])
    pred = np.array([1.0, 3.0, 17.0, 18.0])  # bin 0 errs 0.5 on average, bin 1 errs 10
    assert training.natural_mae(truth, pred, {0: 90, 1: 10}) == pytest.approx(0.9 * 0.5 + 0.1 * 10)
    assert training.validation_wme(truth, pred) == pytest.approx((0.5 + 10) / 2)  # what the paper selects by


def test_store_keeps_at_most_its_pool_per_bin_and_blocks_for_validation(pairs, tmp_path):
    profile = dataclasses.replace(TINY, pool_per_bin=10, val_per_bin=3, val_block_pairs=4)
    s = store.collect(pairs, ("flow",), profile, seed=0, directory=tmp_path)
    bins = sampling.speed_bins(s.deg_per_dt)
    for b in np.unique(bins):
        assert np.sum((bins == b) & ~s.is_val) <= 10
        assert np.sum((bins == b) & s.is_val) <= 3
    assert s.is_val.any() and s.info["seen"] == len(pairs)
    truth = {round(p.truth * p.dt, 6) for i, p in enumerate(pairs) if (i // 4) % 10 == 9}
    assert {round(v, 6) for v in s.deg_per_dt[s.is_val]} <= truth  # validation only from every tenth block
    assert s.parts["flow"].shape == (s.n, 2, 32, 32)
    reopened = store.PairStore.open(tmp_path)
    assert reopened.digest() == s.digest()


def test_shared_store_is_built_once(pairs):
    first = store.shared_store(iter(pairs), "split-a", TINY, seed=0)

    def untouchable():
        raise AssertionError("the stream was read although the store is cached")
        yield

    second = store.shared_store(untouchable(), "split-a", TINY, seed=0)
    assert second.digest() == first.digest()
    assert set(second.parts) == {"flow", "first", "second"}


def test_store_refuses_pairs_without_truth():
    p = shift_pairs(1)[0]
    p.truth = None
    with pytest.raises(HmbenchError, match="ground truth"):
        store.temporary_store([p], ("flow",), TINY, seed=0)


def test_tiny_training_lowers_the_loss(pairs):
    est = estimators.VggFlow(profile="tiny")
    est.fit(iter(pairs))
    losses = [h["train_loss"] for h in est.training_summary["history"]]
    assert len(losses) == TINY.epochs
    assert losses[-1] < 0.7 * losses[0]
    pred = est.estimate_batch(pairs[:8])
    assert pred.shape == (8,) and pred.dtype == np.float64 and np.all(pred >= 0)


def test_validation_wme_averages_bins():
    truth = np.array([1.0, 2.0, 7.0, 60.0])
    pred = np.array([2.0, 4.0, 7.0, 0.0])
    assert training.validation_wme(truth, pred) == pytest.approx((1.5 + 0.0) / 2)
    assert training.validation_wme(np.array([55.0]), np.array([0.0])) is None


class _Interrupt:
    """A reporter that stops training (like Ctrl-C) after ``after`` epochs."""

    def __init__(self, after):
        self.after, self.lines = after, []

    def job_started(self, *args):
        pass

    def advance(self, n):
        pass

    def message(self, text):
        self.lines.append(text)
        if f"epoch {self.after}/" in text:
            raise KeyboardInterrupt


def test_training_resumes_after_an_interruption(pairs):
    reference = estimators.VggFlow(profile="tiny")
    reference.fit(iter(pairs))

    est = estimators.VggFlow(profile="tiny")
    est.prepare_fit(reporter=_Interrupt(after=2), dataset_label="shifts", train_key="shifts-train")
    with pytest.raises(KeyboardInterrupt):
        est.fit(iter(pairs))
    again = estimators.VggFlow(profile="tiny")
    reporter = _Interrupt(after=99)
    again.prepare_fit(reporter=reporter, dataset_label="shifts", train_key="shifts-train")
    again.fit(iter(()))  # the kept pairs come from the shared store: the stream is not needed again
    assert again.training_summary["resumed_after_epoch"] == 2
    assert any("resuming training after epoch 2" in line for line in reporter.lines)
    assert [h["epoch"] for h in again.training_summary["history"]] == list(range(1, TINY.epochs + 1))
    # Same seed, same schedule: resuming gives the uninterrupted run's weights.
    for (k, a), b in zip(reference.model.state_dict().items(), again.model.state_dict().values()):
        assert torch.allclose(a.float(), b.float(), atol=1e-5), k


def test_trainer_is_model_agnostic():
    class Mean(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(1))

        def forward(self, x):
            return torch.sigmoid(self.w + 0 * x.mean(dim=(1, 2, 3)))

    deg = np.linspace(0, 20, 64)
    data = training.TrainingData(deg_per_dt=deg, is_val=np.arange(64) % 8 == 0,
                                 inputs=lambda idx: torch.zeros(len(idx), 1, 4, 4))
    profile = dataclasses.replace(TINY, epochs=2, samples_per_bin=8)
    result = training.train(Mean(), data, profile, scale_deg_per_dt=20.0)
    assert result.train_pairs == 56 and result.val_pairs == 8 and result.best_epoch in (1, 2)


def test_layout_parts_are_a_subset_of_the_store_parts():
    for layout in (inputs.FLOW, inputs.FLOW_VISUAL, inputs.FLOW_DOUBLE_VISUAL, inputs.DOUBLE_VISUAL):
        assert set(layout.parts) <= set(store.ALL_PARTS)


def test_the_log_speed_loss_weighs_errors_near_still_as_proportional_ones():
    loss = training.speed_loss("log", 40.0)
    near_still = loss(torch.tensor([2.0 / 40]), torch.tensor([1.0 / 40]))  # 2 deg/dt for 1
    fast = loss(torch.tensor([22.0 / 40]), torch.tensor([10.0 / 40]))  # 22 for 10: proportionally alike
    assert 0.3 < float(near_still / fast) < 1.0
    linear = training.speed_loss("linear", 40.0)
    assert float(linear(torch.tensor([2.0 / 40]), torch.tensor([1.0 / 40]))) < 0.01 * float(
        linear(torch.tensor([22.0 / 40]), torch.tensor([10.0 / 40])))  # the paper's: still pairs barely count
    with pytest.raises(HmbenchError, match="unknown speed_loss 'cubic'"):
        training.speed_loss("cubic", 40.0)


def test_speed_loss_is_an_option_that_keys_the_cache_only_when_given(pairs):
    paper = estimators.VggFlow(profile="tiny")
    same = estimators.VggFlow(profile="tiny", speed_loss="linear")
    log = estimators.VggFlow(profile="tiny", speed_loss="log")
    assert paper.describe() == same.describe()  # the default keeps every cached training valid
    assert log.describe()["config"]["speed_loss"] == "log"
    assert log.describe()["training"]["loss"] == training.SPEED_LOSSES["log"]
    with pytest.raises(HmbenchError, match="speed_loss"):
        estimators.VggFlow(profile="tiny", speed_loss="cubic")
    log.fit(iter(pairs))
    losses = [h["train_loss"] for h in log.training_summary["history"]]
    assert losses[-1] < losses[0]
    pred = log.estimate_batch(pairs[:8])
    assert pred.shape == (8,) and np.all(np.isfinite(pred)) and np.all(pred >= 0)
