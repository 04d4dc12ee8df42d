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
2. **A second motion** (``second_motion``): during a fast turn the fit often locks on to
   a hand (or a toy in it) that moves with the head, so stays put, while a pale, blurred
   wall streams by: the step comes out near zero. So a second rotation is fitted to the
   flow the first leaves unexplained (vectors more than ``second_outlier_px`` = 3 px from
   it); it replaces the first when its inliers cover at least ``second_min_coverage`` =
   15 % of the view (block coverage, as ``min_support``) and it turns more than the first
   by ``second_min_gain_deg`` = 2 degrees per frame: of two motions that each explain a
   part of the view, the larger is taken for the world's (``kornia-rotation``'s
   ``prefer_motion_margin`` argument, made per step). It fails where a hand moves on its
   own over a static view (the hand's motion is then taken).
   Opt-in, ``neighbour_retry`` refits a step much smaller than a neighbouring step
   (below ``neighbour_ratio`` of it, the neighbour over ``neighbour_min_deg`` degrees per
   frame) from the neighbours' rotations and keeps the photometrically preferred
   candidate.
3. **Composition.** ``R = R_1 R_2 ... R_Δt`` (each step's relative rotation, in the
   earlier camera's frame, so the product is the pair's ``R_first^T R_second``). The
   angular velocity is ``rotvec(R) / dt`` (rad/s, first camera frame), the speed its norm.
4. **NaN steps.** A step without an answer (too little trustworthy flow) is not bridged:
   the pair falls back to the two-frame fit of ``first`` and ``second``, which is NaN in
   turn when that fails too. So is a pair without a clip (a dataset that gives none).

Fails where ``kornia-rotation`` fails, step by step: motion blur (every step of a fast
turn is blurred; composing does not sharpen them), a hand filling the view for the
length of the clip, textureless walls (NaN steps, then the two-frame fallback).
Measured results, and the alternatives tried: docs/estimators/kornia-rotation.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from hmbench import geometry
from hmbench.pair import Pair
from hmbench_estimators.kornia_options import CLIP_DEFAULTS, CLIP_OPTIONS, PAIR_OPTIONS
from hmbench_estimators.kornia_rotation import KorniaRotationEstimator, torch_threads
from hmbench_estimators.rotation_retry import preferred_candidate
from hmbench_estimators.image_matching import photometric_agreement, prealigned_flow, warp_points_px

#: Every option (``kornia_options``: kornia-rotation's and the clip's own) by name, with its default.
DEFAULTS: dict[str, Any] = CLIP_DEFAULTS
_CLIP_OPTIONS = tuple(option.name for option in CLIP_OPTIONS)

StepKey = tuple[str, int, int, int, int]  # sequence, frame index, next frame index, H, W


class KorniaRotationClipEstimator(KorniaRotationEstimator):
    """Angular velocity from the composed frame-to-frame rotations over the pair's clip.

    Config: every option of ``kornia-rotation`` (``kornia_rotation.DEFAULTS``), applied to
    each step, and ``second_motion`` (bool), ``second_min_coverage``,
    ``second_min_gain_deg`` (degrees per frame), ``second_outlier_px``,
    ``neighbour_retry`` (bool), ``neighbour_ratio``, ``neighbour_min_deg`` (degrees per
    frame): see the module docstring, step 2.

    Convention: as ``KorniaRotationEstimator``: ``rotvec(R_rel) / dt`` in the first camera's
    frame, x right, y down, z forward.
    """

    name = "kornia-rotation-clip"
    version = "4"
    needs = frozenset({"camera", "clip"})

    options = (*PAIR_OPTIONS, *CLIP_OPTIONS)

    def __init__(self, **config: Any) -> None:
        opts = self.resolve_options(config)  # unknown names and values out of range raise here
        given = {key: opts[key] for key in config}
        super().__init__(**{key: value for key, value in given.items() if key not in _CLIP_OPTIONS})
        self.config = given
        self.opts = opts
        self._steps: dict[StepKey, np.ndarray] = {}
        self._prepared: dict[tuple[int, int], tuple] = {}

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
        self._prepared = {}
        omega = KorniaRotationEstimator.estimate_angular_velocity_batch(self, steps)
        rotvec = omega * np.array([s.dt for s in steps])[:, None]
        with torch_threads(torch.device(self.device)):
            if self.opts["second_motion"]:
                self._second_motion(steps, rotvec)
            if self.opts["neighbour_retry"]:
                self._retry_against_neighbours(keys, steps, rotvec)
        self._steps.update(zip(keys, rotvec))
        self._prepared = {}

    def _prepare(self, first: np.ndarray, second: np.ndarray):
        """The two-frame ``_prepare``, kept for this batch's later passes over the same step."""
        key = (id(first), id(second))
        got = self._prepared.get(key)
        if got is None:
            got = super()._prepare(first, second)
            self._prepared[key] = got
        return got

    def _second_motion(self, steps: list[Pair], rotvec: np.ndarray) -> None:
        """Fit a second rotation to the flow the first leaves unexplained; keep it when it
        covers enough of the view and turns more (a hand that moves with the head stays put
        while the world streams by). In place."""
        o = self.opts
        idx = [j for j in range(len(steps)) if np.all(np.isfinite(rotvec[j]))]
        if not idx:
            return
        K = np.stack([self._camera(steps[j]).K for j in idx])
        dt = np.array([steps[j].dt for j in idx])
        prep = [self._prepare(steps[j].first, steps[j].second) for j in idx]
        flows, weights = [], []
        for r, j in enumerate(idx):
            _, flow, tex = prep[r]
            h, w = flow.shape[:2]
            yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
            px, py = warp_points_px(self._homography(K[r], rotvec[j]), xx, yy)
            resid = np.hypot(flow[..., 0] - (px - xx), flow[..., 1] - (py - yy))
            weights.append((tex * ~(resid <= float(o["second_outlier_px"]))).astype(tex.dtype))
            flows.append(flow)
        om2, cov2 = np.full((len(idx), 3), np.nan), np.zeros(len(idx))
        by_shape: dict[tuple[int, ...], list[int]] = {}
        for r, f in enumerate(flows):  # the torch fit takes one frame size at a time
            by_shape.setdefault(f.shape, []).append(r)
        for rows in by_shape.values():
            om2[rows], cov2[rows], _ = self._fit(np.stack([flows[r] for r in rows]), np.stack([weights[r] for r in rows]),
                                                 K[rows], dt[rows])
        gain = np.radians(float(o["second_min_gain_deg"]))
        for r, j in enumerate(idx):
            r2 = om2[r] * dt[r]
            if (np.all(np.isfinite(r2)) and cov2[r] >= float(o["second_min_coverage"])
                    and np.linalg.norm(r2) > np.linalg.norm(rotvec[j]) + gain):
                rotvec[j] = r2

    @staticmethod
    def _neighbour(keys: dict[StepKey, int], rotvec: np.ndarray, key: StepKey, shift: int) -> np.ndarray | None:
        seq, i0, i1, h, w = key
        other = (seq, i0 + shift, i1 + shift, h, w)
        return rotvec[keys[other]] if other in keys else None

    def _retry_against_neighbours(self, keys: list[StepKey], steps: list[Pair], rotvec: np.ndarray) -> None:
        """Steps much smaller than a neighbour (or NaN) are refitted from the neighbours'
        rotations; in place. A forward then a backward sweep, so that a run of failed steps
        is repaired from both of its ends."""
        o = self.opts
        index = {k: j for j, k in enumerate(keys)}
        ratio, floor = float(o["neighbour_ratio"]), np.radians(float(o["neighbour_min_deg"]))
        order = sorted(range(len(keys)), key=lambda j: keys[j])
        for sweep in (order, order[::-1]):
            for j in sweep:
                near = [n for n in (self._neighbour(index, rotvec, keys[j], s) for s in (-1, 1))
                        if n is not None and np.all(np.isfinite(n))]
                big = max((float(np.linalg.norm(n)) for n in near), default=0.0)
                own = float(np.linalg.norm(rotvec[j])) if np.all(np.isfinite(rotvec[j])) else 0.0
                if big > floor and own < ratio * big:
                    rotvec[j] = self._refit_from(steps[j], rotvec[j], near)

    def _refit_from(self, step: Pair, own: np.ndarray, near: list[np.ndarray]) -> np.ndarray:
        """(3,) rad: the step refitted from each rotation of ``near`` (pre-aligned DIS, then
        IRLS from it, ``1 + retry_iterations`` times); the candidate that best aligns the
        frames wins, ``own`` when none converges."""
        o = self.opts
        K = self._camera(step).K
        (a, b), _, tex = self._prepare(step.first, step.second)
        dt = np.array([step.dt])
        cands = [own] if np.all(np.isfinite(own)) else []
        for guess in near:
            for it in range(1 + int(o["retry_iterations"])):
                flow = prealigned_flow(a, b, self._homography(K, guess), o["retry_flow_method"])
                om, _, _ = self._fit(flow[None], tex[None], K[None], dt, init=(guess / step.dt)[None] if it else None)
                if not np.all(np.isfinite(om[0])):
                    guess = None
                    break
                guess = om[0] * step.dt
            if guess is not None:
                cands.append(guess)
        if not cands:
            return own
        scores = [photometric_agreement(a, b, tex, self._homography(K, c), window_px=int(o["photometric_window_px"]),
                                        min_ncc=float(o["photometric_min_ncc"])) for c in cands]
        sizes = [float(np.linalg.norm(c)) for c in cands]
        return cands[preferred_candidate(scores, sizes, float(o["prefer_motion_margin"]))]

    def _compose(self, pair: Pair) -> np.ndarray | None:
        """(3,) rad/s: the composed rotation over the pair's steps over ``dt``; None if a step is NaN."""
        R = np.eye(3)
        for key in self._step_keys(pair):
            r = self._steps.get(key)
            if r is None or not np.all(np.isfinite(r)):
                return None
            R = R @ geometry.rotvec_to_matrix(r)
        return geometry.matrix_to_rotvec(R) / pair.dt
