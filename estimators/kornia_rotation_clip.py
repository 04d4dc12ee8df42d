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
   an object that moves with the head (a hand or a toy held up to the face, or in the
   ``hand_anchor=screen`` stress case every hand), so stays put, while a pale, blurred
   wall streams by: the step comes out near zero. So a second rotation is fitted to the
   flow the first leaves unexplained (vectors more than ``second_outlier_px`` = 3 px from
   it); it replaces the first when its inliers cover at least ``second_min_coverage`` =
   10 % of the view (block coverage, as ``min_support``) and it turns more than the first
   by ``second_min_gain_deg`` = 1 degree per frame: of two motions that each explain a
   part of the view, the larger is taken for the world's (``kornia-rotation``'s
   ``prefer_motion_margin`` argument, made per step), **unless the first owns the view's
   border**: where the first rotation explains at least ``border_share`` = 40 % of the
   border ring (``BORDER_RING_VECTORS`` grid rows at the top, columns at the left and
   right; ``border_share``, the function) and the second ``border_margin`` = 0.2 less,
   the first is kept. The world reaches the top and the sides of the view; a hand moving
   on its own over a still view (the body-anchored lab's common case) seldom does, and
   without this check its motion was taken for the world's (the 0-5 degree bin's excess).
3. **The world carried over** (``track_world``): a step next to one whose second motion
   was taken (the world moving at least ``track_min_deg`` = 2 degrees per frame) and that
   disagrees with it by more than ``track_agree_ratio`` = 30 % is fitted again on DIS
   computed after pre-aligning its second frame by the neighbour's rotation, the vectors
   its own first fit explains (the held object) left out; the refit replaces its rotation
   when it is nearer the neighbour's, and passes the motion on (forward, then backward).
   At the peak of a turn the blurred world is often too weak for the second fit on the
   step's own flow, but after the pre-alignment DIS follows it.
   Opt-in, ``neighbour_retry`` refits a step much smaller than a neighbouring step
   (below ``neighbour_ratio`` of it, the neighbour over ``neighbour_min_deg`` degrees per
   frame) from the neighbours' rotations and keeps the photometrically preferred
   candidate.
4. **Composition.** ``R = R_1 R_2 ... R_Δt`` (each step's relative rotation, in the
   earlier camera's frame, so the product is the pair's ``R_first^T R_second``). The
   angular velocity is ``rotvec(R) / dt`` (rad/s, first camera frame), the speed its norm.
5. **The pair's own fit** (``pair_fit``): where the composed rotation is under
   ``pair_below_deg`` = 20 degrees per ``dt``, the unchanged two-frame fit of ``first`` and
   ``second`` replaces it when the two agree (within ``pair_agree_deg`` = 2 degrees or
   ``pair_agree_ratio`` = 20 % of the composed rotation), when both are under
   ``pair_slow_deg`` = 5 degrees, or when the pair's fit owns the border of the pair's view
   and the composed rotation does not (as in step 2): one fit over ``dt`` carries one
   fit's error, where the
   composition adds up ``Δt`` steps' (the 0-5 degree bin was 0.92 against the two-frame
   estimator's 0.49 for this reason and for the hands' motions taken in step 2).
6. **NaN steps.** A step without an answer (too little trustworthy flow) is not bridged:
   the pair falls back to the two-frame fit of ``first`` and ``second``, which is NaN in
   turn when that fails too. So is a pair without a clip (a dataset that gives none).

The settings of steps 2, 3 and 5 were chosen on the synthetic lab's seeds 1 and 2 (both
hand anchorings), never on the reported test split or real footage;
docs/clip-track.md and docs/synthetic-clip-track-results.md have the figures. Fails where ``kornia-rotation``
fails, step by step: a hand or a held object filling the view for the length of the clip,
textureless walls (NaN steps, then the two-frame fallback), and the fastest, most blurred
steps of a turn, where no fit finds the world and none is near enough to carry it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from hmbench import geometry
from hmbench.pair import Pair
from hmbench_estimators.image_matching import photometric_agreement, prealigned_flow, warp_points_px
from hmbench_estimators.kornia_options import CLIP_DEFAULTS, CLIP_OPTIONS, PAIR_OPTIONS
from hmbench_estimators.kornia_rotation import KorniaRotationEstimator, Prepared, torch_threads
from hmbench_estimators.rotation_retry import preferred_candidate

#: Every option (``kornia_options``: kornia-rotation's and the clip's own) by name, with its default.
DEFAULTS: dict[str, Any] = CLIP_DEFAULTS
_CLIP_OPTIONS = tuple(option.name for option in CLIP_OPTIONS)
#: The view's border ring that the world's motion is expected to own: grid rows at the top
#: and grid columns at the left and right (the wearer's hands enter from the bottom).
BORDER_RING_VECTORS = 3

StepKey = tuple[str, int, int, int, int]  # sequence, frame index, next frame index, H, W


class KorniaRotationClipEstimator(KorniaRotationEstimator):
    """Angular velocity from the composed frame-to-frame rotations over the pair's clip.

    Config: every option of ``kornia-rotation`` (``kornia_rotation.DEFAULTS``), applied to
    each step, and ``second_motion`` (bool), ``second_min_coverage``,
    ``second_min_gain_deg`` (degrees per frame), ``second_outlier_px``, ``border_share``,
    ``border_margin`` (step 2), ``track_world`` (bool), ``track_min_deg`` (degrees per
    frame), ``track_agree_ratio`` (step 3), ``pair_fit`` (bool), ``pair_below_deg``,
    ``pair_agree_deg``, ``pair_slow_deg`` (degrees per ``dt``), ``pair_agree_ratio`` (step
    5), ``neighbour_retry`` (bool), ``neighbour_ratio``, ``neighbour_min_deg`` (degrees per
    frame): see the module docstring.

    Convention: as ``KorniaRotationEstimator``: ``rotvec(R_rel) / dt`` in the first camera's
    frame, x right, y down, z forward.
    """

    name = "kornia-rotation-clip"
    # 5: the border veto on the second motion, the world carried to neighbouring steps, the
    # two-frame fit where it agrees with the composed rotation or both are slow.
    version = "5"
    needs = frozenset({"camera", "clip"})

    options = (*PAIR_OPTIONS, *CLIP_OPTIONS)

    def __init__(self, **config: Any) -> None:
        opts = self.resolve_options(config)  # unknown names and values out of range raise here
        given = {key: opts[key] for key in config}
        super().__init__(**{key: value for key, value in given.items() if key not in _CLIP_OPTIONS})
        self.config = given
        self.opts = opts
        self._steps: dict[StepKey, np.ndarray] = {}
        self._prepared: dict[tuple[int, int], Prepared] = {}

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
        if self.opts["pair_fit"]:
            self._prefer_pair_fit(pairs, out, [i for i in clipped if i not in set(fallback)])
        if fallback:
            fallback.sort()
            out[fallback] = super().estimate_angular_velocity_batch([pairs[i] for i in fallback])
        return out

    # ----------------------------------------------------------------- internals

    def _step_keys(self, pair: Pair) -> list[StepKey]:
        clip, (h, w) = pair.clip, pair.first.shape[:2]
        assert clip is not None  # called for pairs with a clip only
        return [(clip.sequence, clip.indices[k], clip.indices[k + 1], h, w) for k in range(len(clip) - 1)]

    def _fit_steps(self, pairs: list[Pair]) -> None:
        """Fit every step of ``pairs``, once each, into ``self._steps``."""
        todo: dict[StepKey, Pair] = {}
        for p in pairs:
            assert p.clip is not None  # the caller passes the pairs with a clip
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
        first = rotvec.copy()
        with torch_threads(torch.device(self.device)):
            swapped = self._second_motion(steps, rotvec) if self.opts["second_motion"] else set()
            if self.opts["track_world"] and swapped:
                self._track_world(keys, steps, rotvec, first, swapped)
            if self.opts["neighbour_retry"]:
                self._retry_against_neighbours(keys, steps, rotvec)
        self._steps.update(zip(keys, rotvec))
        self._prepared = {}

    def _prepare(self, first: np.ndarray, second: np.ndarray) -> Prepared:
        """The two-frame ``_prepare``, kept for this batch's later passes over the same step."""
        key = (id(first), id(second))
        got = self._prepared.get(key)
        if got is None:
            got = super()._prepare(first, second)
            self._prepared[key] = got
        return got

    def _second_motion(self, steps: list[Pair], rotvec: np.ndarray) -> set[int]:
        """Fit a second rotation to the flow the first leaves unexplained; keep it when it
        covers enough of the view and turns more (a hand that moves with the head stays put
        while the world streams by), unless the first owns the view's border and the second
        does not. In place; returns the steps whose rotation was replaced."""
        o = self.opts
        idx = [j for j in range(len(steps)) if np.all(np.isfinite(rotvec[j]))]
        swapped: set[int] = set()
        if not idx:
            return swapped
        K = np.stack([self._camera(steps[j]).K for j in idx])
        dt = np.array([steps[j].dt for j in idx])
        prep = [self._prepare(steps[j].first, steps[j].second) for j in idx]
        flows, weights = [], []
        for r, j in enumerate(idx):
            _, flow, tex = prep[r]
            weights.append(self._unexplained(flow, tex, self._known_homography(K[r], rotvec[j])))
            flows.append(flow)
        om2, cov2 = np.full((len(idx), 3), np.nan), np.zeros(len(idx))
        by_shape: dict[tuple[int, ...], list[int]] = {}
        for r, f in enumerate(flows):  # the torch fit takes one frame size at a time
            by_shape.setdefault(f.shape, []).append(r)
        for rows in by_shape.values():
            om2[rows], cov2[rows], _ = self._fit(np.stack([flows[r] for r in rows]),
                                                 np.stack([weights[r] for r in rows]), K[rows], dt[rows])
        gain = np.radians(float(o["second_min_gain_deg"]))
        for r, j in enumerate(idx):
            r2 = om2[r] * dt[r]
            if not (np.all(np.isfinite(r2)) and cov2[r] >= float(o["second_min_coverage"])
                    and np.linalg.norm(r2) > np.linalg.norm(rotvec[j]) + gain):
                continue
            if self._owns_border(steps[j], rotvec[j], r2):
                continue  # the first motion owns the view's border and the second does not: the world's
            rotvec[j] = r2
            swapped.add(j)
        return swapped

    def _track_world(self, keys: list[StepKey], steps: list[Pair], rotvec: np.ndarray, first: np.ndarray,
                     swapped: set[int]) -> None:
        """Carry the world's motion from a step where a second motion was taken for it to the
        neighbouring steps that disagree with it: each is fitted again on DIS computed after
        pre-aligning its second frame by the neighbour's rotation, the view its own first
        fit explains (the object moving with the head) left out, and the refit replaces the
        step's rotation when it is nearer the neighbour's. Forward, then backward; a step
        taken over passes the motion on. In place."""
        o = self.opts
        index = {k: j for j, k in enumerate(keys)}
        order = sorted(range(len(keys)), key=lambda j: keys[j])
        carried = set(swapped)
        floor, ratio = np.radians(float(o["track_min_deg"])), float(o["track_agree_ratio"])
        for shift, sweep in ((-1, order), (1, order[::-1])):
            for j in sweep:
                seq, i0, i1, h, w = keys[j]
                n = index.get((seq, i0 + shift, i1 + shift, h, w))
                if n is None or n not in carried or j in swapped:
                    continue
                guess = rotvec[n]
                size = float(np.linalg.norm(guess))
                if not np.all(np.isfinite(guess)) or size < floor:
                    continue
                own = rotvec[j]
                if np.all(np.isfinite(own)) and np.linalg.norm(own - guess) <= ratio * size:
                    carried.add(j)  # it already moves with the world
                    continue
                refit = self._refit_excluding(steps[j], guess, first[j])
                if refit is None or (np.all(np.isfinite(own))
                                     and np.linalg.norm(refit - guess) >= np.linalg.norm(own - guess)):
                    continue
                rotvec[j] = refit
                carried.add(j)

    def _owns_border(self, step: Pair, own: np.ndarray, other: np.ndarray) -> bool:
        """True when the rotation ``own`` (3,) rad explains at least ``border_share`` of the
        step's border ring (the function ``border_share``) and ``other`` explains
        ``border_margin`` less; ``own`` is then taken for the world's (the world reaches the
        view's top and sides, an object in front of the camera seldom all of them)."""
        o = self.opts
        K = self._camera(step).K
        _, flow, _ = self._prepare(step.first, step.second)
        step_px, inlier_px = int(o["grid_step_px"]), float(o["tukey_c_px"])
        mine = border_share(flow, self._homography(K, own), step_px, inlier_px)
        if mine < float(o["border_share"]):
            return False
        return border_share(flow, self._homography(K, other), step_px, inlier_px) < mine - float(o["border_margin"])

    def _unexplained(self, flow: np.ndarray, tex: np.ndarray, H: np.ndarray) -> np.ndarray:
        """``tex`` (H, W) with the flow vectors (H, W, 2) px that the homography ``H`` (3, 3)
        explains, within ``second_outlier_px``, weighted 0: what another motion must fit."""
        h, w = flow.shape[:2]
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        resid = residual_px(flow, H, xx, yy)
        return (tex * ~(resid <= float(self.opts["second_outlier_px"]))).astype(tex.dtype)

    def _refit_excluding(self, step: Pair, guess: np.ndarray, held: np.ndarray) -> np.ndarray | None:
        """(3,) rad: the step fitted on DIS after pre-aligning by ``guess`` (3,) rad, without the
        vectors that the rotation ``held`` (the step's own first fit) explains on its unaligned
        flow; None when the fit has no answer."""
        o = self.opts
        K = self._camera(step).K
        (a, b), flow, tex = self._prepare(step.first, step.second)
        weight = tex
        if np.all(np.isfinite(held)):
            weight = self._unexplained(flow, tex, self._known_homography(K, held))
        aligned = prealigned_flow(a, b, self._known_homography(K, guess), o["flow_method"])  # _track_world checks it
        om, _, _ = self._fit(aligned[None], weight[None], K[None], np.array([step.dt]))
        return om[0] * step.dt if np.all(np.isfinite(om[0])) else None

    def _prefer_pair_fit(self, pairs: Sequence[Pair], out: np.ndarray, rows: list[int]) -> None:
        """Where the composed rotation is under ``pair_below_deg`` per ``dt``, the two-frame fit
        of the pair's own first and second frames replaces it when the two agree (within
        ``pair_agree_deg`` or ``pair_agree_ratio`` of the composed rotation), when both are
        under ``pair_slow_deg``, or when it owns the view's border and the composed rotation
        does not (``_owns_border``): one fit over ``dt`` carries one fit's error, not the sum
        of ``Δt`` steps' (the 0-5 degree bin), and a step that took a hand's motion for the
        world's is overruled where the pair's own flow says otherwise.
        ``out`` (B, 3) rad/s holds the composed rotations, updated in place at ``rows``."""
        o = self.opts
        below = np.radians(float(o["pair_below_deg"]))
        rows = [i for i in rows if np.linalg.norm(out[i]) * pairs[i].dt < below]
        if not rows:
            return
        # Without the large-motion retry: these pairs move little, and the retry's templates
        # and pre-aligned flows would cost about as much as the steps themselves.
        full, self.opts = self.opts, {**self.opts, "prealign": False}
        try:
            fitted = KorniaRotationEstimator.estimate_angular_velocity_batch(self, [pairs[i] for i in rows])
        finally:
            self.opts = full
        for i, pair_fit in zip(rows, fitted):
            if not np.all(np.isfinite(pair_fit)):
                continue
            gap = np.degrees(np.linalg.norm(pair_fit - out[i]) * pairs[i].dt)
            size = np.degrees(np.linalg.norm(out[i]) * pairs[i].dt)
            slow = max(size, np.degrees(np.linalg.norm(pair_fit) * pairs[i].dt)) < float(o["pair_slow_deg"])
            if slow or gap <= max(float(o["pair_agree_deg"]), float(o["pair_agree_ratio"]) * size) \
                    or self._owns_border(pairs[i], pair_fit * pairs[i].dt, out[i] * pairs[i].dt):
                out[i] = pair_fit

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
        for guess in near:  # finite (the caller's), then each finite refit
            for it in range(1 + int(o["retry_iterations"])):
                flow = prealigned_flow(a, b, self._known_homography(K, guess), o["retry_flow_method"])
                om, _, _ = self._fit(flow[None], tex[None], K[None], dt, init=(guess / step.dt)[None] if it else None)
                if not np.all(np.isfinite(om[0])):
                    break  # no answer: this start gives no candidate
                guess = om[0] * step.dt
            else:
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


def residual_px(flow: np.ndarray, H: np.ndarray, xx: np.ndarray, yy: np.ndarray) -> np.ndarray:
    """How far (px) each flow vector (..., 2) at the points ``xx``, ``yy`` (...) lies from the
    motion the homography ``H`` (3, 3) gives those points."""
    px, py = warp_points_px(H, xx, yy)
    return np.hypot(flow[..., 0] - (px - xx), flow[..., 1] - (py - yy))


def border_share(flow: np.ndarray, H: np.ndarray | None, step_px: int, inlier_px: float) -> float:
    """Share of the view's border ring (``BORDER_RING_VECTORS`` grid rows at the top, columns
    at the left and right) whose flow the motion ``H`` explains within ``inlier_px``.

    Args:
        flow: (H, W, 2) float32 pixels, first -> second; sampled every ``step_px`` as the fit does.
        H: (3, 3) first-frame -> second-frame pixels; None scores 0.

    Vectors that leave the frame are left out. 0 when none stays in view.
    """
    if H is None:
        return 0.0
    height, width = flow.shape[:2]
    off = step_px // 2
    vec = flow[off::step_px, off::step_px]
    yy, xx = np.mgrid[off:height:step_px, off:width:step_px].astype(np.float32)
    resid = residual_px(vec, H, xx, yy)
    tx, ty = xx + vec[..., 0], yy + vec[..., 1]
    inside = (tx >= 0) & (tx <= width - 1) & (ty >= 0) & (ty <= height - 1)
    ring = np.zeros(inside.shape, bool)
    n = BORDER_RING_VECTORS
    ring[:n], ring[:, :n], ring[:, -n:] = True, True, True
    seen = inside & ring
    return float((seen & (resid < inlier_px)).sum() / seen.sum()) if seen.any() else 0.0
