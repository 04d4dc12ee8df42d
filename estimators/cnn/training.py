"""The training loop every learned estimator shares (Sec. 4.2), whatever its network.

L2 loss between the network's output and the normalised speed (``SPEED_LOSSES["linear"]``,
the paper's; or, opt-in, between ``log(1 + speed)`` of both in degrees per Δt: ``"log"``,
which weighs an error near still as much as a proportional one on a fast turn), Adam with its default
hyper-parameters, batches of ``profile.batch_size`` (32), epochs balanced over 5° per Δt
speed bins by the undersampler (``sampling.balanced_epoch``; opt-in, ``natural_share`` of
each epoch is drawn at the train stream's own, mostly still, distribution instead:
``sampling.mixed_epoch``). After every epoch the
validation part is scored by weighted mean error (the benchmark's own metric, in degrees
per Δt, bins 0-50°) and the best epoch's weights are what training returns.

Seeded: epoch ``e`` draws its pairs from ``numpy.random.default_rng([seed, e])``, so a run
resumed after an interruption replays the same schedule. After every epoch the trainer
writes a resume checkpoint (weights, optimiser, history, best weights) atomically; a new
call with the same ``resume_path`` continues after the last finished epoch.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from hmbench.errors import HmbenchError
from hmbench_estimators.cnn.profiles import Profile
from hmbench_estimators.cnn.progress import TrainingProgress
from hmbench_estimators.cnn.sampling import mixed_epoch, speed_bins, stream_weights

#: Validation WME covers the benchmark's bins: [0, 5), ..., [45, 50) degrees per Δt.
VALIDATION_MAX_DEG = 50.0
_EVAL_BATCH = 128


@dataclass
class TrainingData:
    """What the trainer reads: N pairs, their truth, their split and a way to load inputs.

    Attributes:
        deg_per_dt: (N,) float ground truth, degrees per Δt.
        is_val: (N,) bool, True for the validation part.
        inputs: (K,) int indices -> (K, C, S, S) float32 network input, on the CPU.
    """

    deg_per_dt: np.ndarray
    is_val: np.ndarray
    inputs: Callable[[np.ndarray], torch.Tensor]


@dataclass
class TrainResult:
    """How training went; recorded with the weights.

    Attributes:
        best_epoch: 1-based epoch whose weights were kept.
        best_val_wme_deg: its validation WME (degrees per Δt), None without validation pairs.
        history: per epoch: ``epoch``, ``train_loss``, ``val_wme_deg``, ``wall_s``, and with
            ``natural_share`` also ``val_natural_mae_deg`` (``natural_mae``).
        resumed_after_epoch: epochs that an earlier, interrupted call had finished (0: none).
        train_pairs, val_pairs: pairs in each part.
    """

    best_epoch: int
    best_val_wme_deg: float | None
    history: list[dict[str, Any]] = field(default_factory=list)
    resumed_after_epoch: int = 0
    train_pairs: int = 0
    val_pairs: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"best_epoch": self.best_epoch, "best_val_wme_deg": self.best_val_wme_deg,
                "history": self.history, "resumed_after_epoch": self.resumed_after_epoch,
                "train_pairs": self.train_pairs, "val_pairs": self.val_pairs}


def validation_wme(truth_deg: np.ndarray, pred_deg: np.ndarray, bin_deg: float = 5.0,
                   max_deg: float = VALIDATION_MAX_DEG) -> float | None:
    """Mean over non-empty ``bin_deg`` bins below ``max_deg`` of the mean absolute error.

    Args:
        truth_deg, pred_deg: (N,) degrees per Δt.

    Returns:
        The WME in degrees per Δt; None when no pair lies below ``max_deg``.
    """
    truth_deg, pred_deg = np.asarray(truth_deg, float), np.asarray(pred_deg, float)
    inside = truth_deg < max_deg
    if not inside.any():
        return None
    return float(np.mean(_bin_mean_errors(truth_deg[inside], pred_deg[inside], bin_deg)[1]))


def _bin_mean_errors(truth_deg: np.ndarray, pred_deg: np.ndarray, bin_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(K,) non-empty speed bins of (N,) truth and (K,) mean absolute error in each, degrees per Δt."""
    bins = speed_bins(truth_deg, bin_deg)
    err = np.abs(truth_deg - pred_deg)
    present = np.unique(bins)
    return present, np.array([err[bins == b].mean() for b in present])


def default_optimizer(model: nn.Module, profile: Profile) -> torch.optim.Optimizer:
    """Adam with its default hyper-parameters (``profile.learning_rate``: 1e-3) on trainable weights."""
    return torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=profile.learning_rate)


def predict(model: nn.Module, data: TrainingData, indices: np.ndarray, device: str) -> np.ndarray:
    """(K,) float64 network output (normalised speed) for the pairs at ``indices``."""
    model.eval()
    out = []
    with torch.inference_mode():
        for lo in range(0, len(indices), _EVAL_BATCH):
            x = data.inputs(indices[lo:lo + _EVAL_BATCH]).to(device)
            out.append(model(x).double().cpu().numpy())
    return np.concatenate(out) if out else np.zeros(0)


class LogSpeedLoss(nn.Module):
    """L2 between ``log(1 + speed)`` of prediction and target, speeds in degrees per Δt
    (``normalised * scale_deg_per_dt``): a 1° error on a still pair costs what a 10° one
    does on a 20° turn, where L2 on the normalised speed makes the first ~100x cheaper."""

    def __init__(self, scale_deg_per_dt: float):
        super().__init__()
        self.scale_deg_per_dt = float(scale_deg_per_dt)

    def forward(self, prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        s = self.scale_deg_per_dt
        return nn.functional.mse_loss(torch.log1p(prediction * s), torch.log1p(target * s))


#: ``speed_loss`` name -> what it is (as ``describe()`` records it).
SPEED_LOSSES = {"linear": "L2 on speed / speed_scale_deg_per_dt",
                "log": "L2 on log(1 + speed in degrees per Δt)"}


def speed_loss(name: str, scale_deg_per_dt: float) -> nn.Module:
    """The training loss called ``name`` (a key of ``SPEED_LOSSES``)."""
    if name not in SPEED_LOSSES:
        raise HmbenchError(f"unknown speed_loss {name!r}", hint=f"choose one of {', '.join(SPEED_LOSSES)}")
    return nn.MSELoss() if name == "linear" else LogSpeedLoss(scale_deg_per_dt)


def natural_mae(truth_deg: np.ndarray, pred_deg: np.ndarray, stream_bin_counts: Mapping[int, int],
                bin_deg: float = 5.0) -> float | None:
    """The validation pairs' per-bin mean absolute errors weighted by the train stream's own
    bin counts: the MAE the stream's speed distribution would see (the validation part is
    kept balanced by bin, so its plain MAE would not). Degrees per Δt; None without pairs."""
    truth_deg, pred_deg = np.asarray(truth_deg, float), np.asarray(pred_deg, float)
    if truth_deg.size == 0:
        return None
    present, per_bin = _bin_mean_errors(truth_deg, pred_deg, bin_deg)
    weights = stream_weights(present, stream_bin_counts)
    if weights.sum() <= 0:
        return None
    return float(np.sum(weights * per_bin) / weights.sum())


def check_natural_share(natural_share: float | str) -> float:
    """``natural_share`` as a float in [0, 1) (a number, or its text as ``--natural-share`` gives it).

    Raises:
        HmbenchError: anything else.
    """
    try:
        value = float(natural_share) if isinstance(natural_share, (int, float, str)) else math.nan
    except ValueError:
        value = math.nan
    if isinstance(natural_share, bool) or not 0.0 <= value < 1.0:  # also rejects NaN
        raise HmbenchError(f"natural_share must be a number in [0, 1), got {natural_share!r}",
                           hint="e.g. --natural-share 0.5 (0: the paper's even draw over speed bins)")
    return value


def train(model: nn.Module, data: TrainingData, profile: Profile, scale_deg_per_dt: float, *,
          device: str = "cpu", seed: int = 0, progress: TrainingProgress | None = None,
          resume_path: Path | None = None,
          optimizer_factory: Callable[[nn.Module, Profile], torch.optim.Optimizer] = default_optimizer,
          trainable: Callable[[str], bool] | None = None, learning_rate_factor: float = 1.0,
          loss: str = "linear", natural_share: float = 0.0,
          stream_bin_counts: Mapping[str, int] | None = None) -> TrainResult:
    """Train ``model`` in place and leave the best epoch's weights in it.

    Args:
        model: maps (B, C, S, S) float32 inputs to (B,) float32 normalised speed in [0, 1].
        data: pairs, truth and split.
        profile: epochs, pairs per bin, batch size, learning rate.
        scale_deg_per_dt: the speed that the output 1 stands for; targets are
            ``min(deg_per_dt / scale, 1)``.
        device: ``cpu`` or ``cuda``.
        seed: seeds the epoch schedule and torch's generator.
        progress: receives the bar and per-epoch lines.
        resume_path: resume checkpoint file (written after every epoch, removed at the end).
        optimizer_factory: builds the optimiser (default: Adam with default settings).
        trainable: parameter name -> whether it trains; the others get ``requires_grad``
            False and stay as they are (None: all train).
        learning_rate_factor: multiplies ``profile.learning_rate`` (fine-tuning: 1/100).
        loss: a key of ``SPEED_LOSSES`` (``speed_loss``).
        natural_share: share of every epoch drawn at the train stream's own speed
            distribution instead of evenly per bin (``sampling.mixed_epoch``; 0, the
            paper's: none). The best epoch is then the one with the least
            ``(1 - share) * WME + share * natural_mae`` on validation. Needs ``stream_bin_counts``.
        stream_bin_counts: bin (as a string) -> pairs of the whole train stream
            (``store.PairStore.info["bin_counts"]``).

    Raises:
        HmbenchError: the data has no train pairs; ``natural_share`` outside [0, 1) or
            without ``stream_bin_counts``.
    """
    progress = progress or TrainingProgress()
    natural_share = check_natural_share(natural_share)
    if natural_share > 0.0 and not stream_bin_counts:
        raise HmbenchError("natural_share needs the train stream's bin counts", hint="pass stream_bin_counts")
    natural_counts = {int(b): int(n) for b, n in (stream_bin_counts or {}).items()}
    deg = np.asarray(data.deg_per_dt, dtype=np.float64)
    is_val = np.asarray(data.is_val, dtype=bool)
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    if train_idx.size == 0:
        raise HmbenchError("no train pairs left for training", hint="use a larger train split")
    targets = torch.from_numpy(np.clip(deg / scale_deg_per_dt, 0.0, 1.0)).float()
    train_bins = speed_bins(deg[train_idx], profile.bin_deg)
    samples_per_epoch = profile.samples_per_bin * int(np.unique(train_bins).size)
    steps = samples_per_epoch // profile.batch_size + (samples_per_epoch % profile.batch_size >= 2)

    torch.manual_seed(seed)
    model.to(device)
    if trainable is not None:
        for name, param in model.named_parameters():
            param.requires_grad_(bool(trainable(name)))
        if not any(p.requires_grad for p in model.parameters()):
            raise HmbenchError("no parameter of the model is left to train", hint="check the trainable predicate")
    if learning_rate_factor != 1.0:
        profile = dataclasses.replace(profile, learning_rate=profile.learning_rate * float(learning_rate_factor))
    initial_state = copy.deepcopy(model.state_dict())
    optimizer = optimizer_factory(model, profile)
    loss_fn = speed_loss(loss, scale_deg_per_dt)
    history: list[dict[str, Any]] = []
    best_score, best_state, best_epoch = math.inf, None, 0
    start = 0
    if resume_path is not None and resume_path.is_file():
        try:
            saved = torch.load(resume_path, map_location=device, weights_only=True)
            model.load_state_dict(saved["model"])
            optimizer.load_state_dict(saved["optimizer"])
            history, start = list(saved["history"]), int(saved["epoch"])
            best_score, best_epoch = float(saved["best_score"]), int(saved["best_epoch"])
            best_state = saved["best_model"]
            progress.message(f"resuming training after epoch {start} of {profile.epochs} ({resume_path})")
        except Exception as exc:  # an unreadable resume file costs the epochs it held, nothing more
            progress.message(f"ignoring unreadable resume checkpoint {resume_path}: {type(exc).__name__}: {exc}")
            torch.manual_seed(seed)
            model.load_state_dict(initial_state)  # the weights training started from (pretrained ones too)
            optimizer = optimizer_factory(model, profile)
            history, start, best_score, best_epoch, best_state = [], 0, math.inf, 0, None

    progress.start(profile.epochs, min(samples_per_epoch, steps * profile.batch_size), start)
    try:
        for epoch in range(start, profile.epochs):
            t0 = time.perf_counter()
            epoch_rng = np.random.default_rng([seed, epoch])
            epoch_idx = mixed_epoch(train_bins, profile.samples_per_bin, epoch_rng, natural_share, natural_counts)
            order = train_idx[epoch_idx]
            train_mode(model)
            loss_sum, seen = 0.0, 0
            for step in range(steps):
                batch = np.sort(order[step * profile.batch_size:(step + 1) * profile.batch_size])
                x = data.inputs(batch).to(device)
                y = targets[torch.from_numpy(batch)].to(device)
                optimizer.zero_grad(set_to_none=True)
                loss = loss_fn(model(x), y)
                loss.backward()
                optimizer.step()
                value = float(loss.detach())
                loss_sum += value * len(batch)
                seen += len(batch)
                progress.advance(len(batch), value)
            train_loss = loss_sum / max(seen, 1)
            val_wme = val_natural = None
            if val_idx.size:
                pred = predict(model, data, val_idx, device) * scale_deg_per_dt
                val_wme = validation_wme(deg[val_idx], pred, profile.bin_deg)
                if natural_share > 0.0:
                    val_natural = natural_mae(deg[val_idx], pred, natural_counts, profile.bin_deg)
            score = val_wme if val_wme is not None else train_loss
            if val_wme is not None and val_natural is not None:  # the epoch is chosen by the mix it trained on
                score = (1.0 - natural_share) * val_wme + natural_share * val_natural
            best = score < best_score
            if best:
                best_score, best_epoch = score, epoch + 1
                best_state = copy.deepcopy({k: v.detach() for k, v in model.state_dict().items()})
            history.append({"epoch": epoch + 1, "train_loss": train_loss, "val_wme_deg": val_wme,
                            "wall_s": time.perf_counter() - t0,
                            **({} if val_natural is None else {"val_natural_mae_deg": val_natural})})
            if resume_path is not None:
                _save_resume(resume_path, model, optimizer, history, epoch + 1, best_score, best_epoch, best_state)
            progress.epoch_done(epoch + 1, profile.epochs, train_loss, val_wme, best)
    finally:
        progress.close()
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    if resume_path is not None:
        resume_path.unlink(missing_ok=True)
    best_val = next((h["val_wme_deg"] for h in history if h["epoch"] == best_epoch), None)
    return TrainResult(best_epoch=best_epoch, best_val_wme_deg=best_val, history=history, resumed_after_epoch=start,
                       train_pairs=int(train_idx.size), val_pairs=int(val_idx.size))


def train_mode(model: nn.Module) -> None:
    """``model.train()``, except that modules whose parameters are all frozen stay in
    evaluation mode: a frozen part with batch normalisation must keep its running
    statistics and normalise as it will at inference, or "frozen" would still change it."""
    model.train()
    for module in model.modules():
        params = list(module.parameters())
        if params and not any(p.requires_grad for p in params):
            module.eval()


def _save_resume(path: Path, model: nn.Module, optimizer: torch.optim.Optimizer, history: list[dict[str, Any]],
                 epoch: int, best_score: float, best_epoch: int, best_state: dict[str, torch.Tensor] | None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save({"model": model.state_dict(), "optimizer": optimizer.state_dict(), "history": history,
                "epoch": epoch, "best_score": best_score, "best_epoch": best_epoch, "best_model": best_state}, tmp)
    os.replace(tmp, path)
