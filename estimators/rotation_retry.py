"""kornia-rotation's large-motion retry: pairs whose first fit is doubtful are fitted again
on flows computed after pre-aligning the second frame, and the candidate rotation that
best aligns the frames is kept.

DIS loses motion beyond ~25 px (about 15 degrees per ``Δt`` at a 70 degree field of view)
and then often settles on a small wrong rotation. Per group of pairs:

1. **Doubt** (``retry_doubtful_pairs``): a pair is retried when its fit explains less than
   ``retry_below`` of its trusted flow, or (``check_templates``) when fewer than
   ``retry_below`` of its matched templates agree with the fit
   (``image_matching.templates_agree``).
2. **Candidates** (``retry_pairs``): the global shifts of the largest clusters of template
   displacements, and the rotations fitted to the template and to the ORB matches
   (``fit_matches``; ORB is rotation invariant, for fast roll). Each pre-aligns the second
   frame, DIS runs again, and the rotation is fitted to that flow.
3. **Refinement** (opt-in): each candidate is refined ``retry_iterations`` times (warp by
   it, DIS again with ``retry_flow_method``, refit): DIS recovers only part of a residual
   over ~10 px, and periodic texture such as the lab's drapes holds it ~25 % short; on
   the synthetic lab it did not pay for its flows (docs/estimators/kornia-rotation.md).
4. **Choice** (``preferred_candidate``): the candidate (the first fit among them) whose
   rotation best aligns the frames (``image_matching.photometric_agreement``) wins, except
   that a larger rotation within ``prefer_motion_margin`` of that score is preferred. A
   pre-aligned winner is refined ``winner_refinements`` times (warp by it, DIS again with
   ``retry_flow_method``, IRLS from it).

The thresholds are the estimator's options (``kornia_rotation.DEFAULTS``, step 4 of its
docstring). This module is the estimator's own: it takes the ``KorniaRotationEstimator``
and uses its options (``opts``), its flow fit (``_fit``) and refit (``_refine``), its
motion model (``_homography``), its device and its seeded RANSAC samples (``_uniforms``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

from hmbench import threads
from hmbench_estimators.image_matching import (
    orb_matches,
    photometric_agreements,
    prealigned_flow,
    shift_clusters_px,
    template_matches_batch,
    templates_agree,
    warp_points_px,
)
from hmbench_estimators.rotation_fit import fit_rotation

if TYPE_CHECKING:
    from hmbench_estimators.kornia_rotation import KorniaRotationEstimator, Prepared

#: Pre-alignment shifts per pair: the largest clusters of template displacements (the
#: view's motion, and a hand or toy moving on its own).
SHIFT_CANDIDATES = 2
#: The rotation fits to sparse matches: RANSAC hypotheses and IRLS steps (a few dozen
#: matches at most: cheap), and the inliers a fit to templates needs (the fit's minimum).
MATCH_HYPOTHESES = 64
MATCH_IRLS_ITERATIONS = 3
TEMPLATE_MIN_INLIERS = 3


def retry_doubtful_pairs(est: KorniaRotationEstimator, omega: np.ndarray, explained: np.ndarray,
                         prep: list[Prepared], K: np.ndarray, dt: np.ndarray) -> None:
    """Retry the pairs whose first fit is doubtful; update ``omega`` in place.

    Args:
        est: the estimator whose options and model the retry uses.
        omega: (B, 3) rad/s, each pair's first fit (NaN rows where unknown).
        explained: (B,) the share of each pair's trusted flow its fit explains.
        prep: B tuples ``((a, b), flow, texture)``: (H, W) uint8 grey frames, their
            (H, W, 2) flow and (H, W) texture weights (``KorniaRotationEstimator._prepare``).
        K: (B, 3, 3) intrinsics; dt: (B,) seconds.
    """
    o = est.opts
    low = [not explained[j] >= float(o["retry_below"]) for j in range(len(omega))]
    need = [j for j in range(len(omega)) if o["check_templates"] or low[j]]
    tmpl = dict(zip(need, template_matches_batch(
        [prep[j][0] for j in need], frame_px=int(o["template_frame_px"]), patch_px=int(o["template_patch_px"]),
        grid=int(o["template_grid"]), min_ncc=float(o["template_min_ncc"]))))
    retry = [j for j in need if low[j] or not templates_agree(
        tmpl[j], est._homography(K[j], omega[j] * dt[j]), share=float(o["retry_below"]),
        radius_px=float(o["template_agree_px"]))]
    if retry:
        retry_pairs(est, retry, omega, prep, K, dt, tmpl)


def retry_pairs(est: KorniaRotationEstimator, retry: list[int], omega: np.ndarray, prep: list[Prepared],
                K: np.ndarray, dt: np.ndarray, templates: dict[int, tuple]) -> None:
    """Try pre-aligned flows for the pairs ``retry``; update ``omega`` (B, 3) in place.

    ``prep``, ``K``, ``dt``: as for ``retry_doubtful_pairs``; ``templates``: each retried
    pair's ``template_matches``, by its index.

    Candidates: global shifts of template-match clusters, and the rotations fitted to
    the template and the ORB matches. The first fit and each candidate's are compared
    by ``photometric_agreement``: coverage would favour the pre-alignment itself
    (where DIS finds no residual, the flow is the pre-alignment's).
    """
    o = est.opts
    greys = {j: prep[j][0] for j in retry}
    tex = {j: prep[j][2] for j in retry}
    tmpl = [templates[j] for j in retry]
    orbs = threads.thread_map(lambda j: orb_matches(*greys[j]), retry)
    rot_t = fit_matches(est, tmpl, K[retry], min_inliers=TEMPLATE_MIN_INLIERS)
    rot_o = fit_matches(est, orbs, K[retry], min_inliers=int(o["orb_min_inliers"]))
    extra = threads.thread_map(
        lambda r: _candidate_flows(est, *greys[retry[r]], K[retry[r]], tmpl[r][1][tmpl[r][2]],
                                   [rot_t[r], rot_o[r]], omega[retry[r]] * dt[retry[r]]),
        list(range(len(retry))))
    owner = [j for j, flows in zip(retry, extra) for _ in flows]
    if not owner:
        return
    om2, _, _ = est._fit(np.stack([f for flows in extra for f in flows]), np.stack([tex[j] for j in owner]),
                         K[owner], dt[owner])
    for _ in range(int(o["retry_iterations"])):
        # DIS recovers only part of a residual motion of ~10 px or more (and periodic
        # texture such as drapes holds it there): warp by each candidate, compute the
        # flow again and refit, so that candidates converge before they are compared.
        live = [r for r in range(len(owner)) if np.all(np.isfinite(om2[r]))]
        if not live:
            break
        flows = threads.thread_map(lambda r: prealigned_flow(
            *greys[owner[r]], est._known_homography(K[owner[r]], om2[r] * dt[owner[r]]),
            o["retry_flow_method"]), live)
        js = [owner[r] for r in live]
        om3, _, _ = est._fit(np.stack(flows), np.stack([tex[j] for j in js]), K[js], dt[js])
        for q, r in enumerate(live):
            if np.all(np.isfinite(om3[q])):
                om2[r] = om3[q]
    cands: dict[int, list[np.ndarray]] = {j: [omega[j].copy()] for j in retry}
    for r, j in enumerate(owner):
        cands[j].append(om2[r])
    scores = threads.thread_map(
        lambda j: photometric_agreements(*greys[j], tex[j], [est._homography(K[j], w * dt[j]) for w in cands[j]],
                                         window_px=int(o["photometric_window_px"]),
                                         min_ncc=float(o["photometric_min_ncc"])),
        retry)
    margin = float(o["prefer_motion_margin"])
    moved = []  # pairs that keep a pre-aligned candidate rather than their first fit
    for j, sc in zip(retry, scores):
        size = [float(np.linalg.norm(c)) if np.all(np.isfinite(c)) else -1.0 for c in cands[j]]
        k = preferred_candidate(sc, size, margin)
        omega[j] = cands[j][k]
        if k > 0 and np.all(np.isfinite(omega[j])):
            moved.append(j)
    for _ in range(int(o["winner_refinements"]) if moved else 0):
        # Only the kept candidate is refined (warp by it, DIS again, IRLS from it): DIS
        # recovers only part of a residual of ~10 px, and refining every candidate before
        # the choice cost ~2.5x the retry's flows for no better choice on the lab.
        est._refine(moved, omega, greys, tex, K, dt, o["retry_flow_method"])


def preferred_candidate(scores: Sequence[float], sizes: Sequence[float], margin: float) -> int:
    """Index of the pre-alignment candidate a retry keeps.

    The best ``photometric_agreement`` wins, except that a larger rotation scoring within
    ``margin`` of it is preferred (the best-scoring such one; ties: the first): a region
    that stays put while the rest of the view streams by is more likely the wearer's hand
    than the world.

    Args:
        scores: (C,) each candidate's photometric agreement.
        sizes: (C,) each candidate's rotation size (any measure that grows with the angle),
            -1 where the rotation is unknown.
    """
    best = int(np.argmax(scores))
    close = [k for k in range(len(scores)) if scores[k] >= scores[best] - margin and sizes[k] > sizes[best]]
    if close:
        best = max(close, key=lambda k: scores[k])
    return best


def fit_matches(est: KorniaRotationEstimator, matches: list, K: np.ndarray, min_inliers: int) -> np.ndarray:
    """(R, 3) rad: rotation fitted to each pair's sparse matches; NaN where too few agree.

    Args:
        matches: R tuples ``(points (T, 2), displacements (T, 2), ok (T,))``, one T.
        K: (R, 3, 3) intrinsics.
        min_inliers: fewer inliers leave a pair's rotation unknown.

    Coarse matches are a few pixels off, so RANSAC's threshold and Tukey's ``c`` are wider
    than the dense fit's (``match_ransac_threshold_px``, ``match_tukey_c_px``).
    """
    dev = torch.device(est.device)
    pts = torch.from_numpy(np.stack([m[0] for m in matches])).to(dev, torch.float32)
    disp = torch.from_numpy(np.stack([m[1] for m in matches])).to(dev, torch.float32)
    ok = torch.from_numpy(np.stack([m[2] for m in matches])).to(dev, torch.float32)
    with torch.no_grad():
        fit = fit_rotation(pts, disp, ok, torch.from_numpy(K).to(dev, torch.float32), n_hypotheses=MATCH_HYPOTHESES,
                           ransac_threshold_px=float(est.opts["match_ransac_threshold_px"]),
                           irls_iterations=MATCH_IRLS_ITERATIONS, tukey_c_px=float(est.opts["match_tukey_c_px"]),
                           uniforms=est._uniforms(MATCH_HYPOTHESES, dev, torch.float32), min_inliers=min_inliers)
    rotvec = fit.rotvec.double().cpu().numpy()
    rotvec[~fit.determined.cpu().numpy()] = np.nan
    return rotvec


def _candidate_flows(est: KorniaRotationEstimator, a: np.ndarray, b: np.ndarray, K: np.ndarray, disp: np.ndarray,
                     rotvecs: list[np.ndarray], first: np.ndarray) -> list[np.ndarray]:
    """(H, W, 2) float32 flows a -> b, each computed after pre-aligning ``b``.

    Pre-alignments: the global shifts of the largest clusters of the coarse
    displacements ``disp`` (T, 2), and each rotation in ``rotvecs`` ((3,) rad) that is
    finite and over ``min_candidate_deg``, as its homography; those that move the frame's
    corners and centre within ``same_warp_px`` of the first fit ``first`` (3,) rad, or of
    an earlier candidate, are skipped.
    """
    o = est.opts
    shifts = shift_clusters_px(disp, radius_px=float(o["shift_cluster_px"]), min_shift_px=float(o["min_shift_px"]),
                               max_candidates=SHIFT_CANDIDATES)
    warps = [np.array([[1.0, 0.0, sx], [0.0, 1.0, sy], [0.0, 0.0, 1.0]]) for sx, sy in shifts]
    for r in rotvecs:
        if np.all(np.isfinite(r)) and np.linalg.norm(r) > np.radians(float(o["min_candidate_deg"])):
            warps.append(est._known_homography(K, r))
    height, width = a.shape
    probe_x = np.array([0.0, width - 1, 0.0, width - 1, (width - 1) / 2])
    probe_y = np.array([0.0, 0.0, height - 1, height - 1, (height - 1) / 2])

    def where(Hm: np.ndarray) -> np.ndarray:
        """(5, 2) where ``Hm`` takes the corners and the centre; NaN (never "seen") behind the camera."""
        return np.stack(warp_points_px(Hm, probe_x, probe_y), axis=1)

    seen: list[np.ndarray] = []
    if np.all(np.isfinite(first)):
        seen.append(where(est._known_homography(K, first)))
    out = []
    for Hm in warps:
        w = where(Hm)
        if any(np.abs(w - s).max() < float(o["same_warp_px"]) for s in seen):
            continue
        seen.append(w)
        out.append(prealigned_flow(a, b, Hm, o["flow_method"]))
    return out
