"""kornia-rotation: the robust rotation fit on exact flow, end to end on rotating scenes,
the omega convention, camera handling, batching and devices."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest
import torch

from hmbench import geometry
from hmbench.errors import HmbenchError
from hmbench.pair import Camera, Pair
from hmbench.protocol import Protocol
from hmbench_datasets.synthetic.dataset import SyntheticDataset
from hmbench_estimators import rotation_fit, rotation_retry
from hmbench_estimators.image_matching import prealigned_flow, warp_points_px
from hmbench_estimators.kornia_rotation import KorniaRotationEstimator
from hmbench_estimators.rotation_retry import preferred_candidate
from tests.helpers_images import DT_S, RotatingScene, camera, random_pairs, textured_image

CAM = camera()  # 128x128, 70 degrees
DEG = np.pi / 180.0

ROTVECS_DEG = {
    "yaw-small": (0.0, 2.0, 0.0),
    "pitch-small": (-2.0, 0.0, 0.0),
    "roll-small": (0.0, 0.0, 3.0),
    "combined-small": (1.0, -1.5, 0.5),
    "yaw-40": (0.0, 40.0, 0.0),
    "pitch-40": (40.0, 0.0, 0.0),
    "roll-40": (0.0, 0.0, -40.0),
    "combined-40": (-20.0, 30.0, 10.0),
}


def rotation_only(**config) -> KorniaRotationEstimator:
    """The estimator with the pure-rotation model: these test scenes turn about the camera
    centre, while the default assumes a head camera turning about the neck."""
    return KorniaRotationEstimator(scene_distance_m=None, **config)


def _fit_flow(est: KorniaRotationEstimator, flows: np.ndarray, weight=None, dtype=torch.float64, device="cpu"):
    """omega * dt (B, 3) rad and coverage from (B, H, W, 2) flows, through the torch solver."""
    B = len(flows)
    K = torch.tensor(np.stack([CAM.K] * B), dtype=dtype, device=device)
    dt = torch.full((B,), DT_S, dtype=dtype, device=device)
    w = None if weight is None else torch.as_tensor(weight, dtype=dtype, device=device)
    omega, coverage, _ = est.angular_velocity_from_flow(torch.as_tensor(flows, dtype=dtype, device=device), K, dt, w)
    return (omega * DT_S).cpu().numpy(), coverage.cpu().numpy()


def _rotation_flows(rotvecs_deg) -> tuple[np.ndarray, np.ndarray]:
    rotvecs = np.array(rotvecs_deg, dtype=np.float64) * DEG
    flows = np.stack([geometry.rotation_flow(CAM.K, geometry.rotvec_to_matrix(r), CAM.height, CAM.width)
                      for r in rotvecs])
    return rotvecs, flows


def _with_patch(flow: np.ndarray, shift_px=(6.0, -4.0)) -> tuple[np.ndarray, np.ndarray]:
    """The flow with a third of the frame (a square at the bottom) moving by ``shift_px``."""
    side = int(round(np.sqrt(CAM.width * CAM.height / 3)))
    x0, y0 = (CAM.width - side) // 2, CAM.height - side
    out = flow.copy()
    out[y0:y0 + side, x0:x0 + side] = shift_px
    mask = np.zeros(flow.shape[:2], bool)
    mask[y0:y0 + side, x0:x0 + side] = True
    return out, mask


def _paste_moving_patch(pair: Pair, shift_px=(8, 5), seed=5) -> Pair:
    """The pair with a textured square (a third of the frame) that moves on its own by ``shift_px``."""
    side = int(round(np.sqrt(CAM.width * CAM.height / 3)))
    tex = textured_image(side, side, seed)
    x0, y0 = 20, CAM.height - side - 8
    first, second = pair.first.copy(), pair.second.copy()
    first[y0:y0 + side, x0:x0 + side] = tex
    second[y0 + shift_px[1]:y0 + shift_px[1] + side, x0 + shift_px[0]:x0 + shift_px[0] + side] = tex
    return Pair(first, second, pair.dt, pair.camera, truth=pair.truth, angular_velocity=pair.angular_velocity)


# ----------------------------------------------------------------- the solver on exact flow


def test_exact_recovery_from_rotation_flow():
    est = rotation_only()
    rotvecs, flows = _rotation_flows(list(ROTVECS_DEG.values()))
    got, coverage = _fit_flow(est, flows)
    for name, r, g in zip(ROTVECS_DEG, rotvecs, got):
        np.testing.assert_allclose(g, r, atol=1e-9, err_msg=name)
    assert np.all(coverage > 0.2)


def test_exact_recovery_without_ransac_is_the_linear_start():
    """With no RANSAC the first Gauss-Newton step from the identity is the linear solution;
    later steps converge to the exact rotation, also at 40 degrees."""
    rotvecs, flows = _rotation_flows([ROTVECS_DEG["combined-small"], ROTVECS_DEG["combined-40"]])
    got, _ = _fit_flow(rotation_only(n_hypotheses=0, irls_iterations=10, tukey_c_px=1e4), flows)
    np.testing.assert_allclose(got, rotvecs, atol=1e-9)


@pytest.mark.parametrize("rotvec_deg", [(0.5, 3.0, 0.2), (-4.0, 8.0, 1.0), (3.0, -20.0, 2.0)])
def test_solver_rejects_a_third_of_the_flow_moving_on_its_own(rotvec_deg):
    rotvecs, flows = _rotation_flows([rotvec_deg])
    flow, mask = _with_patch(flows[0])
    assert mask.mean() == pytest.approx(1 / 3, abs=0.01)
    got, _ = _fit_flow(rotation_only(), flow[None])
    np.testing.assert_allclose(got[0], rotvecs[0], atol=1e-6)
    # Plain least squares would be pulled towards the patch.
    ls, _ = _fit_flow(rotation_only(n_hypotheses=0, irls_iterations=10, tukey_c_px=1e4), flow[None])
    assert np.linalg.norm(ls[0] - rotvecs[0]) > 100 * np.linalg.norm(got[0] - rotvecs[0])


def test_solver_uses_weights():
    rotvecs, flows = _rotation_flows([(1.0, 2.0, 0.0)])
    noisy = flows.copy()
    noisy[0, :, :64] += np.random.default_rng(0).normal(0, 5, noisy[0, :, :64].shape)
    weight = np.ones((1, CAM.height, CAM.width))
    weight[0, :, :64] = 0.0  # distrust the noisy half
    got, _ = _fit_flow(rotation_only(), noisy, weight=weight)
    np.testing.assert_allclose(got[0], rotvecs[0], atol=1e-9)


def test_solver_is_differentiable_in_the_flow():
    _, flows = _rotation_flows([(1.0, 2.0, 0.5)])
    flow = torch.tensor(flows, dtype=torch.float64, requires_grad=True)
    est = rotation_only()
    K = torch.tensor(CAM.K[None])
    omega, _, _ = est.angular_velocity_from_flow(flow, K, torch.tensor([DT_S], dtype=torch.float64))
    omega.norm().backward()
    assert torch.isfinite(flow.grad).all() and flow.grad.abs().sum() > 0


def test_no_trusted_flow_gives_nan():
    _, flows = _rotation_flows([(1.0, 2.0, 0.0)])
    got, coverage = _fit_flow(rotation_only(), flows, weight=np.zeros((1, CAM.height, CAM.width)))
    assert np.all(np.isnan(got)) and coverage[0] == 0.0


# ----------------------------------------------------------------- end to end on rendered pairs


def test_recovers_rotations_of_rendered_pairs_and_the_pair_convention():
    """Per-axis angular velocity, sign included, matches ``Pair.angular_velocity``."""
    pairs = random_pairs(12, max_deg_per_dt=12.0, seed=3)
    omega = rotation_only().estimate_angular_velocity_batch([p.blind() for p in pairs])
    truth = np.stack([p.angular_velocity for p in pairs])
    err_deg_per_dt = np.degrees(np.abs(omega - truth)) * DT_S
    assert np.max(err_deg_per_dt) < 0.25, err_deg_per_dt
    speed = rotation_only().estimate_batch([p.blind() for p in pairs])
    np.testing.assert_allclose(speed, np.degrees(np.linalg.norm(omega, axis=1)), rtol=1e-9)


def test_signs_of_yaw_pitch_roll():
    scene = RotatingScene(seed=1)
    est = rotation_only()
    for axis in range(3):
        for sign in (1.0, -1.0):
            r = np.zeros(3)
            r[axis] = sign * 4.0 * DEG
            omega = est.estimate_angular_velocity_batch([scene.pair(r)])[0]
            assert np.sign(omega[axis]) == sign
            assert abs(omega[axis] * DT_S - r[axis]) < 0.1 * DEG
            assert np.all(np.abs(np.delete(omega, axis)) * DT_S < 0.1 * DEG)


def test_turns_beyond_dis_range_are_recovered_by_prealignment():
    """22-36 degrees per Δt moves the image 37-65 px, beyond the ~25 px DIS finds from
    zero: over several scenes and axes, the pre-aligned retry recovers nearly all."""
    turns = np.array([(0.0, 22.0, 0.0), (0.0, -26.0, 0.0), (24.0, 0.0, 0.0), (0.0, 30.0, 0.0), (-12.0, 28.0, 4.0),
                      (0.0, 36.0, 5.0)]) * DEG
    rows = [(r, scene.pair(r)) for scene in (RotatingScene(seed=seed) for seed in range(4)) for r in turns]
    got = rotation_only().estimate_angular_velocity_batch([pair for _, pair in rows]) * DT_S
    err_deg = np.degrees(np.abs(got - np.stack([r for r, _ in rows]))).max(axis=1)
    assert np.mean(err_deg < 0.25) >= 0.8, err_deg.round(2)


def _flow_settled_on_no_motion(monkeypatch) -> None:
    """Make DIS's first flow of every pair zero, as when it loses a fast turn and settles on
    no motion: the identity then explains that flow perfectly."""
    prepare = KorniaRotationEstimator._prepare

    def settled(self, first, second):
        greys, flow, tex = prepare(self, first, second)
        return greys, np.zeros_like(flow), tex

    monkeypatch.setattr(KorniaRotationEstimator, "_prepare", settled)


def test_template_check_retries_a_turn_whose_lost_flow_the_identity_explains(monkeypatch):
    """30-40 degree turns whose first flow says 'no motion': only the template check shows
    that the identity is wrong; it sends each pair to the retry, which finds the turn.
    Without the check they keep the identity. The routing is fixed by construction: the
    flow is zero and the templates see the turn's 50-70 px."""
    _flow_settled_on_no_motion(monkeypatch)
    retried = []
    retry = rotation_retry.retry_pairs

    def counting_retry(est, indices, *args):
        retried.extend(indices)
        return retry(est, indices, *args)

    monkeypatch.setattr(rotation_retry, "retry_pairs", counting_retry)
    turns = np.array([(0.0, 30.0, 0.0), (0.0, -40.0, 0.0), (32.0, 0.0, 0.0), (-10.0, 38.0, 6.0)]) * DEG
    # Each view half a turn off axis, so that both frames stay inside the scene's canvas.
    pairs = [RotatingScene(seed=k % 3).pair(r, base_rotvec_rad=-r / 2) for k, r in enumerate(turns)]
    checked = rotation_only().estimate_angular_velocity_batch(pairs) * DT_S
    assert len(retried) == len(pairs)
    assert np.degrees(np.abs(checked - turns)).max() < 1.0
    retried.clear()
    unchecked = rotation_only(check_templates=False).estimate_angular_velocity_batch(pairs) * DT_S
    assert retried == [] and np.degrees(np.abs(unchecked)).max() < 1e-3


def test_most_fast_turns_in_the_textured_room_are_recovered():
    """The 36 fastest test pairs under 50 degrees per Δt of the textured synthetic room (no
    hands, no imaging effects), with the default options: far beyond DIS's range, so each
    takes the retry, and on some DIS settles on a small rotation that explains its flow well
    (the template check catches those). Faster turns leave too little of the 70 degree view
    in both frames."""
    dataset, protocol = SyntheticDataset("textured:hands=0:effects=0:seed=1"), Protocol()
    deg_per_dt = dataset.truths("test", protocol) * protocol.frame_step / dataset.settings.fps
    below = np.flatnonzero(deg_per_dt < 50.0)
    fastest = below[np.argsort(deg_per_dt[below])[-36:]]
    assert deg_per_dt[fastest].min() > 30.0
    pairs = [dataset.pair("test", protocol, int(i), with_flow=False) for i in np.sort(fastest)]
    got = KorniaRotationEstimator().estimate_angular_velocity_batch([p.blind() for p in pairs])
    err_deg = np.array([np.degrees(np.abs(g - p.angular_velocity) * p.dt).max() for g, p in zip(got, pairs)])
    assert np.mean(err_deg < 2.0) >= 0.8, err_deg.round(1)


def test_robust_to_a_moving_patch_covering_a_third_of_the_frame():
    scene = RotatingScene(seed=4)
    for r_deg in ((0.0, 3.0, 0.0), (2.0, -1.0, 0.5)):
        r = np.array(r_deg) * DEG
        pair = _paste_moving_patch(scene.pair(r))
        got = rotation_only().estimate_angular_velocity_batch([pair])[0]
        assert np.degrees(np.abs(got * DT_S - r)).max() < 0.3, (r_deg, np.degrees(got * DT_S))


def test_textureless_pair_gives_nan():
    flat = np.full((CAM.height, CAM.width, 3), 128, np.uint8)
    assert np.isnan(rotation_only().estimate(Pair(flat, flat.copy(), DT_S, CAM)))


def test_a_warp_that_takes_pixels_behind_the_camera_gives_them_no_flow():
    """A candidate rotation may take part of a wide view behind the camera: the warp's
    division by zero gives NaN there (which the fit drops), not inf or a flow that comes
    from the far side."""
    wide = Camera.from_fov(128, 128, 170.0)
    H = geometry.rotation_homography(wide.K, geometry.rotvec_to_matrix(np.array([0.0, 60.0, 0.0]) * DEG))
    u, v = np.meshgrid(np.arange(128.0), np.arange(128.0))
    ahead = (np.stack([u, v, np.ones_like(u)], axis=-1) @ H.T)[..., 2] > 1e-6
    assert 0.2 < ahead.mean() < 0.8
    grey = cv2.cvtColor(textured_image(128, 128, seed=3), cv2.COLOR_RGB2GRAY)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a division by zero would warn
        x, y = warp_points_px(H, u, v)
        flow = prealigned_flow(grey, grey, H, "dis")
        lost = warp_points_px(H, np.array([np.nan, np.inf, 5.0]), np.array([0.0, 0.0, -np.inf]))  # non-finite flow
    assert np.isnan(lost).all()
    assert np.isnan(x[~ahead]).all() and np.isnan(y[~ahead]).all()
    assert np.isfinite(x[ahead]).all() and np.isfinite(y[ahead]).all()
    assert np.isnan(flow).any() and np.isfinite(flow).any()


@pytest.mark.parametrize("config", [{}, {"scene_distance_m": None}], ids=["default", "rotation-only"])
def test_batch_and_single_pairs_agree(config):
    pairs = [p.blind() for p in random_pairs(4, max_deg_per_dt=20.0, seed=8)]
    est = KorniaRotationEstimator(**config)
    batch = est.estimate_angular_velocity_batch(pairs)
    single = np.stack([est.estimate_angular_velocity_batch([p])[0] for p in pairs])
    np.testing.assert_allclose(batch, single, atol=1e-5)
    np.testing.assert_allclose(est.estimate_batch(pairs), [est.estimate(p) for p in pairs], atol=1e-4)


def test_mixed_frame_sizes_in_one_batch():
    small = Camera.from_fov(96, 96, 70.0)
    a = RotatingScene(seed=1).pair(np.array([0.0, 3.0, 0.0]) * DEG)
    b = RotatingScene(seed=1, cam=small).pair(np.array([0.0, 3.0, 0.0]) * DEG)
    out = rotation_only().estimate_angular_velocity_batch([a, b])
    np.testing.assert_allclose(out * DT_S, [[0.0, 3.0 * DEG, 0.0]] * 2, atol=0.15 * DEG)


def test_empty_batch():
    assert rotation_only().estimate_angular_velocity_batch([]).shape == (0, 3)


# ----------------------------------------------------------------- camera and options


def test_missing_camera_says_how_to_supply_one():
    pair = RotatingScene().pair(np.array([0.0, 2.0, 0.0]) * DEG)
    pair.camera = None
    with pytest.raises(HmbenchError) as info:
        rotation_only().estimate_batch([pair])
    assert "intrinsics" in str(info.value)
    assert "camera.json" in info.value.hint and "assume_hfov_deg" in info.value.hint


def test_assume_hfov_deg_builds_a_centred_camera():
    pair = RotatingScene().pair(np.array([1.0, 2.0, 0.0]) * DEG)
    with_camera = rotation_only().estimate_angular_velocity_batch([pair])
    pair.camera = None
    assumed = rotation_only(assume_hfov_deg=70.0).estimate_angular_velocity_batch([pair])
    np.testing.assert_allclose(assumed, with_camera, atol=1e-6)  # the helper's camera is centred, 70 degrees
    wider = rotation_only(assume_hfov_deg=100.0).estimate_batch([pair])[0]
    assert wider > np.degrees(np.linalg.norm(with_camera)) * 1.2  # a shorter focal length: more rotation


@pytest.mark.parametrize("config", [{"no_such_option": 1}, {"flow_method": "raft"}, {"retry_flow_method": "raft"},
                                    {"check_templates": "no"}, {"scene_distance_m": 0}, {"scene_distance_m": "far"},
                                    {"assume_hfov_deg": 200}])
def test_bad_options_raise(config):
    with pytest.raises(HmbenchError) as info:
        KorniaRotationEstimator(**config)
    assert info.value.hint


def test_identity():
    est = KorniaRotationEstimator(grid_step_px=8)
    assert est.name == "kornia-rotation" and est.needs == {"camera"} and est.gives_direction
    assert est.describe()["config"] == {"grid_step_px": 8}


# ----------------------------------------------------------------- devices


def test_cpu_device_and_dtypes_share_the_code_path():
    rotvecs, flows = _rotation_flows([(1.0, -2.0, 0.5)])
    est = rotation_only()
    est.device = "cpu"
    got32, _ = _fit_flow(est, flows, dtype=torch.float32)
    got64, _ = _fit_flow(est, flows, dtype=torch.float64)
    np.testing.assert_allclose(got32, rotvecs, atol=1e-6)
    np.testing.assert_allclose(got64, rotvecs, atol=1e-9)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    rotvecs, flows = _rotation_flows([(1.0, -2.0, 0.5), (0.0, 30.0, 0.0)])
    est = rotation_only()
    cpu, _ = _fit_flow(est, flows, dtype=torch.float32, device="cpu")
    cuda, _ = _fit_flow(est, flows, dtype=torch.float32, device="cuda")
    np.testing.assert_allclose(cuda, cpu, atol=1e-5)
    pairs = [p.blind() for p in random_pairs(4, max_deg_per_dt=10.0, seed=9)]
    on_cpu = est.estimate_angular_velocity_batch(pairs)
    est.device = "cuda"
    np.testing.assert_allclose(est.estimate_angular_velocity_batch(pairs), on_cpu, atol=1e-4)


def test_pivot_model_explains_the_parallax_of_a_camera_turning_about_the_neck():
    """A camera 13 cm from its pivot translates as it turns; near points then move more than
    the rotation explains. The pivot model gives each point its own inverse depth."""
    r = np.array([-6.0, 12.0, 1.0]) * DEG
    v, u = np.mgrid[0:CAM.height, 0:CAM.width].astype(np.float64)
    depth_m = 0.4 + 2.5 * (v / CAM.height) ** 2 + 0.3 * np.sin(u / 9.0) ** 2  # a near table, a far wall
    flow = _pivot_flow(r, depth_m)
    plain, _ = _fit_flow(rotation_only(tukey_c_px=5.0, irls_iterations=10), flow[None])
    pivot, _ = _fit_flow(KorniaRotationEstimator(tukey_c_px=5.0, irls_iterations=10, max_inverse_depth_m=4.0), flow[None])
    err = lambda g: np.degrees(np.linalg.norm(g[0] - r))
    assert err(pivot) < 0.05 and err(pivot) < err(plain) / 4, (err(pivot), err(plain))


def _pivot_flow(r: np.ndarray, depth_m: np.ndarray, pivot_m=(0.0, 0.10, -0.09)) -> np.ndarray:
    """(H, W, 2) exact flow of a camera turning by ``r`` (rad) about ``pivot_m`` (metres, its
    own frame) in front of a scene at ``depth_m`` (H, W) metres."""
    R = geometry.rotvec_to_matrix(r)
    pivot_m = np.asarray(pivot_m)
    v, u = np.mgrid[0:CAM.height, 0:CAM.width].astype(np.float64)
    X1 = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones_like(u)], -1) * depth_m[..., None]
    X2 = (X1 - pivot_m) @ R + pivot_m  # X2 = R^T (X1 - pivot) + pivot
    return np.stack([CAM.fx * X2[..., 0] / X2[..., 2] + CAM.cx - u, CAM.fy * X2[..., 1] / X2[..., 2] + CAM.cy - v], -1)


@pytest.mark.parametrize("rotvec_deg", [(-6.0, 12.0, 1.0), (20.0, -35.0, 4.0)])
def test_the_default_scene_distance_removes_the_parallax_of_a_camera_turning_about_the_neck(rotvec_deg):
    """A wall 3 m away, seen from a camera 13 cm from the neck's pivot: the rotation-only fit
    reads the camera's translation as ~3 % more rotation; the default model (the scene at
    ``scene_distance_m`` = 3 m) recovers the rotation exactly, and stays closer than the
    rotation-only fit for a wall at 2 or 6 m."""
    r = np.array(rotvec_deg) * DEG
    err = lambda est, flow: np.degrees(np.linalg.norm(_fit_flow(est, flow[None])[0][0] - r))
    wall_3m = _pivot_flow(r, np.full((CAM.height, CAM.width), 3.0))
    assert KorniaRotationEstimator().opts["scene_distance_m"] == 3.0
    assert err(KorniaRotationEstimator(), wall_3m) < 1e-3
    assert err(rotation_only(), wall_3m) > 0.01 * np.degrees(np.linalg.norm(r))
    for distance_m in (2.0, 6.0):
        wall = _pivot_flow(r, np.full((CAM.height, CAM.width), distance_m))
        assert err(KorniaRotationEstimator(), wall) < err(rotation_only(), wall)


@pytest.mark.parametrize("pivot_m, scene_inverse_depth_m", [((0.0, 0.10, -0.09), 1 / 3.0), ((0.05, -0.2, 0.1), 2.0),
                                                            (None, 0.0)])
def test_the_numpy_pivot_homography_is_the_torch_fit_model(pivot_m, scene_inverse_depth_m):
    """``geometry.pivot_plane_homography`` (the retry's warps) and the solver's model
    (``rotation_fit``, one scene depth) must stay one model: points the homography maps
    have no reprojection error under the fit."""
    R_rel = geometry.rotvec_to_matrix(np.array([-8.0, 15.0, 4.0]) * DEG)
    rng = np.random.default_rng(6)
    x1 = rng.uniform(0, CAM.width - 1, (50, 2))
    H = geometry.pivot_plane_homography(CAM.K, R_rel, pivot_m, scene_inverse_depth_m)
    x2 = np.column_stack([x1, np.ones(50)]) @ H.T
    K = torch.tensor(CAM.K)[None]
    error_px = rotation_fit.reprojection_error_px(
        torch.tensor(R_rel.T)[None], rotation_fit.bearings(torch.tensor(x1)[None], K),
        torch.tensor(x2[:, :2] / x2[:, 2:])[None], K, None if pivot_m is None else torch.tensor(pivot_m, dtype=torch.float64)[None],
        scene_inverse_depth_m=scene_inverse_depth_m)
    assert error_px.max() < 1e-9


def test_the_retry_keeps_the_best_score_unless_a_larger_rotation_is_within_the_margin():
    # Candidates as the retry orders them: the first fit, then the pre-alignments' fits.
    sizes = [0.01, 0.5, 0.6]
    assert preferred_candidate([0.9, 0.5, 0.7], sizes, 0.1) == 0  # nothing larger scores within 0.1
    assert preferred_candidate([0.9, 0.85, 0.82], sizes, 0.1) == 1  # two larger within: the better score
    assert preferred_candidate([0.9, 0.82, 0.85], sizes, 0.1) == 2
    assert preferred_candidate([0.9, 0.85, 0.82], sizes, 0.0) == 0  # no margin: the best score alone
    assert preferred_candidate([1.0, 0.75], [0.0, 0.5], 0.25) == 1  # the margin's edge counts as within
    assert preferred_candidate([0.6, 0.9], [0.5, 0.01], 0.1) == 1  # a larger rotation further below loses
    assert preferred_candidate([0.85, 0.9], [0.5, 0.01], 0.1) == 0  # ... one within the margin wins
    assert preferred_candidate([0.9, 0.88], [0.3, -1.0], 0.1) == 0  # an unknown rotation is never "larger"
    assert preferred_candidate([0.9, 0.9], [0.2, 0.2], 0.1) == 0  # a tie in size: the first


def test_a_patch_that_stays_put_during_a_fast_turn_is_mostly_not_followed():
    """A third of the frame stays put (a hand moving with the head) while the view turns 22
    or 28 degrees. The patch often aligns the frames about as well as the turn; then the
    larger rotation wins (``prefer_motion_margin``). Where the patch scores clearly better
    it is followed, so this holds for a share of the scenes, not for every one (without the
    margin the patch is followed in all of them)."""
    rows = [(np.array([0.0, yaw, 0.0]) * DEG, _paste_moving_patch(RotatingScene(seed=seed).pair(
        np.array([0.0, yaw, 0.0]) * DEG), shift_px=(0, 0), seed=patch_seed))
        for seed in range(6) for yaw in (22.0, 28.0) for patch_seed in (5, 6)]
    got = rotation_only().estimate_angular_velocity_batch([pair for _, pair in rows])
    recovered = [np.degrees(np.abs(g * DT_S - r)).max() < 0.3 for g, (r, _) in zip(got, rows)]
    assert np.mean(recovered) >= 0.4, np.mean(recovered)
