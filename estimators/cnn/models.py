"""The paper's base CNN (Sec. 3.1): VGG configuration A's convolutions, then a small regressor.

Base network: the eight 3x3 convolutions and five 2x2 max-pools of VGG configuration A
(Simonyan and Zisserman 2015), each convolution followed by batch normalisation and ReLU;
then a fully connected layer of 128 units with ReLU and one output with a sigmoid: the
head speed divided by the checkpoint's normalisation constant, in [0, 1].

Early fusion feeds all input channels to one stream (2, 5, 8 or 6 channels); late fusion
(Fig. 3b) gives each group of channels its own stream and concatenates the streams' last
convolutional outputs before the fully connected layer.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import TypeVar

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

#: VGG configuration A: output channels of each 3x3 convolution, "M" a 2x2 max-pool.
VGG_A: tuple[int | str, ...] = (64, "M", 128, "M", 256, 256, "M", 512, 512, "M", 512, 512, "M")
HIDDEN_UNITS = 128
_POOLS = sum(1 for v in VGG_A if v == "M")
M = TypeVar("M", bound=nn.Module)


def scaled_channels(channels: int, width: float) -> int:
    """``channels * width``, rounded, at least 1."""
    return max(1, int(round(channels * width)))


class VggFeatures(nn.Sequential):
    """VGG-A's convolutional layers with batch normalisation, ``width`` times as wide.

    Input ``(B, in_channels, S, S)`` float32; output ``(B, out_channels, S/32, S/32)``.
    """

    def __init__(self, in_channels: int, width: float = 1.0) -> None:
        layers: list[nn.Module] = []
        channels = in_channels
        for v in VGG_A:
            if v == "M":
                layers.append(nn.MaxPool2d(2))
            else:
                out = scaled_channels(int(v), width)
                layers += [nn.Conv2d(channels, out, 3, padding=1, bias=False), nn.BatchNorm2d(out),
                           nn.ReLU(inplace=True)]
                channels = out
        super().__init__(*layers)
        self.out_channels = channels


class VggSpeedNet(nn.Module):
    """Base CNN with one stream per channel group: ``(B, sum(streams), S, S) -> (B,)`` in [0, 1].

    Args:
        streams: input channels of each stream, in channel order: ``(2,)`` is early fusion
            of flow alone, ``(2, 3)`` late fusion of flow and one image.
        width: channel multiplier (1: the paper's network).
        input_px: side ``S`` of the square input, a multiple of 32 (the five pools).
    """

    def __init__(self, streams: Sequence[int], width: float = 1.0, input_px: int = 128) -> None:
        super().__init__()
        if input_px % (2 ** _POOLS) or input_px <= 0:
            raise ValueError(f"input_px must be a positive multiple of {2 ** _POOLS}, got {input_px}")
        if not streams or any(c < 1 for c in streams):
            raise ValueError(f"streams must be positive channel counts, got {streams}")
        self.streams = tuple(int(c) for c in streams)
        self.input_px = int(input_px)
        features = [VggFeatures(c, width) for c in self.streams]
        self.features = nn.ModuleList(features)
        cells = (input_px // 2 ** _POOLS) ** 2
        n_features = sum(f.out_channels for f in features) * cells
        self.regressor = nn.Sequential(nn.Flatten(), nn.Linear(n_features, HIDDEN_UNITS), nn.ReLU(inplace=True),
                                       nn.Linear(HIDDEN_UNITS, 1), nn.Sigmoid())
        # 1.5x (training) to 2x (inference) faster on CPU. torch's overloads of Module.to omit the
        # memory_format keyword that its parser (torch._C._nn._parse_to) takes.
        self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]

    @property
    def in_channels(self) -> int:
        return sum(self.streams)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: (B, C, S, S) float32 normalised inputs -> (B,) float32 normalised speed in [0, 1]."""
        if x.shape[1] != self.in_channels:
            raise ValueError(f"expected {self.in_channels} input channels, got {x.shape[1]}")
        parts = torch.split(x, list(self.streams), dim=1)
        feats = [f(p.contiguous(memory_format=torch.channels_last)) for f, p in zip(self.features, parts)]
        return self.regressor(torch.cat(feats, dim=1) if len(feats) > 1 else feats[0]).squeeze(1)


def fused_for_inference(model: M) -> M:
    """An evaluation-mode copy of ``model`` with each batch norm folded into its convolution.

    Folds every ``Conv2d`` directly followed by a ``BatchNorm2d`` inside an ``nn.Sequential``
    (VGG's streams, FlowNetS-BN's contracting layers) and stores the weights channels-last.
    Same outputs (to float rounding) as ``model.eval()``, about 1.4x faster on CPU for VGG and
    1.5x for FlowNet⁺; never train it.
    """
    fused = copy.deepcopy(model).eval()
    for seq in [m for m in fused.modules() if isinstance(m, nn.Sequential)]:
        layers = list(seq)
        for i, (conv, bn) in enumerate(zip(layers, layers[1:])):
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                seq[i] = fuse_conv_bn_eval(conv, bn)
                seq[i + 1] = nn.Identity()
    return fused.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # as in VggSpeedNet
