"""Pretraining FlowNetS on the synthetic generator's exact flow (the role FlyingChairs played).

No pretrained FlowNetS can be downloaded here, so hmbench trains it itself: pairs of a
few synthetic ``lab`` worlds with their own seeds (``PRETRAIN_SEED_OFFSET + 1000 * seed + k``,
so neither the benchmark's train nor its test pairs are among them), rendered at the network's input
side, their exact flow ``truth_extra["flow"]`` as target, the multi-scale endpoint-error
loss (``flownet.multiscale_epe``), Adam with a one-cycle schedule, batches that over-sample
fast motion (``PretrainSettings.balance_px``: octave bands of mean flow), each batch flipped
or transposed at random (``dihedral``). The flow predictors start at zero; the ``cpu``
profile first trains on the same pairs down-sampled to 64 px (``downsampled_pairs``), then
at 128 px (``PretrainSettings.coarse_px``). The scored pairs come from another world's test
split: the report gives the endpoint error there (EPE, input pixels; per pair
the mean over valid pixels: not occluded, finite, at most the input side long; then the
mean over pairs) of the untrained network, the pretrained one, OpenCV's DIS flow
(``hmbench.flow``, the flow the VGG estimators use) and zero flow, over all held-out pairs,
separately over slow and fast ones (mean true flow below / above ``FAST_PX``) and per band
of mean true flow (``BAND_EDGES_PX``, with pair counts): the mean is dominated by the few
fast pairs, where DIS fails. It also gives the render and training times, wall and CPU
(``time.process_time``, all threads of the process).

The result is cached under ``<cache>/flownet-pretrain/<key>/`` (``flownets.pt``, an
``hmbench-checkpoint/1`` with architecture ``flownets``; ``report.json``), keyed by the
settings below, the seed and the synthetic generator's version, and shared by every
estimator that needs it.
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
from torch import nn

from hmbench import cache, flow
from hmbench.protocol import from_command_line
from hmbench_estimators.cnn import checkpoint
from hmbench_estimators.cnn.flownet import MULTISCALE_WEIGHTS, FlowNetS, endpoint_error_px, multiscale_epe
from hmbench_estimators.cnn.inputs import IMAGE_MEAN
from hmbench_estimators.cnn.profiles import Profile

VERSION = "5"  # 5: octave motion bands, zeroed flow predictors, a 64-px first stage (cpu)
FILE = "flownets.pt"
REPORT = "report.json"
PRETRAIN_SEED_OFFSET = 1000
_EVAL_BATCH = 32
#: Held-out pairs are reported in two groups by their mean true flow: slow below this, fast above.
FAST_PX = 5.0
#: ... and in finer motion bands: [0, 1), [1, 2), [2, 5), [5, 10), [10, 20), [20, inf) px of mean true flow.
BAND_EDGES_PX = (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, float("inf"))


@dataclass(frozen=True)
class PretrainSettings:
    """How FlowNetS is pretrained for one profile.

    Attributes:
        width: FlowNetS channel multiplier (1: published).
        net_px: input side (multiple of 64); frames are rendered at it.
        batch_norm: FlowNetS-BN (``flownet.FlowNetS``); the short CPU schedules need it.
        worlds, train_pairs: the pairs trained on come from the train splits of ``worlds``
            synthetic lab worlds (three sequences, each its own room and head motion),
            ``train_pairs`` in all: many short sequences, because neighbouring pairs of one
            sequence are nearly the same and a network memorises a few rooms.
        held_out_pairs: scored pairs, spread over the test split of one more world.
        steps, batch_size, learning_rate: Adam with a one-cycle schedule peaking at
            ``learning_rate``, ``steps`` batches drawn with replacement.
        coarse_px, coarse_steps, coarse_learning_rate: a first stage at ``coarse_px`` (None: none),
            on the same pairs area-down-sampled (``downsampled_pairs``: flow in the small frame's
            pixels), ``coarse_steps`` batches with their own Adam and one-cycle schedule
            peaking at ``coarse_learning_rate``; then the ``steps`` at ``net_px``. A step at half
            the side costs about a third, and the halved motions of the coarse frames are the
            easier problem: in short proxy runs of similar CPU time it beat training at
            ``net_px`` alone clearly (docs/estimators/cnn.md).
        balance_px, balanced_share: batches draw ``balanced_share`` of their pairs so that each
            octave band of mean true flow (``[0, b), [b, 2b), [2b, 4b), ...`` px of the stage's
            frames, b = ``balance_px``) is equally likely, the rest uniformly (``balance_px``
            None: all uniformly). Head motion is mostly still, so without it the fast pairs that
            dominate the endpoint error are rarely seen (FlyingChairs, the original pretraining
            set, has a broad motion distribution); with only balanced batches the network never
            learns to say "almost still" precisely. Octave bands, not bands of equal width: the
            train pairs reach a mean flow of over 100 px, and equal bands spent about half of
            every batch on the rare fast motion (docs/estimators/cnn.md).
        loss_weights: multi-scale loss weights of flow2 ... flow6 (``flownet.MULTISCALE_WEIGHTS``
            is the published long schedule's; short schedules weigh every scale equally, so
            that flow2, the scale FlowNet⁺ reads, learns early).

    Training starts from the initialisation of ``new_flownets`` with the five flow predictors
    zeroed (``_zero_flow_predictions``): from zero flow, not from ~10 px of noise.
    """

    width: float
    net_px: int
    batch_norm: bool
    worlds: int
    train_pairs: int
    held_out_pairs: int
    steps: int
    batch_size: int
    learning_rate: float
    coarse_px: int | None
    coarse_steps: int
    coarse_learning_rate: float
    balance_px: float | None
    balanced_share: float
    loss_weights: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


SETTINGS: dict[str, PretrainSettings] = {
    "paper": PretrainSettings(width=1.0, net_px=128, batch_norm=False, worlds=40, train_pairs=40000,
                              held_out_pairs=1000, steps=100_000, batch_size=8, learning_rate=1e-4,
                              coarse_px=None, coarse_steps=0, coarse_learning_rate=0.0,
                              balance_px=2.0, balanced_share=0.5, loss_weights=MULTISCALE_WEIGHTS),
    # about the CPU time of the earlier 3,000 steps at 128 px: a 64-px step costs ~0.35 of a 128-px one
    "cpu": PretrainSettings(width=0.25, net_px=128, batch_norm=True, worlds=16, train_pairs=6000,
                            held_out_pairs=500, steps=1200, batch_size=16, learning_rate=1e-3,
                            coarse_px=64, coarse_steps=4800, coarse_learning_rate=1e-3,
                            balance_px=2.0, balanced_share=0.5, loss_weights=(1.0,) * 5),
    "tiny": PretrainSettings(width=1 / 16, net_px=64, batch_norm=True, worlds=2, train_pairs=48,
                             held_out_pairs=12, steps=80, batch_size=8, learning_rate=1e-2,
                             coarse_px=None, coarse_steps=0, coarse_learning_rate=0.0,
                             balance_px=None, balanced_share=0.0, loss_weights=(1.0,) * 5),
}


def settings_for(profile: Profile) -> PretrainSettings:
    """The pretraining settings of a profile (unknown profile names fall back to ``cpu``'s)."""
    return SETTINGS.get(profile.name, SETTINGS["cpu"])


def new_flownets(settings: PretrainSettings) -> FlowNetS:
    """A freshly initialised FlowNetS of these settings' width and normalisation."""
    return FlowNetS(settings.width, settings.batch_norm)


def frames_tensor(first: np.ndarray, second: np.ndarray) -> torch.Tensor:
    """(B, H, W, 3) uint8 RGB first and second frames -> (B, 6, H, W) float32 value/255 - 0.5."""
    x = np.concatenate([first, second], axis=-1).transpose(0, 3, 1, 2)
    return torch.from_numpy(np.ascontiguousarray(x)).float() / 255.0 - IMAGE_MEAN


def synthetic_flow_pairs(settings: PretrainSettings, seed: int) -> dict[str, np.ndarray]:
    """Render the pretraining pairs: ``first``, ``second`` (N, S, S, 3) uint8, ``flow`` (N, S, S, 2)
    float32 px (0 where not valid), ``valid`` (N, S, S) bool (not occluded, finite, at most S px
    long: the synthetic truth is undefined elsewhere), ``mean_flow_px`` (N,) mean valid true
    flow length and ``held_out`` (N,) bool (the scored pairs)."""
    protocol = from_command_line(5, f"{settings.net_px}x{settings.net_px}")
    per_world = max(3, settings.train_pairs // settings.worlds)
    parts = [_render_pairs(_world(seed, k, per_world, 1), "train", protocol, settings.net_px, None)
             for k in range(settings.worlds)]
    held = _render_pairs(_world(seed, settings.worlds, 3, settings.held_out_pairs * 10), "test", protocol,
                         settings.net_px, settings.held_out_pairs)
    data = {key: np.concatenate([part[key] for part in [*parts, held]]) for key in held}
    data["held_out"] = np.arange(len(data["flow"])) >= sum(len(part["flow"]) for part in parts)
    return data


def _world_seed(seed: int, index: int) -> int:
    return PRETRAIN_SEED_OFFSET + 1000 * seed + index


def _world(seed: int, index: int, train_pairs: int, test_pairs: int) -> Any:
    """The ``index``-th pretraining world: a lab of its own seed, unrelated to any benchmark seed."""
    from hmbench_datasets.synthetic.dataset import SyntheticDataset

    return SyntheticDataset(f"lab:seed={_world_seed(seed, index)}:train_pairs={train_pairs}"
                            f":test_pairs={test_pairs}")


def generator_version() -> str:
    """The synthetic generator's version: other renders are other pretraining data."""
    from hmbench_datasets.synthetic.dataset import SyntheticDataset

    return SyntheticDataset.version


def _render_pairs(dataset: Any, split: str, protocol: Any, size_px: int, keep: int | None) -> dict[str, np.ndarray]:
    """The pairs of one split (every ``len / keep``-th one when ``keep`` is given) as arrays."""
    pairs = list(dataset.pairs(split, protocol))
    if keep is not None:
        pairs = pairs[::max(1, len(pairs) // keep)][:keep]
    flows, valid = [], []
    for pair in pairs:
        f = np.asarray(pair.truth_extra["flow"], dtype=np.float32)
        ok = ~np.asarray(pair.truth_extra["occlusion_mask"], bool) & np.isfinite(f).all(-1) \
            & (np.linalg.norm(np.nan_to_num(f), axis=-1) <= size_px)
        flows.append(np.where(ok[..., None], f, 0.0).astype(np.float32))
        valid.append(ok)
    flow_px, valid_px = np.stack(flows), np.stack(valid)
    return {"first": np.stack([p.first for p in pairs]), "second": np.stack([p.second for p in pairs]),
            "flow": flow_px, "valid": valid_px,
            "mean_flow_px": _mean_valid(np.linalg.norm(flow_px, axis=-1), valid_px)}


def _mean_valid(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(N, H, W) values, (N, H, W) bool -> (N,) mean over each pair's valid pixels (0 if none)."""
    count = valid.reshape(len(valid), -1).sum(1)
    total = np.where(valid, values, 0.0).reshape(len(valid), -1).sum(1)
    return np.where(count > 0, total / np.maximum(count, 1), 0.0)


def _batch(data: dict[str, np.ndarray], idx: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The pairs at ``idx`` as (B, 6, S, S) frames, (B, 2, S, S) flow px and (B, S, S) valid."""
    return (frames_tensor(data["first"][idx], data["second"][idx]),
            torch.from_numpy(data["flow"][idx].transpose(0, 3, 1, 2).copy()), torch.from_numpy(data["valid"][idx]))


def network_epe(net: FlowNetS, data: dict[str, np.ndarray], indices: np.ndarray) -> np.ndarray:
    """Per-pair endpoint error (input px) of ``net`` over the pairs at ``indices``, (len(indices),)."""
    net.eval()
    errs = []
    with torch.inference_mode():
        for lo in range(0, len(indices), _EVAL_BATCH):
            x, target, valid = _batch(data, indices[lo:lo + _EVAL_BATCH])
            errs.append(endpoint_error_px(net(x), target, valid).double().numpy())
    return np.concatenate(errs)


def dis_epe(data: dict[str, np.ndarray], indices: np.ndarray) -> np.ndarray:
    """Per-pair endpoint error (px) of OpenCV DIS (``hmbench.flow``) on the same pairs."""
    est = flow.dense_flow_batch(list(data["first"][indices]), list(data["second"][indices]), "dis")
    est = np.nan_to_num(est, nan=0.0, posinf=0.0, neginf=0.0)
    return _mean_valid(np.linalg.norm(est - data["flow"][indices], axis=-1), data["valid"][indices])


def _summary(per_pair: np.ndarray, fast: np.ndarray) -> dict[str, float | None]:
    """Mean endpoint error over all held-out pairs, the slow ones and the fast ones (None: no such pair)."""
    return {"all": float(per_pair.mean()), "slow": float(per_pair[~fast].mean()) if (~fast).any() else None,
            "fast": float(per_pair[fast].mean()) if fast.any() else None}


def _band_name(lo: float, hi: float) -> str:
    return f"{lo:g}-{hi:g}px" if np.isfinite(hi) else f">={lo:g}px"


def _by_band(per_pair: np.ndarray, mean_flow_px: np.ndarray) -> dict[str, dict[str, Any]]:
    """Mean endpoint error and pair count in each ``BAND_EDGES_PX`` band of mean true flow
    (epe None: no such pair)."""
    out = {}
    for lo, hi in zip(BAND_EDGES_PX[:-1], BAND_EDGES_PX[1:]):
        sel = (mean_flow_px >= lo) & (mean_flow_px < hi)
        out[_band_name(lo, hi)] = {"pairs": int(sel.sum()), "epe": float(per_pair[sel].mean()) if sel.any() else None}
    return out


def dihedral(frames: torch.Tensor, flow_px: torch.Tensor, valid: torch.Tensor,
             k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The ``k``-th (0..7) of the square's eight flips and transposes, applied to (B, 6, S, S)
    frames, (B, 2, S, S) flow and (B, S, S) valid, the flow's components moved with it: an
    exact new training pair (a left-right flip turns rightward motion leftward)."""
    if k & 1:  # left-right
        frames, flow_px, valid = frames.flip(-1), flow_px.flip(-1) * flow_px.new_tensor([-1.0, 1.0])[:, None, None], \
            valid.flip(-1)
    if k & 2:  # up-down
        frames, flow_px, valid = frames.flip(-2), flow_px.flip(-2) * flow_px.new_tensor([1.0, -1.0])[:, None, None], \
            valid.flip(-2)
    if k & 4:  # transpose: x and y swap
        frames, flow_px, valid = frames.transpose(-1, -2), flow_px.transpose(-1, -2).flip(1), valid.transpose(-1, -2)
    return frames.contiguous(), flow_px.contiguous(), valid.contiguous()


def _batch_weights(mean_flow_px: np.ndarray, balance_px: float | None, balanced_share: float) -> np.ndarray | None:
    """(N,) sampling probabilities: ``balanced_share`` spread so that every octave band of mean
    flow ([0, b), [b, 2b), [2b, 4b), ... px for ``balance_px`` b) is equally likely, the rest
    uniform (None: uniform)."""
    if balance_px is None or balanced_share <= 0:
        return None
    band = np.where(mean_flow_px < balance_px, 0,
                    1 + np.floor(np.log2(np.maximum(mean_flow_px, balance_px) / balance_px))).astype(int)
    balanced = 1.0 / np.bincount(band)[band]
    return balanced_share * balanced / balanced.sum() + (1.0 - balanced_share) / len(mean_flow_px)


def _zero_flow_predictions(net: FlowNetS) -> None:
    """Zero the five flow predictors: training starts from zero flow (a fair guess for head
    motion, which is mostly still) instead of the random initialisation's ~10 px of noise."""
    for k in range(2, 7):
        predictor = getattr(net, f"predict_flow{k}")
        nn.init.zeros_(predictor.weight)
        nn.init.zeros_(predictor.bias)


def downsampled_pairs(data: dict[str, np.ndarray], factor: int) -> dict[str, np.ndarray]:
    """The pairs ``factor`` times smaller: frames area-averaged, flow area-averaged and divided by
    ``factor`` (pixels of the smaller frame), valid where the whole ``factor`` x ``factor`` cell is."""
    n, size = len(data["flow"]), data["flow"].shape[1]
    s = size // factor

    def pool(a: np.ndarray) -> np.ndarray:
        return a.reshape(n, s, factor, s, factor, *a.shape[3:]).mean((2, 4))

    valid = np.asarray(data["valid"].reshape(n, s, factor, s, factor).all((2, 4)))
    flow_px = np.where(valid[..., None], pool(data["flow"]) / factor, 0.0).astype(np.float32)
    return {**data, "first": pool(data["first"].astype(np.float32)).round().astype(np.uint8),
            "second": pool(data["second"].astype(np.float32)).round().astype(np.uint8),
            "flow": flow_px, "valid": valid,
            "mean_flow_px": _mean_valid(np.linalg.norm(flow_px, axis=-1), valid)}


def _train_stage(net: FlowNetS, data: dict[str, np.ndarray], train_idx: np.ndarray, steps: int, learning_rate: float,
                 settings: PretrainSettings, rng: np.random.Generator, history: list[dict[str, Any]],
                 log: Any) -> None:
    """``steps`` Adam steps (a fresh optimiser, one-cycle schedule peaking at ``learning_rate``) on
    balanced, dihedrally augmented batches of ``data``'s pairs at ``train_idx``."""
    px = int(data["flow"].shape[1])
    optimizer = torch.optim.Adam(net.parameters(), lr=learning_rate)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=learning_rate, total_steps=steps, pct_start=0.1)
    p = _batch_weights(data["mean_flow_px"][train_idx], settings.balance_px, settings.balanced_share)
    loss_sum, seen = 0.0, 0
    log_every = max(1, steps // 10)
    net.train()
    for step in range(1, steps + 1):
        idx = np.sort(rng.choice(train_idx, settings.batch_size, replace=True, p=p))
        x, target, valid = dihedral(*_batch(data, idx), int(rng.integers(8)))
        loss = multiscale_epe(net(x), target, valid, settings.loss_weights)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        loss_sum, seen = loss_sum + float(loss.detach()), seen + 1
        if step % log_every == 0 or step == steps:
            history.append({"px": px, "step": step, "train_loss": loss_sum / seen})
            log(f"flownets pretraining at {px} px: step {step}/{steps}  loss {loss_sum / seen:.4f}")
            loss_sum, seen = 0.0, 0
    net.eval()


def pretrain(settings: PretrainSettings, seed: int = 0, log: Any = None) -> tuple[dict[str, torch.Tensor],
                                                                                    dict[str, Any]]:
    """Pretrain a FlowNetS; (state dict, report: held-out EPE of untrained / pretrained / DIS /
    zero flow, each over all, slow and fast pairs and per motion band, and timing).

    "Untrained" is ``new_flownets``' random initialisation; training starts from it with the
    flow predictors zeroed, the coarse stage first when the settings have one."""
    log = log or (lambda text: None)
    t0, c0 = time.perf_counter(), time.process_time()
    data = synthetic_flow_pairs(settings, seed)
    render_s, render_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    train_idx, held_idx = np.flatnonzero(~data["held_out"]), np.flatnonzero(data["held_out"])
    fast = data["mean_flow_px"][held_idx] >= FAST_PX
    torch.manual_seed(seed)
    net = new_flownets(settings)
    untrained = network_epe(net, data, held_idx)
    _zero_flow_predictions(net)
    rng = np.random.default_rng([seed, 7])
    history: list[dict[str, Any]] = []
    t1, c1 = time.perf_counter(), time.process_time()
    if settings.coarse_px is not None and settings.coarse_steps > 0:
        coarse = downsampled_pairs({key: data[key][train_idx] for key in data}, settings.net_px // settings.coarse_px)
        _train_stage(net, coarse, np.arange(len(train_idx)), settings.coarse_steps, settings.coarse_learning_rate,
                     settings, rng, history, log)
    _train_stage(net, data, train_idx, settings.steps, settings.learning_rate, settings, rng, history, log)
    train_s, train_cpu_s = time.perf_counter() - t1, time.process_time() - c1
    pretrained = network_epe(net, data, held_idx)
    zero = data["mean_flow_px"][held_idx]
    dis = dis_epe(data, held_idx)
    report = {"settings": settings.to_dict(), "seed": seed, "generator_version": generator_version(),
              "world_seeds": {"train": [_world_seed(seed, k) for k in range(settings.worlds)],
                              "held_out": _world_seed(seed, settings.worlds)},
              "train_pairs": int(train_idx.size), "held_out_pairs": int(held_idx.size),
              "held_out_fast_pairs": int(fast.sum()), "fast_px": FAST_PX,
              "epe_px": {"untrained": float(untrained.mean()), "pretrained": float(pretrained.mean()),
                         "dis": float(dis.mean()), "zero_flow": float(zero.mean())},
              "epe_px_by_speed": {name: _summary(values, fast) for name, values in
                                  (("untrained", untrained), ("pretrained", pretrained),
                                   ("dis", dis), ("zero_flow", zero))},
              "band_edges_px": [edge for edge in BAND_EDGES_PX if np.isfinite(edge)],
              "epe_px_by_band": {name: _by_band(values, zero) for name, values in
                                 (("untrained", untrained), ("pretrained", pretrained),
                                  ("dis", dis), ("zero_flow", zero))},
              "render_s": render_s, "render_cpu_s": render_cpu_s, "train_s": train_s,
              "train_cpu_s": train_cpu_s, "torch_threads": torch.get_num_threads(), "history": history}
    return net.eval().state_dict(), report


def cache_directory(settings: PretrainSettings, seed: int) -> Path:
    key = cache.cache_key({"flownets-pretrain": VERSION, "settings": settings.to_dict(), "seed": seed,
                           "generator": generator_version()})
    return cache.cache_dir() / "flownet-pretrain" / key


def pretrained_flownets(profile: Profile, seed: int = 0, log: Any = None, force: bool = False,
                        ) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The cached pretrained FlowNetS of ``profile`` and ``seed`` (pretrained on first use).

    Returns:
        (state dict of ``new_flownets(settings)``, report; ``report["cache"]`` is hit or miss).
    """
    settings = settings_for(profile)
    directory = cache_directory(settings, seed)
    expected = {"architecture": "flownets", "layout": "first+second",
                "profile": {"name": profile.name, **settings.to_dict()}}
    if not force and (directory / FILE).is_file():
        try:
            state, _ = checkpoint.load_checkpoint(directory / FILE, expected)
            new_flownets(settings).load_state_dict(state)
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
