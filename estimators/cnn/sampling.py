"""Undersampling by speed bin (Sec. 4.2): every epoch sees the speed range evenly.

Head speeds are heavily skewed towards 0 (most of the time the head is still). Pairs are
binned by ground truth in ``bin_deg`` (5) degree per Δt steps; each epoch draws the same
number of pairs from every non-empty bin: crowded bins are undersampled (a fresh random
subset each epoch), and a bin with fewer pairs than its share is cycled through as often
as needed, so every bin weighs the same in the loss. Pairs at or above 50° per Δt (beyond
the benchmark's bins) form one last bin.

Not the paper's, opt-in: ``mixed_epoch`` draws a share of each epoch at the stream's own
speed distribution (``natural_draw``), so a network also learns to say "almost still",
which is most of what real head-camera footage is.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

#: Pairs at or above this speed (degrees per Δt; the benchmark's last bin edge) share one bin.
TOP_DEG = 50.0


def speed_bins(deg_per_dt: np.ndarray, bin_deg: float = 5.0, top_deg: float = TOP_DEG) -> np.ndarray:
    """(N,) int64 bin ``floor(speed / bin_deg)`` of (N,) speeds in degrees per Δt (>= 0).

    Speeds at or above ``top_deg`` all get bin ``floor(top_deg / bin_deg)``: the few very
    fast pairs beyond the scored range share one bin instead of getting one each.
    """
    speeds = np.asarray(deg_per_dt, dtype=np.float64)
    bins = np.floor(np.maximum(speeds, 0.0) / bin_deg).astype(np.int64)
    return np.minimum(bins, int(top_deg // bin_deg))


def balanced_epoch(bins: np.ndarray, per_bin: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of one epoch: ``per_bin`` from each non-empty bin, shuffled.

    Args:
        bins: (N,) int bin of each candidate pair.
        per_bin: pairs drawn from each non-empty bin.
        rng: the epoch's random generator (seed it per epoch for reproducible resumption).

    Returns:
        (per_bin * number of non-empty bins,) int64 indices into ``bins``. A bin with at
        least ``per_bin`` pairs contributes distinct ones; a smaller bin contributes all of
        its pairs, repeated in reshuffled rounds.
    """
    bins = np.asarray(bins)
    chosen = []
    for b in np.unique(bins):
        members = np.flatnonzero(bins == b)
        rounds = [rng.permutation(members) for _ in range(-(-per_bin // members.size))]
        chosen.append(np.concatenate(rounds)[:per_bin])
    if not chosen:
        return np.zeros(0, dtype=np.int64)
    return rng.permutation(np.concatenate(chosen)).astype(np.int64)


def stream_weights(present_bins: np.ndarray, stream_bin_counts: Mapping[int, int]) -> np.ndarray:
    """(K,) float64 stream count of each of K bins (0 for a bin the stream did not have)."""
    return np.array([float(stream_bin_counts.get(int(b), 0)) for b in present_bins])


def natural_draw(bins: np.ndarray, stream_bin_counts: dict[int, int], count: int,
                 rng: np.random.Generator) -> np.ndarray:
    """(count,) int64 indices into ``bins`` drawn at the stream's own speed distribution.

    The kept pairs are balanced by bin (``store`` caps each bin), so the natural
    distribution is rebuilt from ``stream_bin_counts`` (bin -> pairs of the whole train
    stream): a bin is picked with probability proportional to its stream count, then one of
    its kept pairs uniformly. Bins without kept pairs are left out. Real head-camera
    footage is mostly near still, which the balanced epochs see only a tenth of the time.
    """
    bins = np.asarray(bins)
    present = np.unique(bins)
    weights = stream_weights(present, stream_bin_counts)
    if count <= 0 or present.size == 0 or weights.sum() <= 0:
        return np.zeros(0, dtype=np.int64)
    picked = rng.choice(present.size, size=count, p=weights / weights.sum())
    out = np.empty(count, dtype=np.int64)
    for k in np.unique(picked):
        members = np.flatnonzero(bins == present[k])
        slots = np.flatnonzero(picked == k)
        out[slots] = members[rng.integers(members.size, size=slots.size)]
    return out


def mixed_epoch(bins: np.ndarray, per_bin: int, rng: np.random.Generator, natural_share: float = 0.0,
                stream_bin_counts: dict[int, int] | None = None) -> np.ndarray:
    """One epoch's indices: ``balanced_epoch`` with a share drawn at the natural distribution.

    ``natural_share`` 0 (the paper's) is exactly ``balanced_epoch``. Otherwise the epoch keeps
    its length, ``per_bin * bins``: ``round(per_bin * (1 - natural_share))`` pairs come from
    each bin as in ``balanced_epoch`` and the rest from ``natural_draw``, shuffled together.
    """
    if natural_share <= 0.0 or not stream_bin_counts:
        return balanced_epoch(bins, per_bin, rng)
    n_bins = int(np.unique(np.asarray(bins)).size)
    balanced_per_bin = int(round(per_bin * (1.0 - natural_share)))
    balanced = balanced_epoch(bins, balanced_per_bin, rng) if balanced_per_bin > 0 else np.zeros(0, np.int64)
    natural = natural_draw(bins, stream_bin_counts, per_bin * n_bins - balanced.size, rng)
    return rng.permutation(np.concatenate([balanced, natural])).astype(np.int64)
