"""Throw-away estimators and a tiny in-memory dataset for harness tests."""

from __future__ import annotations

import contextlib
import types

import numpy as np

import hmbench
from hmbench import plugins


class TinyDataset(hmbench.Dataset):
    """Random frames with known truth; ``arg`` is the number of pairs per split."""

    name = "tiny"
    provides = frozenset({"camera", "angular_velocity"})

    def _n(self, limit):
        n = int(self.arg or 40)
        return n if limit is None else min(n, limit)

    def pairs(self, split, protocol, limit=None):
        rng = np.random.default_rng(0 if split == "train" else 1)
        camera = hmbench.Camera.from_fov(protocol.width, protocol.height, 70.0)
        for i in range(self._n(limit)):
            speed = float(rng.uniform(0, 300))
            omega = np.radians([speed, 0.0, 0.0])
            frame = rng.integers(0, 255, (protocol.height, protocol.width, 3), dtype=np.uint8)
            yield hmbench.Pair(first=frame, second=frame, dt=protocol.frame_step / 30.0, camera=camera,
                               truth=speed, angular_velocity=omega, pair_id=f"{split}/{i:04d}",
                               truth_extra={"flow": np.zeros((protocol.height, protocol.width, 2), np.float32)})

    def count(self, split, protocol, limit=None):
        return self._n(limit)


class EveryBinDataset(hmbench.Dataset):
    """Test pairs whose speeds rise from 0 past the protocol's last bin edge, slowest first.

    ``arg`` is pairs per split (default 550): at the default bins (5° per Δt up to 50) each bin
    and the overflow hold 50 pairs, so ``--limit 50`` keeps only the 0-5 bin, as the first
    pairs of a real recording would. Frames are noise at the protocol's resolution.
    """

    name = "every-bin"

    def _n(self, limit):
        n = int(self.arg or 550)
        return n if limit is None else min(n, limit)

    def pairs(self, split, protocol, limit=None):
        rng = np.random.default_rng(0 if split == "train" else 1)
        dt_s = protocol.frame_step / 30.0
        top_deg = protocol.bin_edges_deg[-1] * 1.1  # a tenth of the pairs in the overflow bin
        n = self._n(None)
        for i in range(self._n(limit)):
            frame = rng.integers(0, 255, (protocol.height, protocol.width, 3), dtype=np.uint8)
            yield hmbench.Pair(first=frame, second=frame, dt=dt_s, truth=top_deg * (i + 0.5) / n / dt_s,
                               pair_id=f"{split}/{i:04d}")

    def count(self, split, protocol, limit=None):
        return self._n(limit)


class Oracle(hmbench.Estimator):
    """Peeks for truth: must never see any (the runner hands over blind pairs)."""

    name = "oracle"

    def estimate(self, pair):
        assert pair.truth is None and pair.angular_velocity is None and not pair.truth_extra
        return 1.0


class Broken(hmbench.Estimator):
    name = "broken"

    def estimate(self, pair):
        raise RuntimeError("deliberately broken")


class Garbage(hmbench.Estimator):
    name = "garbage"

    def estimate_batch(self, pairs):
        return np.ones(len(pairs) + 1)


class Abstains(hmbench.Estimator):
    name = "abstains"

    def estimate(self, pair):
        return float("nan")


class Interrupts(hmbench.Estimator):
    name = "interrupts"

    def estimate(self, pair):
        raise KeyboardInterrupt


class CountingMean(hmbench.Estimator):
    """Predicts the mean train speed; counts how often it was fitted (class-wide)."""

    name = "counting-mean"
    fits = 0

    def __init__(self, **config):
        super().__init__(**config)
        self.mean_deg_s = None

    def fit(self, train_pairs):
        type(self).fits += 1
        speeds = [p.truth for p in train_pairs]
        self.mean_deg_s = float(np.mean(speeds))

    def estimate(self, pair):
        return self.mean_deg_s

    def state(self):
        return {"mean_deg_s": self.mean_deg_s}

    def set_state(self, state):
        self.mean_deg_s = state["mean_deg_s"]


class NeedsDepth(hmbench.Estimator):
    name = "needs-depth"
    needs = frozenset({"depth"})

    def estimate(self, pair):
        return 0.0


class _ShardMarked(hmbench.Estimator):
    """Base of the executor fakes: does something once per batch, remembered in ``marker_dir``.

    Files, not attributes, so that the memory survives a retry in another process.
    """

    def __init__(self, marker_dir, **config):
        super().__init__(marker_dir=str(marker_dir), **config)
        self.marker_dir = marker_dir

    def first_time(self, pairs):
        from pathlib import Path

        marker = Path(self.marker_dir) / f"{self.name}-{pairs[0].pair_id.replace('/', '_')}"
        if marker.exists():
            return False
        marker.write_text("seen")
        return True


def _speeds(pairs, speed_deg_s, garbage):
    """``speed_deg_s`` for every pair, with one speed too many when ``garbage``: malformed
    output, a fault the evaluation does not isolate pair by pair (a raising pair would just
    be NaN), so it fails the task, which the executor may retry."""
    return np.full(len(pairs) + int(garbage), speed_deg_s)


class Flaky(_ShardMarked):
    """Answers garbage the first time it sees each batch (see ``_speeds``), then 2 deg/s."""

    name = "flaky"

    def estimate_batch(self, pairs):
        return _speeds(pairs, 2.0, garbage=self.first_time(pairs))


class FailsOnPair(hmbench.Estimator):
    """Always answers garbage for a batch holding ``pair_id`` (see ``_speeds``); 3 deg/s elsewhere."""

    name = "fails-on-pair"

    def __init__(self, pair_id="test/0040", **config):
        super().__init__(pair_id=pair_id, **config)
        self.pair_id = pair_id

    def estimate_batch(self, pairs):
        return _speeds(pairs, 3.0, garbage=any(p.pair_id == self.pair_id for p in pairs))


class RaisesOnSome(hmbench.Estimator):
    """Raises on every pair whose ``pair_id`` ends in ``digit`` (alone or in a batch); 1 deg/s elsewhere."""

    name = "raises-on-some"

    def __init__(self, digit="3", **config):
        super().__init__(digit=digit, **config)
        self.digit = digit

    def estimate_batch(self, pairs):
        if any(p.pair_id.endswith(self.digit) for p in pairs):
            raise FloatingPointError("singular system")
        return np.ones(len(pairs))


class DiesOnce(_ShardMarked):
    """Kills its own worker process the first time it sees the batch holding ``pair_id``."""

    name = "dies-once"

    def __init__(self, marker_dir, pair_id="test/0040", **config):
        super().__init__(marker_dir, pair_id=pair_id, **config)
        self.pair_id = pair_id

    def estimate_batch(self, pairs):
        import os

        if any(p.pair_id == self.pair_id for p in pairs) and self.first_time(pairs):
            os._exit(13)  # what a crash, the OOM killer or a lost node looks like to the runner
        return np.full(len(pairs), 4.0)


class InterruptsOnce(_ShardMarked):
    """Raises KeyboardInterrupt (Ctrl-C) the first time it sees a batch, then answers 5 deg/s."""

    name = "interrupts-once"

    def estimate_batch(self, pairs):
        if self.first_time(pairs):
            raise KeyboardInterrupt
        return np.full(len(pairs), 5.0)


@contextlib.contextmanager
def registered(name, estimators=(), datasets=(TinyDataset,)):
    """A throw-away plugin ``name`` registering these estimator and dataset classes, for a block."""
    module = types.ModuleType(name)
    module.register_estimators = hmbench.hookimpl(lambda register: [register(cls) for cls in estimators])
    module.register_datasets = hmbench.hookimpl(lambda register: [register(cls) for cls in datasets])
    plugins.register_plugin(module, name, f"{name}-dist")
    try:
        yield
    finally:
        plugins.unregister_plugin(name)


class SeededMean(hmbench.Estimator):
    """Learns the mean train speed plus an offset drawn from its ``seed``, and a direction of its own.

    A cheap learned estimator that takes ``--seed``: each seed is another model. Its angular
    velocity points in the x-y plane at an angle drawn from the seed, so the seeds differ in
    each axis and the speed (the vector's norm) is the learned mean.
    """

    name = "seeded-mean"
    fits = 0

    def __init__(self, seed=0, **config):
        super().__init__(seed=seed, **config)
        self.seed = int(seed)
        self.omega_rad_s = None

    def fit(self, train_pairs):
        type(self).fits += 1
        rng = np.random.default_rng(self.seed)
        speed = float(np.mean([p.truth for p in train_pairs])) + float(rng.normal(0.0, 30.0))
        angle = float(rng.uniform(-0.6, 0.6))
        self.omega_rad_s = (np.radians(abs(speed)) * np.array([np.cos(angle), np.sin(angle), 0.0])).tolist()

    def estimate_angular_velocity_batch(self, pairs):
        return np.tile(np.asarray(self.omega_rad_s, dtype=np.float64), (len(pairs), 1))

    def state(self):
        return {"omega_rad_s": self.omega_rad_s}

    def set_state(self, state):
        self.omega_rad_s = state["omega_rad_s"]


class FailsSeedOnce(SeededMean):
    """``SeededMean`` whose training of seed ``fail_seed`` raises the first time (remembered in ``marker_dir``)."""

    name = "fails-seed-once"

    def __init__(self, marker_dir, seed=0, fail_seed=1, **config):
        super().__init__(seed=seed, marker_dir=str(marker_dir), fail_seed=fail_seed, **config)
        self.marker_dir, self.fail_seed = marker_dir, fail_seed

    def fit(self, train_pairs):
        from pathlib import Path

        marker = Path(self.marker_dir) / f"{self.name}-seed-{self.seed}"
        if self.seed == self.fail_seed and not marker.exists():
            marker.write_text("failed once")
            raise RuntimeError(f"seed {self.seed} fails its first training")
        super().fit(train_pairs)


class MeetsOtherSeeds(SeededMean):
    """``SeededMean`` whose training waits, up to a minute, until ``together`` trainings have started.

    Each training leaves ``started-<seed>`` in ``marker_dir`` (files, as the trainings may run in other
    processes), and ``alone-<seed>`` when the others never came: trainings that run one after another
    leave that mark, trainings that run at once do not.
    """

    name = "meets-other-seeds"

    def __init__(self, marker_dir, seed=0, together=2, **config):
        super().__init__(seed=seed, marker_dir=str(marker_dir), together=together, **config)
        self.marker_dir, self.together = marker_dir, int(together)

    def fit(self, train_pairs):
        import time
        from pathlib import Path

        folder = Path(self.marker_dir)
        (folder / f"started-{self.seed}").write_text(str(time.time()))
        deadline = time.monotonic() + 60.0
        while len(list(folder.glob("started-*"))) < self.together:
            if time.monotonic() > deadline:
                (folder / f"alone-{self.seed}").write_text("the other trainings never started meanwhile")
                break
            time.sleep(0.05)
        super().fit(train_pairs)
