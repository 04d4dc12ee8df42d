"""Every built-in estimator is total (issue #14).

For any pair of finite uint8 RGB frames from 16x16 to 1920x1080 and any plausible camera,
``estimate_batch`` returns (B,) floats, each non-negative or NaN, and
``estimate_angular_velocity_batch`` (where given) (B, 3) finite values or NaN: a pair the
estimator cannot answer (no texture, too few inliers, a singular system, non-finite flow)
is NaN, never an exception that loses the pairs batched with it.

The tests are parametrised over the registry's built-in estimators, so a newly registered
one is covered. Learned estimators run the ``tiny`` profile with freshly initialised
weights, loaded as a checkpoint through ``load_fitted``: inference takes the same path
whatever the weights (training is what the CNN tests check). Other trainable estimators
are fitted once on a few shifted pairs.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from hmbench import flow, plugins
from hmbench.clip import Clip
from hmbench.estimator import Estimator
from hmbench.pair import Camera, Pair
from hmbench_estimators.cnn import checkpoint
from hmbench_estimators.cnn.estimators import CHECKPOINT_FILE, VggEstimator
from tests.helpers_images import DT_S, RotatingScene, random_pairs, textured_image
from tests.test_cnn_training import shift_pairs

pytestmark = pytest.mark.usefixtures("one_torch_thread")

DEG = np.pi / 180.0


def _builtin_estimator_names() -> list[str]:
    registry = plugins.estimator_registry()
    return [name for name, entry in sorted(registry.entries.items())
            if entry.plugin == plugins.BUILTIN_DISTRIBUTION and name not in registry.collisions]


NAMES = _builtin_estimator_names()


# ----------------------------------------------------------------- frames


def _constant(width: int, height: int, level: int) -> tuple[np.ndarray, np.ndarray]:
    frame = np.full((height, width, 3), level, np.uint8)
    return frame, frame.copy()


def _shifted_texture(width: int, height: int, shift_px=(3, 1), seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two crops of one texture, the content moving by ``shift_px`` (dx, dy)."""
    dx, dy = shift_px
    m = max(abs(dx), abs(dy))
    tex = textured_image(height + 2 * m, width + 2 * m, seed)
    return (np.ascontiguousarray(tex[m:m + height, m:m + width]),
            np.ascontiguousarray(tex[m - dy:m - dy + height, m - dx:m - dx + width]))


def _identical_texture(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    frame = textured_image(height, width, seed=1)
    return frame, frame.copy()


def _noise(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Two independent noise frames: nothing corresponds."""
    rng = np.random.default_rng(2)
    return tuple(rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(2))


def _bright_pixel(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """One white pixel on black, moving one pixel to the right."""
    first, second = _constant(width, height, 0)
    first[height // 2, width // 2] = 255
    second[height // 2, width // 2 + 1] = 255
    return first, second


def _stripes(width: int, height: int, vertical: bool) -> tuple[np.ndarray, np.ndarray]:
    """4 px stripes moving diagonally: only the motion across them can be seen (aperture problem)."""
    axis = 1 if vertical else 0
    n = width if vertical else height
    profile = ((np.arange(n) // 4) % 2 * 255).astype(np.uint8)
    first = np.broadcast_to(profile[None, :, None] if vertical else profile[:, None, None], (height, width, 3))
    first = np.ascontiguousarray(first)
    return first, np.roll(np.roll(first, 2, axis=axis), 2, axis=1 - axis)


def _textured_row(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """One row of noise on flat grey, moving 3 px along itself."""
    first, second = _constant(width, height, 128)
    row = np.random.default_rng(3).integers(0, 256, (width, 3), dtype=np.uint8)
    first[height // 2] = row
    second[height // 2] = np.roll(row, 3, axis=0)
    return first, second


def _textured_spot(width: int, height: int, side: int, top_left=(2, 2),
                   shift_px=(1, 0)) -> tuple[np.ndarray, np.ndarray]:
    """A small textured square on flat grey, moving by ``shift_px``: the few trusted flow
    vectors leave the rotation undetermined (such a pair raised a singular-matrix error in
    kornia-rotation's solver on some CPUs, issue #14)."""
    first, second = _constant(width, height, 128)
    tex = textured_image(side, side, seed=4)
    (y, x), (dx, dy) = top_left, shift_px
    first[y:y + side, x:x + side] = tex
    second[y + dy:y + dy + side, x + dx:x + dx + side] = tex
    return first, second


def _pair(frames: tuple[np.ndarray, np.ndarray], camera: Camera | None = None, pair_id: str = "") -> Pair:
    """A blind pair (no truth) of ``frames``; the camera defaults to a centred 70 degree one."""
    first, second = frames
    height, width = first.shape[:2]
    return Pair(first, second, DT_S, camera or Camera.from_fov(width, height, 70.0), pair_id=pair_id)


def _turn(seed: int, rotvec_deg) -> Pair:
    """A textured 128x128 pair under a real camera rotation (blind)."""
    return RotatingScene(seed=seed).pair(np.array(rotvec_deg) * DEG, pair_id=f"turn-{seed}").blind()


#: Each case is one batch. Frames are 128x128 with a centred 70 degree camera unless named.
CASES: dict[str, Callable[[], list[Pair]]] = {
    "constant": lambda: [_pair(_constant(128, 128, 90))],
    "black": lambda: [_pair(_constant(128, 128, 0))],
    "white": lambda: [_pair(_constant(128, 128, 255))],
    "identical": lambda: [_pair(_identical_texture(128, 128))],
    "one-bright-pixel": lambda: [_pair(_bright_pixel(128, 128))],
    "independent-noise": lambda: [_pair(_noise(128, 128))],
    "vertical-stripes": lambda: [_pair(_stripes(128, 128, vertical=True))],
    "horizontal-stripes": lambda: [_pair(_stripes(128, 128, vertical=False))],
    "one-textured-row": lambda: [_pair(_textured_row(128, 128))],
    "one-small-textured-spot": lambda: [_pair(_textured_spot(128, 128, 12)),
                                        _pair(_textured_spot(128, 128, 6, top_left=(100, 30), shift_px=(2, 1)))],
    "16x16": lambda: [_pair(_shifted_texture(16, 16)), _pair(_noise(16, 16)), _pair(_bright_pixel(16, 16))],
    "1280x720": lambda: [_pair(_shifted_texture(1280, 720, shift_px=(12, 5)))],
    "1920x1080": lambda: [_pair(_shifted_texture(1920, 1080, shift_px=(20, -6)))],
    "1920x16-and-16x1080": lambda: [_pair(_shifted_texture(1920, 16)), _pair(_shifted_texture(16, 1080))],
    "hfov-5": lambda: [_pair(_shifted_texture(128, 128), Camera.from_fov(128, 128, 5.0)),
                       _pair(_noise(128, 128), Camera.from_fov(128, 128, 5.0))],
    "hfov-170": lambda: [_pair(_shifted_texture(128, 128), Camera.from_fov(128, 128, 170.0)),
                         _pair(_textured_row(128, 128), Camera.from_fov(128, 128, 170.0))],
    "off-centre-principal-point": lambda: [
        _pair(_shifted_texture(128, 128), Camera(fx=90.0, fy=90.0, cx=6.0, cy=121.0, width=128, height=128))],
    # One degenerate pair beside normal ones: the situation of issue #14.
    "mixed-batch": lambda: [_turn(1, (0.0, 4.0, 0.0)), _pair(_constant(128, 128, 90), pair_id="constant"),
                            _pair(_bright_pixel(128, 128), pair_id="pixel"), _turn(2, (2.0, -3.0, 1.0)),
                            _pair(_noise(128, 128), pair_id="noise"), _pair(_textured_row(128, 128), pair_id="row"),
                            _pair(_stripes(128, 128, vertical=True), pair_id="stripes"), _turn(3, (0.0, 0.0, 6.0)),
                            _pair(_textured_spot(128, 128, 12), pair_id="spot")],
    "mixed-frame-sizes": lambda: [_turn(1, (0.0, 4.0, 0.0)), _pair(_constant(16, 16, 90)),
                                  _pair(_shifted_texture(64, 48)), _pair(_bright_pixel(16, 16))],
}


@functools.cache
def _case(name: str) -> list[Pair]:
    return CASES[name]()


# ----------------------------------------------------------------- estimators


def _load_untrained(estimator: VggEstimator, directory: Path) -> None:
    """Give a learned estimator freshly initialised weights, as a checkpoint it loads itself."""
    torch.manual_seed(0)
    model = estimator.build_model()
    meta = {"architecture": estimator.name, "layout": estimator.layout.name,
            "profile": estimator.profile.to_dict(), "speed_scale_deg_per_dt": 30.0}
    checkpoint.save_checkpoint(directory / CHECKPOINT_FILE, model.state_dict(), meta)
    estimator.load_fitted(directory)


def _make_ready(name: str, directory: Path) -> Estimator:
    factory = plugins.estimator_registry().get(name).load()
    takes_profile = "profile" in inspect.signature(factory).parameters
    estimator = factory(profile="tiny") if takes_profile else factory()
    if isinstance(estimator, VggEstimator):  # the VGG and FlowNet+ estimators
        _load_untrained(estimator, directory)
    elif estimator.trainable:
        estimator.fit(iter(shift_pairs(48)))
    return estimator


@pytest.fixture(scope="session")
def ready(tmp_path_factory) -> Callable[[str], Estimator]:
    """``ready(name)``: the estimator, able to answer; made once per session."""
    made: dict[str, Estimator] = {}

    def get(name: str) -> Estimator:
        if name not in made:
            made[name] = _make_ready(name, tmp_path_factory.mktemp(f"fitted-{name}"))
        estimator = made[name]
        missing = set(estimator.needs) - {"camera", "clip"}  # every fuzz pair has a camera and can get a clip
        if missing:
            pytest.skip(f"{name} needs {', '.join(sorted(missing))}, which these pairs do not provide")
        return estimator

    return get


def _with_clips(pairs: list[Pair]) -> list[Pair]:
    """The pairs with a three-frame clip each: first, their 50/50 blend, second (the blend is
    what a frame between two degenerate frames of these kinds looks like)."""
    out = []
    for i, p in enumerate(pairs):
        middle = ((p.first.astype(np.uint16) + p.second) // 2).astype(np.uint8)
        out.append(dataclasses.replace(p, clip=Clip(p.pair_id or f"fuzz-{i}", (0, 1, 2), (p.first, middle, p.second))))
    return out


def _assert_total(estimator: Estimator, pairs: list[Pair]) -> None:
    """Right shape, float, every speed non-negative or NaN, every angular velocity finite or NaN."""
    if "clip" in estimator.needs:
        pairs = _with_clips(pairs)
    speed = np.asarray(estimator.estimate_batch(pairs))
    assert speed.shape == (len(pairs),) and speed.dtype.kind == "f", (speed.shape, speed.dtype)
    good = np.isnan(speed) | (np.isfinite(speed) & (speed >= 0.0))
    assert good.all(), {p.pair_id or i: s for i, (p, s) in enumerate(zip(pairs, speed.tolist()))}
    if estimator.gives_direction:
        omega = np.asarray(estimator.estimate_angular_velocity_batch(pairs))
        assert omega.shape == (len(pairs), 3) and omega.dtype.kind == "f", (omega.shape, omega.dtype)
        assert not np.isinf(omega).any(), omega


# ----------------------------------------------------------------- tests


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("name", NAMES)
def test_every_input_gives_a_speed_or_nan(name, case, ready):
    _assert_total(ready(name), _case(case))


def _half_non_finite(flow_px: np.ndarray) -> np.ndarray:
    out = flow_px.copy()
    out[: out.shape[0] // 2] = np.nan
    out[:, : out.shape[1] // 4] = np.inf
    out[-1, -1] = -np.inf
    return out


@pytest.mark.parametrize("corrupt", [_half_non_finite, lambda f: np.full_like(f, np.nan)],
                         ids=["half-nan-and-inf", "all-nan"])
@pytest.mark.parametrize("name", NAMES)
def test_non_finite_flow_gives_a_speed_or_nan(name, corrupt, ready, monkeypatch):
    """Every dense flow an estimator asks ``hmbench.flow`` for comes back partly or wholly
    non-finite (estimators that use no flow are unaffected, and checked all the same)."""
    estimator = ready(name)
    dense_flow = flow.dense_flow
    monkeypatch.setattr(flow, "dense_flow", lambda first, second, method="dis": corrupt(dense_flow(first, second,
                                                                                                  method)))
    _assert_total(estimator, _case("mixed-batch"))


@pytest.mark.parametrize("name", ["kornia-rotation", "homography"])
def test_real_turns_batched_with_degenerate_pairs_are_answered(name, ready):
    """The totality above must not come from answering NaN: real rotations up to 12 degrees
    per Δt, interleaved with degenerate pairs in one batch, are mostly answered, and well."""
    labelled = random_pairs(12, max_deg_per_dt=12.0, seed=14)
    degenerate = [_pair(_constant(128, 128, 90)), _pair(_bright_pixel(128, 128)), _pair(_noise(128, 128)),
                  _pair(_stripes(128, 128, vertical=False))]
    batch = [p.blind() for p in labelled]
    slots = [1, 4, 7, 10]  # one degenerate pair after every two real ones
    for slot, pair in zip(slots, degenerate):
        batch.insert(slot, pair)
    real = np.ones(len(batch), bool)
    real[slots] = False
    speed = ready(name).estimate_batch(batch)[real]
    err_deg_per_dt = np.abs(speed - [p.truth for p in labelled]) * DT_S
    assert np.mean(np.isfinite(speed)) >= 0.8, speed
    assert np.nanmedian(err_deg_per_dt) < 1.0, err_deg_per_dt
