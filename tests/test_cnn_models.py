"""The five VGG variants: input channels, streams, output range; input layouts and normalisation."""

import numpy as np
import pytest
import torch

from hmbench_estimators.cnn import estimators, inputs, models
from hmbench_estimators.cnn.profiles import PROFILES
from tests.helpers_images import shifted_pair

pytestmark = pytest.mark.usefixtures("one_torch_thread")

VARIANTS = [  # class, input channels, streams
    (estimators.VggFlow, 2, (2,)),
    (estimators.VggFlowVisual, 5, (5,)),
    (estimators.VggFlowVisualLate, 5, (2, 3)),
    (estimators.VggFlowDoubleVisual, 8, (8,)),
    (estimators.VggDoubleVisual, 6, (6,)),
]


@pytest.mark.parametrize("cls, channels, streams", VARIANTS, ids=[v[0].name for v in VARIANTS])
def test_variant_builds_with_its_channels_and_outputs_in_0_1(cls, channels, streams):
    torch.manual_seed(0)
    model = cls(profile="tiny").build_model()
    assert model.in_channels == channels == cls.layout.channels
    assert model.streams == streams
    assert [f[0].in_channels for f in model.features] == list(streams)  # the first conv of each stream
    x = torch.randn(4, channels, 32, 32) * 10.0
    model.eval()
    with torch.no_grad():
        y = model(x)
    assert y.shape == (4,)
    assert torch.all((y >= 0) & (y <= 1))
    with pytest.raises(ValueError, match="input channels"):
        model(torch.zeros(1, channels + 1, 32, 32))


def test_paper_width_is_vgg_a():
    model = models.VggSpeedNet((2,), width=PROFILES["paper"].width, input_px=128)
    convs = [m for m in model.features[0] if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [64, 128, 256, 256, 512, 512, 512, 512]
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in model.features[0]) == 8
    assert sum(isinstance(m, torch.nn.MaxPool2d) for m in model.features[0]) == 5
    fc = [m for m in model.regressor if isinstance(m, torch.nn.Linear)]
    assert (fc[0].in_features, fc[0].out_features, fc[1].out_features) == (512 * 4 * 4, 128, 1)
    assert isinstance(model.regressor[-1], torch.nn.Sigmoid)


def test_late_fusion_concatenates_both_streams():
    model = models.VggSpeedNet((2, 3), width=1 / 16, input_px=64)
    per_stream = model.features[0].out_channels * 2 * 2
    assert model.regressor[1].in_features == 2 * per_stream


def test_input_size_must_survive_five_pools():
    with pytest.raises(ValueError, match="multiple of 32"):
        models.VggSpeedNet((2,), input_px=48)


def test_raw_parts_and_normalisation():
    pair = shifted_pair((3, -2), size_px=64)
    raw = inputs.raw_parts([pair], inputs.FLOW_DOUBLE_VISUAL, 32)
    assert raw["flow"].shape == (1, 2, 32, 32) and raw["flow"].dtype == np.float16
    assert raw["first"].shape == raw["second"].shape == (1, 3, 32, 32) and raw["first"].dtype == np.uint8
    # Flow is resized with the frames: a 3 px shift at 64 px is 1.5 px at the 32 px input.
    assert np.median(raw["flow"][0, 0]) == pytest.approx(1.5, abs=0.2)
    assert np.median(raw["flow"][0, 1]) == pytest.approx(-1.0, abs=0.2)
    x = inputs.to_tensor(raw, inputs.FLOW_DOUBLE_VISUAL)
    assert x.shape == (1, 8, 32, 32) and x.dtype == torch.float32
    assert torch.allclose(x[:, :2], torch.from_numpy(raw["flow"]).float() / inputs.FLOW_SCALE_PX)
    assert x[:, 2:].min() >= -inputs.IMAGE_MEAN and x[:, 2:].max() <= 1 - inputs.IMAGE_MEAN
    assert set(inputs.raw_parts([pair], inputs.DOUBLE_VISUAL, 32)) == {"first", "second"}


def test_raw_parts_of_a_batch_of_mixed_frame_sizes_are_each_pairs_own():
    """Frames of different sizes in one batch: each pair's flow is computed at its own size
    (a batch of flows once had to share one, and such a batch raised)."""
    pairs = [shifted_pair((3, -2), size_px=64), shifted_pair((1, 4), seed=1, size_px=48),
             shifted_pair((-2, 0), seed=2, size_px=64)]
    mixed = inputs.raw_parts(pairs, inputs.FLOW_DOUBLE_VISUAL, 32)
    for i, pair in enumerate(pairs):
        alone = inputs.raw_parts([pair], inputs.FLOW_DOUBLE_VISUAL, 32)
        for part, value in alone.items():
            np.testing.assert_array_equal(mixed[part][i], value[0], err_msg=part)


def test_folding_batch_norm_keeps_the_outputs():
    torch.manual_seed(1)
    model = models.VggSpeedNet((2, 3), width=1 / 16, input_px=32)
    model.train()
    with torch.no_grad():
        for _ in range(3):  # give the batch norms non-trivial running statistics
            model(torch.randn(8, 5, 32, 32) * 3 + 1)
    model.eval()
    x = torch.randn(4, 5, 32, 32)
    with torch.no_grad():
        assert torch.allclose(models.fused_for_inference(model)(x), model(x), atol=1e-5)
    assert model.features[0][1].__class__ is torch.nn.BatchNorm2d  # the original is left alone


def test_folding_batch_norm_keeps_flownet_plus_outputs():
    from hmbench_estimators.cnn.flownet import FlowNetPlus

    torch.manual_seed(2)
    model = FlowNetPlus(width=1 / 16, net_px=64, batch_norm=True)
    model.train()
    with torch.no_grad():
        for _ in range(3):
            model(torch.randn(4, 6, 64, 64) * 0.5)
    model.eval()
    x = torch.randn(3, 6, 64, 64) * 0.5
    fused = models.fused_for_inference(model)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    with torch.no_grad():
        assert torch.allclose(fused(x), model(x), atol=1e-5)
        assert torch.allclose(fused.flow2(x), model.flow2(x), atol=1e-4)
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())  # the original is left alone
