"""``kornia-rotation-clip``: ``kornia-rotation`` between consecutive frames, composed over the clip.

The clip track (``needs={"camera", "clip"}``): with every frame of a pair (``Pair.clip``,
``Δt + 1`` frames), a fast turn of 50 degrees per ``Δt`` = 5 frames is 10 degrees per
frame, within what DIS follows, where the two-frame fit of the pair often is not.

1. **Steps.** Each consecutive pair of clip frames ``(k, k + 1)`` is one step, fitted by
   the unchanged two-frame pipeline (``KorniaRotationEstimator``: DIS, the robust rotation
   fit, the large-motion retry, the roll refinement, the pivot model; every option of
   ``kornia-rotation`` applies) with ``dt_step = dt / Δt``. At stride 1, up to ``Δt`` pairs
   share a step: a step is keyed by (sequence, frame index) and fitted once per batch.
   Steps are not carried from one batch to the next (the ``Δt - 1`` steps two batches
   share are fitted twice, ~6 % more steps at a batch of 64): a pair's answer then depends
   only on its batch, which every executor cuts alike, so ``local``, ``process`` and
   ``dask`` agree.
2. **Neighbours** (``neighbour_retry``): a step whose rotation is much smaller than both
   of its neighbours' (below ``neighbour_ratio`` of the smaller one, and the neighbours
   over ``neighbour_min_deg``), the typical failure during a fast turn (the fit locked on
   to a hand or a blank wall), is fitted again with the neighbours' rotations as
   pre-alignment candidates (``rotation_retry``'s refinement and photometric choice).
3. **Composition.** ``R = R_1 R_2 ... R_Δt`` (each step's relative rotation, in the
   earlier camera's frame, so the product is the pair's ``R_first^T R_second``). The
   angular velocity is ``rotvec(R) / dt`` (rad/s, first camera frame), the speed its norm.
4. **NaN steps.** A step without an answer (too little trustworthy flow) is not bridged:
   the pair falls back to the two-frame fit of ``first`` and ``second``, which is NaN in
   turn when that fails too. So is a pair without a clip (a dataset that gives none).

Fails where ``kornia-rotation`` fails, step by step: motion blur (every step of a fast
turn is blurred; composing does not sharpen them), a hand filling the view for the
length of the clip, textureless walls (NaN steps, then the two-frame fallback).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hmbench import geometry, threads
from hmbench.errors import HmbenchError
from hmbench.pair import Pair
from hmbench_estimators import rotation_retry
from hmbench_estimators.kornia_rotation import DEFAULTS as PAIR_DEFAULTS
from hmbench_estimators.kornia_rotation import KorniaRotationEstimator
from hmbench_estimators.image_matching import photometric_agreement, prealigned_flow

DEFAULTS: dict[str, Any] = {
    **PAIR_DEFAULTS,
    "neighbour_retry": True,
    "neighbour_ratio": 0.5,
    "neighbour_min_deg": 1.0,
}
_CLIP_OPTIONS = ("neighbour_retry", "neighbour_ratio", "neighbour_min_deg")

StepKey = tuple[str, int, int, int, int]  # sequence, frame index, next frame index, H, W


class KorniaRotationClipEstimator(KorniaRotationEstimator):
    """Angular velocity from the composed frame-to-frame rotations over the pair's clip.

    Config: every option of ``kornia-rotation`` (``kornia_rotation.DEFAULTS``), applied to
    each step, and ``neighbour_retry`` (bool), ``neighbour_ratio``, ``neighbour_min_deg``
    (degrees per frame): see the module docstring, step 2.

    Convention: as ``KorniaRotationEstimator``: ``rotvec(R_rel) / dt`` in the first camera's
    frame, x right, y down, z forward.
    """

    name = "kornia-rotation-clip"
    version = "1"
    needs = frozenset({"camera", "clip"})

    def __init__(self, **config: Any) -> None:
        unknown = sorted(set(config) - set(DEFAULTS))
        if unknown:
            raise HmbenchError(f"unknown option(s) for {self.name}: {', '.join(unknown)}",
                               hint=f"valid options: {', '.join(DEFAULTS)}")
        clip_opts = {k: config.pop(k) for k in _CLIP_OPTIONS if k in config}
        super().__init__(**config)
        self.config = {**config, **clip_opts}
        self.opts = {**self.opts, **{k: DEFAULTS[k] for k in _CLIP_OPTIONS}, **clip_opts}
        if not isinstance(self.opts["neighbour_retry"], bool):
            raise HmbenchError(f"neighbour_retry must be true or false for {self.name}",
                               hint=f"e.g. --option {self.name}.neighbour_retry=false")
        self._steps: dict[StepKey, np.ndarray] = {}

    def estimate_angular_velocity_batch(self, pairs: Sequence[Pair]) -> np.ndarray:
        """(B, 3) float64 rad/s in the first camera's frame; NaN rows where unknown.

        Pairs with a clip compose their steps; the others, and those with a NaN step,
        get the two-frame fit.
        """
        out = np.full((len(pairs), 3), np.nan)
        clipped = [i for i, p in enumerate(pairs) if p.clip is not None and len(p.clip) >= 2]
        self._steps = {}  # this batch's steps only (see the module docstring)
        self._fit_steps([pairs[i] for i in clipped])
        fallback = [i for i in range(len(pairs)) if i not in set(clipped)]
        for i in clipped:
            composed = self._compose(pairs[i])
            if composed is None:
                fallback.append(i)
            else:
                out[i] = composed
        if fallback:
            fallback.sort()
            out[fallback] = super().estimate_angular_velocity_batch([pairs[i] for i in fallback])
        return out

    # ----------------------------------------------------------------- internals

    def _step_keys(self, pair: Pair) -> list[StepKey]:
        clip, (h, w) = pair.clip, pair.first.shape[:2]
        return [(clip.sequence, clip.indices[k], clip.indices[k + 1], h, w) for k in range(len(clip) - 1)]

    def _fit_steps(self, pairs: list[Pair]) -> None:
        """Fit every step of ``pairs``, once each, into ``self._steps``."""
        todo: dict[StepKey, Pair] = {}
        for p in pairs:
            dt_step = p.dt / (len(p.clip) - 1)
            for k, key in enumerate(self._step_keys(p)):
                if key not in todo:
                    todo[key] = Pair(first=p.clip[k], second=p.clip[k + 1], dt=dt_step, camera=p.camera,
                                     pair_id=f"{key[0]}:{key[1]}-{key[2]}")
        if not todo:
            return
        keys, steps = list(todo), list(todo.values())
        omega = KorniaRotationEstimator.estimate_angular_velocity_batch(self, steps)
        rotvec = omega * np.array([s.dt for s in steps])[:, None]
        if self.opts["neighbour_retry"]:
            self._retry_against_neighbours(keys, steps, rotvec)
        self._steps.update(zip(keys, rotvec))

    @staticmethod
    def _neighbour(keys: dict[StepKey, int], rotvec: np.ndarray, key: StepKey, shift: int) -> np.ndarray | None:
        seq, i0, i1, h, w = key
        other = (seq, i0 + shift, i1 + shift, h, w)
        return rotvec[keys[other]] if other in keys else None

    def _retry_against_neighbours(self, keys: list[StepKey], steps: list[Pair], rotvec: np.ndarray) -> None:
        """Steps much smaller than both neighbours are fitted again, pre-aligned by the
        neighbours' rotations; the photometrically preferred candidate wins. In place."""
        o = self.opts
        index = {k: j for j, k in enumerate(keys)}
        ratio, floor = float(o["neighbour_ratio"]), np.radians(float(o["neighbour_min_deg"]))
        doubtful: list[tuple[int, list[np.ndarray]]] = []
        for j, key in enumerate(keys):
            near = [self._neighbour(index, rotvec, key, s) for s in (-1, 1)]
            if any(n is None or not np.all(np.isfinite(n)) for n in near):
                continue
            sizes = [float(np.linalg.norm(n)) for n in near]
            own = float(np.linalg.norm(rotvec[j])) if np.all(np.isfinite(rotvec[j])) else 0.0
            if min(sizes) > floor and own < ratio * min(sizes):
                doubtful.append((j, [n.copy() for n in near]))
        if doubtful:
            chosen = threads.thread_map(lambda item: self._neighbour_candidates(steps[item[0]], rotvec[item[0]],
                                                                                item[1]), doubtful)
            for (j, _), r in zip(doubtful, chosen):
                rotvec[j] = r

    def _neighbour_candidates(self, step: Pair, own: np.ndarray, near: list[np.ndarray]) -> np.ndarray:
        """(3,) rad: the step's rotation among its own and the ones refined from ``near``."""
        o = self.opts
        K = self._camera(step).K
        (a, b), _, tex = self._prepare(step.first, step.second)
        cands = [own]
        for r in near:
            guess = r
            for _ in range(1 + int(o["retry_iterations"])):
                flow = prealigned_flow(a, b, self._homography(K, guess), o["retry_flow_method"])
                om, _, _ = self._fit(flow[None], tex[None], K[None], np.array([step.dt]))
                if not np.all(np.isfinite(om[0])):
                    break
                guess = om[0] * step.dt
            cands.append(guess)
        scores, sizes = [], []
        for c in cands:
            finite = bool(np.all(np.isfinite(c)))
            H = self._homography(K, c) if finite else None
            scores.append(photometric_agreement(a, b, tex, H, window_px=int(o["photometric_window_px"]),
                                                min_ncc=float(o["photometric_min_ncc"])) if finite else -1.0)
            sizes.append(float(np.linalg.norm(c)) if finite else -1.0)
        return cands[rotation_retry.preferred_candidate(scores, sizes, float(o["prefer_motion_margin"]))]

    def _compose(self, pair: Pair) -> np.ndarray | None:
        """(3,) rad/s: the composed rotation over the pair's steps over ``dt``; None if a step is NaN."""
        R = np.eye(3)
        for key in self._step_keys(pair):
            r = self._steps.get(key)
            if r is None or not np.all(np.isfinite(r)):
                return None
            R = R @ geometry.rotvec_to_matrix(r)
        return geometry.matrix_to_rotvec(R) / pair.dt
