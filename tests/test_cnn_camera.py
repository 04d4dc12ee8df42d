"""The learned estimators' camera option (frames resampled to one canonical camera) and natural_share."""

import types

import cv2
import numpy as np
import pytest
import torch

import hmbench
from hmbench import cache, plugins
from hmbench.engine import runner
from hmbench.errors import HmbenchError
from hmbench.pair import Camera, Pair
from hmbench.protocol import Protocol
from hmbench_estimators.cnn import canonical, checkpoint, estimators, flownet_estimators, inputs, store
from hmbench_estimators.cnn.profiles import PROFILES
from tests import fakes
from tests.helpers_images import shifted_pair, textured_image

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = PROFILES["tiny"]
NINE = (estimators.VggFlow, estimators.VggFlowVisual, estimators.VggFlowVisualLate, estimators.VggFlowDoubleVisual,
        estimators.VggDoubleVisual, flownet_estimators.FlowNetWhole, flownet_estimators.FlowNetLast,
        flownet_estimators.FlowNetFinetune, flownet_estimators.FlowNetOnly)


def _blob(height, width, u, v, sigma=2.0):
    """(H, W) float32: a Gaussian spot centred on pixel (u, v)."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    return np.exp(-((xs - u) ** 2 + (ys - v) ** 2) / (2 * sigma ** 2)).astype(np.float32)


def _centroid(img):
    ys, xs = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    w = img.astype(np.float64)
    return float((xs * w).sum() / w.sum()), float((ys * w).sum() / w.sum())


# -- the resampling --------------------------------------------------------------------------


def test_a_frame_from_the_canonical_camera_is_left_as_it_is():
    img = textured_image(32, 32, seed=1)
    out = canonical.canonical_frame(img, canonical.canonical_camera(32), 32)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert np.abs(out.astype(int) - img).max() <= 1


def test_the_lab_camera_at_a_larger_size_is_a_plain_area_resize():
    img = textured_image(128, 128, seed=2)
    out = canonical.canonical_frame(img, Camera.from_fov(128, 128, canonical.CANONICAL_FOV_DEG), 32)
    native = cv2.resize(img, (32, 32), interpolation=cv2.INTER_AREA)
    assert np.abs(out.astype(int) - native).max() <= 1


def test_a_wide_camera_maps_a_point_where_the_change_of_intrinsics_says():
    cam = Camera(fx=200.0, fy=200.0, cx=330.0, cy=170.0, width=640, height=360)  # ~116° HFOV, off-centre
    size = 64
    u, v = 390.0, 140.0
    img = _blob(360, 640, u, v, sigma=6.0)
    out = canonical.canonical_frame(img, cam, size)
    h = canonical.canonical_homography(cam, size)
    want = h @ np.array([u, v, 1.0])
    got = _centroid(out)
    assert got == pytest.approx((want[0] / want[2], want[1] / want[2]), abs=0.3)
    assert np.allclose(h[2], [0, 0, 1]) and h[0, 1] == 0 == h[1, 0]  # a pure change of intrinsics


def test_what_the_canonical_camera_sees_beyond_the_source_frame_is_black():
    phone = Camera.from_fov(400, 300, 70.0)  # 4:3, ~55° vertically: the canonical 70° overhangs top and bottom
    img = np.full((300, 400, 3), 200, np.uint8)
    out = canonical.canonical_frame(img, phone, 64)
    assert (out[:4] == 0).all() and (out[-4:] == 0).all()
    assert (out[28:36] == 200).all()


def test_the_camera_given_at_another_resolution_is_rescaled_to_the_frame():
    img = textured_image(96, 96, seed=3)
    cam_at_192 = Camera.from_fov(192, 192, 90.0)
    a = canonical.canonical_frame(img, cam_at_192, 32)
    b = canonical.canonical_frame(img, cam_at_192.scaled(96, 96), 32)
    assert np.array_equal(a, b)


def test_flow_in_canonical_pixels_scales_with_the_focal_lengths():
    dx = 8
    pair = shifted_pair((dx, 0), seed=4, size_px=256)
    pair.camera = Camera.from_fov(256, 256, 100.0)
    size = 64
    f_c = canonical.canonical_camera(size).fx
    native = inputs.raw_parts([pair], inputs.FLOW, size)["flow"][0].astype(np.float32)
    canon = inputs.raw_parts([pair], inputs.FLOW, size, camera="canonical")["flow"][0].astype(np.float32)
    centre = (slice(16, 48), slice(16, 48))
    assert np.median(native[0][centre]) == pytest.approx(dx * size / 256, rel=0.1)
    assert np.median(canon[0][centre]) == pytest.approx(dx * f_c / pair.camera.fx, rel=0.1)
    assert abs(np.median(canon[1][centre])) < 0.2


def test_raw_parts_refuses_a_pair_without_a_camera_in_canonical_mode():
    pair = shifted_pair((1, 0), size_px=32)
    pair.camera = None
    with pytest.raises(HmbenchError, match="camera"):
        inputs.raw_parts([pair], inputs.DOUBLE_VISUAL, 32, camera="canonical")
    with pytest.raises(HmbenchError, match="unknown input_camera"):
        inputs.raw_parts([pair], inputs.DOUBLE_VISUAL, 32, camera="fisheye")


# -- the options -------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", NINE, ids=lambda c: c.name)
def test_the_default_options_key_nothing_new(cls):
    paper = cls(profile="tiny")
    same = cls(profile="tiny", input_camera="native", natural_share=0.0)
    assert same.describe() == paper.describe()
    assert "input_camera" not in paper.config and "natural_share" not in paper.config
    assert cache.cache_key(same.describe()) == cache.cache_key(paper.describe())
    assert paper.needs == type(paper).needs and "camera" not in paper.needs
    canon = cls(profile="tiny", input_camera="canonical", natural_share=0.25)
    assert canon.config["input_camera"] == "canonical" and canon.config["natural_share"] == 0.25
    assert canon.describe()["training"]["input_camera"]["fov_deg"] == canonical.CANONICAL_FOV_DEG
    assert canon.describe()["training"]["natural_share"] == 0.25
    assert "camera" in canon.needs and "camera" not in type(canon).needs  # per instance, not per class
    assert canon.training_options() == {"speed_loss": "linear", "input_camera": "canonical", "natural_share": 0.25}


def test_flownet_first_stage_gets_every_training_option():
    only = flownet_estimators.FlowNetOnly(profile="tiny", input_camera="canonical", natural_share=0.5, speed_loss="log")
    last = only._first_stage()
    assert last.name == "flownet-last" and last.training_options() == only.training_options()


def test_native_and_canonical_stores_never_share_a_key():
    assert store.store_key("k", TINY, 0) == store.store_key("k", TINY, 0, camera="native")
    assert store.store_key("k", TINY, 0, camera="canonical") != store.store_key("k", TINY, 0)


@pytest.mark.parametrize("bad", [-0.1, 1.0, 1.5, float("nan"), "lots"])
def test_natural_share_out_of_range_is_refused_when_built(bad):
    with pytest.raises(HmbenchError, match="natural_share"):
        estimators.VggFlow(profile="tiny", natural_share=bad)


def test_an_unknown_camera_mode_is_refused_when_built():
    with pytest.raises(HmbenchError, match="unknown input_camera 'wide'"):
        flownet_estimators.FlowNetWhole(profile="tiny", input_camera="wide")


# -- needs: skipped without a camera, NaN for a pair without one ----------------------------------


class _NoCamera(fakes.TinyDataset):
    name = "no-camera"
    provides = frozenset({"angular_velocity"})


def test_a_dataset_without_a_camera_skips_canonical_but_not_native(tmp_path):
    module = types.ModuleType("no_camera_plugin")
    module.register_datasets = hmbench.hookimpl(lambda register: register(_NoCamera))
    plugins.register_plugin(module, module.__name__)
    try:
        plan = runner.RunPlan(estimators=plugins.estimator_registry().select("vgg-flow"),
                              datasets=[(plugins.dataset_registry().get("no-camera"), "4")],
                              protocol=Protocol(width=16, height=16), out_dir=tmp_path / "run",
                              estimator_options={"vgg-flow": {"profile": "tiny", "input_camera": "canonical"}})
        _, results = runner.run(plan)
    finally:
        plugins.unregister_plugin(module.__name__)
    assert results[0].status == "skipped" and "needs camera" in results[0].error


def _train_pairs(n=48, size_px=32):
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        dx, dy = (int(v) for v in rng.integers(-6, 7, 2))
        p = shifted_pair((dx, dy), seed=i % 3, size_px=size_px, truth_deg_s=float(np.hypot(dx, dy)) * 9.0)
        p.pair_id = f"train/{i:04d}"
        out.append(p)
    return out


@pytest.fixture(scope="module")
def trained_canonical(tmp_path_factory):
    before = torch.get_num_threads()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HMBENCH_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
        torch.set_num_threads(1)
        try:
            est = estimators.VggFlow(profile="tiny", input_camera="canonical")
            est.fit(iter(_train_pairs()))
        finally:
            torch.set_num_threads(before)
    return est


def test_canonical_training_and_a_pair_without_a_camera_is_nan(trained_canonical, tmp_path):
    est = trained_canonical
    pairs = _train_pairs(3)
    blind = Pair(first=pairs[1].first, second=pairs[1].second, dt=pairs[1].dt, camera=None)
    out = est.estimate_batch([pairs[0], blind, pairs[2]])
    assert np.isfinite(out[[0, 2]]).all() and np.isnan(out[1])
    assert np.isnan(est.estimate_batch([blind])).all()
    est.save_fitted(tmp_path)
    again = estimators.VggFlow(profile="tiny", input_camera="canonical", weights=tmp_path / "model.pt")
    assert np.allclose(again.estimate_batch(pairs), est.estimate_batch(pairs), rtol=1e-4, atol=1e-4)


def test_a_checkpoint_of_another_camera_mode_is_refused_with_the_fix(trained_canonical, tmp_path):
    est = trained_canonical
    path = tmp_path / "canonical.pt"
    checkpoint.save_checkpoint(path, est.model.state_dict(), est._meta())
    assert checkpoint.load_checkpoint(path, est._expected_meta())[1]["camera"] == "canonical"
    with pytest.raises(HmbenchError, match=r"canonical\.pt was trained with input_camera='canonical', not input_camera='native'") \
            as caught:
        estimators.VggFlow(profile="tiny", weights=path)
    assert "--option vgg-flow.input_camera=canonical" in caught.value.hint
    older = tmp_path / "older.pt"  # made before the option: native
    meta = {k: v for k, v in est._meta().items() if k not in ("camera", "canonical_fov_deg")}
    checkpoint.save_checkpoint(older, est.model.state_dict(), meta)
    with pytest.raises(HmbenchError, match="input_camera='native', not input_camera='canonical'"):
        estimators.VggFlow(profile="tiny", input_camera="canonical", weights=older)
    estimators.VggFlow(profile="tiny", weights=older)  # loads as native


def test_natural_share_reaches_training(monkeypatch):
    seen = {}
    train = estimators.training.train

    def spy(*args, **kwargs):
        seen.update(kwargs)
        return train(*args, **kwargs)

    monkeypatch.setattr(estimators.training, "train", spy)
    est = estimators.VggFlow(profile="tiny", natural_share=0.3)
    est.fit(iter(_train_pairs(24)))
    assert seen["natural_share"] == 0.3 and sum(seen["stream_bin_counts"].values()) == 24
    assert np.isfinite(est.estimate_batch(_train_pairs(2))).all()
