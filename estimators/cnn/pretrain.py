"""Pretraining FlowNetS on the synthetic generator's exact flow (the role FlyingChairs played).

No pretrained FlowNetS can be downloaded here, so hmbench trains it itself: pairs of a
synthetic ``lab`` world with its own seed (``PRETRAIN_SEED_OFFSET + seed``, so neither the
benchmark's train nor its test pairs are among them), rendered at the network's input
side, their exact flow ``truth_extra["flow"]`` as target, the multi-scale endpoint-error
loss (``flownet.multiscale_epe``), Adam. The last sequence of that world's train split is
held out: the report gives the endpoint error (EPE, input pixels, per pair the mean over
valid pixels: not occluded, finite, at most the input side long, then the mean over pairs) there of the untrained network, of the pretrained one and of
OpenCV's DIS flow (``hmbench.flow``, the flow the VGG estimators use) on the same pairs.

The result is cached under ``<cache>/flownet-pretrain/<key>/`` (``flownets.pt``, an
``hmbench-checkpoint/1`` with architecture ``flownets``; ``report.json``), keyed by the
settings below, the profile and the seed, and shared by every estimator that needs it.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hmbench import cache, flow
from hmbench.errors import HmbenchError
from hmbench.protocol import from_command_line

from hmbench_estimators.cnn import checkpoint
from hmbench_estimators.cnn.flownet import FlowNetS, endpoint_error_px, multiscale_epe
from hmbench_estimators.cnn.inputs import IMAGE_MEAN
from hmbench_estimators.cnn.profiles import Profile

VERSION = "3"
FILE = "flownets.pt"
REPORT = "report.json"
PRETRAIN_SEED_OFFSET = 1000
_EVAL_BATCH = 32


@dataclass(frozen=True)
class PretrainSettings:
    """How FlowNetS is pretrained for one profile.

    Attributes:
        width: FlowNetS channel multiplier (1: published).
        net_px: input side (multiple of 64); frames are rendered at it.
        train_pairs, held_out_pairs: the pretraining world's train split has three sequences,
            ``train_pairs / 2`` pairs each; the first two are trained on, ``held_out_pairs``
            pairs spread over the last are scored (at most ``train_pairs / 2``).
        epochs, batch_size, learning_rate: Adam schedule.
    """

    width: float
    net_px: int
    train_pairs: int
    held_out_pairs: int
    epochs: int
    batch_size: int
    learning_rate: float

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


SETTINGS: dict[str, PretrainSettings] = {
    "paper": PretrainSettings(width=1.0, net_px=128, train_pairs=20000, held_out_pairs=1000, epochs=30,
                              batch_size=8, learning_rate=1e-4),
    "cpu": PretrainSettings(width=0.25, net_px=128, train_pairs=1000, held_out_pairs=100, epochs=14,
                            batch_size=16, learning_rate=2e-4),
    "tiny": PretrainSettings(width=1 / 16, net_px=64, train_pairs=48, held_out_pairs=12, epochs=4,
                             batch_size=8, learning_rate=1e-3),
}


def settings_for(profile: Profile) -> PretrainSettings:
    """The pretraining settings of a profile (unknown profile names fall back to ``cpu``'s)."""
    return SETTINGS.get(profile.name, SETTINGS["cpu"])


def frames_tensor(first: np.ndarray, second: np.ndarray) -> torch.Tensor:
    """(B, H, W, 3) uint8 RGB first and second frames -> (B, 6, H, W) float32 value/255 - 0.5."""
    x = np.concatenate([first, second], axis=-1).transpose(0, 3, 1, 2)
    return torch.from_numpy(np.ascontiguousarray(x)).float() / 255.0 - IMAGE_MEAN


def synthetic_flow_pairs(settings: PretrainSettings, seed: int) -> dict[str, np.ndarray]:
    """Render the pretraining world: ``first``, ``second`` (N, S, S, 3) uint8, ``flow`` (N, S, S, 2)
    float32 px (0 where not valid), ``valid`` (N, S, S) bool (not occluded, finite, at most S px
    long: the synthetic truth is undefined elsewhere) and ``held_out`` (N,) bool (the last
    sequence)."""
    from hmbench_datasets.synthetic.dataset import SyntheticDataset

    n = settings.train_pairs * 3 // 2
    dataset = SyntheticDataset(f"lab:seed={PRETRAIN_SEED_OFFSET + seed}:train_pairs={n}:test_pairs=1")
    protocol = from_command_line(5, f"{settings.net_px}x{settings.net_px}")
    first, second, flows, valid, ids = [], [], [], [], []
    for pair in dataset.pairs("train", protocol):
        first.append(pair.first)
        second.append(pair.second)
        f = np.asarray(pair.truth_extra["flow"], dtype=np.float32)
        ok = ~np.asarray(pair.truth_extra["occlusion_mask"], bool) & np.isfinite(f).all(-1) \
            & (np.linalg.norm(np.nan_to_num(f), axis=-1) <= settings.net_px)
        flows.append(np.where(ok[..., None], f, 0.0).astype(np.float32))
        valid.append(ok)
        ids.append(pair.pair_id)
    last_seq = ids[-1].split("/")[1]
    held_out = np.array([i.split("/")[1] == last_seq for i in ids])
    return {"first": np.stack(first), "second": np.stack(second), "flow": np.stack(flows), "valid": np.stack(valid),
            "held_out": held_out}


def evaluate_epe(net: FlowNetS, data: dict[str, np.ndarray], indices: np.ndarray) -> float:
    """Mean endpoint error (input px) of ``net`` over the pairs at ``indices``."""
    net.eval()
    errs = []
    with torch.inference_mode():
        for lo in range(0, len(indices), _EVAL_BATCH):
            idx = indices[lo:lo + _EVAL_BATCH]
            x = frames_tensor(data["first"][idx], data["second"][idx])
            target = torch.from_numpy(data["flow"][idx].transpose(0, 3, 1, 2).copy())
            valid = torch.from_numpy(data["valid"][idx])
            errs.append(endpoint_error_px(net(x), target, valid).double().numpy())
    return float(np.concatenate(errs).mean())


def dis_epe(data: dict[str, np.ndarray], indices: np.ndarray) -> float:
    """Mean endpoint error (px) of OpenCV DIS (``hmbench.flow``) on the same pairs."""
    est = flow.dense_flow_batch(list(data["first"][indices]), list(data["second"][indices]), "dis")
    est = np.nan_to_num(est, nan=0.0, posinf=0.0, neginf=0.0)
    err = np.linalg.norm(est - data["flow"][indices], axis=-1)
    valid = data["valid"][indices]
    return float(np.mean([e[v].mean() if v.any() else 0.0 for e, v in zip(err, valid)]))


def pretrain(settings: PretrainSettings, seed: int = 0, log: Any = None) -> tuple[dict[str, torch.Tensor],
                                                                                    dict[str, Any]]:
    """Pretrain a FlowNetS; (state dict, report: EPE of untrained / pretrained / DIS, timing)."""
    log = log or (lambda text: None)
    t0 = time.perf_counter()
    data = synthetic_flow_pairs(settings, seed)
    render_s = time.perf_counter() - t0
    train_idx, held_idx = np.flatnonzero(~data["held_out"]), np.flatnonzero(data["held_out"])
    held_idx = held_idx[::max(1, held_idx.size // settings.held_out_pairs)][:settings.held_out_pairs]
    if train_idx.size == 0 or held_idx.size == 0:
        raise HmbenchError("pretraining needs train and held-out pairs", hint="raise train_pairs / held_out_pairs")
    torch.manual_seed(seed)
    net = FlowNetS(settings.width)
    untrained = evaluate_epe(net, data, held_idx)
    optimizer = torch.optim.Adam(net.parameters(), lr=settings.learning_rate)
    rng = np.random.default_rng([seed, 7])
    history = []
    t1 = time.perf_counter()
    for epoch in range(settings.epochs):
        net.train()
        order = rng.permutation(train_idx)
        loss_sum, seen = 0.0, 0
        for lo in range(0, len(order), settings.batch_size):
            idx = np.sort(order[lo:lo + settings.batch_size])
            x = frames_tensor(data["first"][idx], data["second"][idx])
            target = torch.from_numpy(data["flow"][idx].transpose(0, 3, 1, 2).copy())
            loss = multiscale_epe(net(x), target, torch.from_numpy(data["valid"][idx]))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            loss_sum += float(loss.detach()) * len(idx)
            seen += len(idx)
        history.append({"epoch": epoch + 1, "train_loss": loss_sum / max(seen, 1)})
        log(f"flownets pretraining: epoch {epoch + 1}/{settings.epochs}  loss {loss_sum / max(seen, 1):.4f}")
    train_s = time.perf_counter() - t1
    pretrained = evaluate_epe(net, data, held_idx)
    report = {"settings": settings.to_dict(), "seed": seed, "dataset_seed": PRETRAIN_SEED_OFFSET + seed,
              "train_pairs": int(train_idx.size), "held_out_pairs": int(held_idx.size),
              "epe_px": {"untrained": untrained, "pretrained": pretrained, "dis": dis_epe(data, held_idx),
                         "zero_flow": float(np.mean([np.linalg.norm(f, axis=-1)[v].mean() if v.any() else 0.0
                                                     for f, v in zip(data["flow"][held_idx],
                                                                     data["valid"][held_idx])]))},
              "render_s": render_s, "train_s": train_s, "history": history}
    return net.eval().state_dict(), report


def cache_directory(settings: PretrainSettings, seed: int) -> Path:
    key = cache.cache_key({"flownets-pretrain": VERSION, "settings": settings.to_dict(), "seed": seed})
    return cache.cache_dir() / "flownet-pretrain" / key


def pretrained_flownets(profile: Profile, seed: int = 0, log: Any = None, force: bool = False,
                        ) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The cached pretrained FlowNetS of ``profile`` and ``seed`` (pretrained on first use).

    Returns:
        (state dict of ``FlowNetS(settings.width)``, report; ``report["cache"]`` is hit or miss).
    """
    settings = settings_for(profile)
    directory = cache_directory(settings, seed)
    expected = {"architecture": "flownets", "layout": "first+second",
                "profile": {"name": profile.name, **settings.to_dict()}}
    if not force and (directory / FILE).is_file():
        try:
            state, _ = checkpoint.load_checkpoint(directory / FILE, expected)
            FlowNetS(settings.width).load_state_dict(state)
            report = json.loads((directory / REPORT).read_text())
            return state, {**report, "cache": "hit", "path": str(directory / FILE)}
        except Exception as exc:  # an unreadable entry is pretrained again
            (log or (lambda text: None))(f"ignoring unreadable pretrained FlowNetS {directory}: {exc}")
    state, report = pretrain(settings, seed, log)

    def write(tmp: Path) -> None:
        checkpoint.save_checkpoint(tmp / FILE, state, {**expected, "report": report})
        (tmp / REPORT).write_text(json.dumps(report, indent=2))

    cache.write_dir_atomically(directory, write)
    return state, {**report, "cache": "miss", "path": str(directory / FILE)}
