"""FlowNetS (Dosovitskiy et al. 2015) and the paper's FlowNet⁺ speed head (Sec. 3.2).

FlowNetS: the two RGB frames stacked as 6 channels go through the contracting part

=========  ======  ======  ==========
layer      kernel  stride  channels
=========  ======  ======  ==========
conv1      7x7     2       64
conv2      5x5     2       128
conv3      5x5     2       256
conv3_1    3x3     1       256
conv4      3x3     2       512
conv4_1    3x3     1       512
conv5      3x3     2       512
conv5_1    3x3     1       512
conv6      3x3     2       1024
conv6_1    3x3     1       1024
=========  ======  ======  ==========

(each followed by a leaky ReLU of slope 0.1), then the expanding part: at scales 6 ... 2 a
3x3 convolution predicts flow (``predict_flow6`` ... ``predict_flow2``), which is
up-sampled by a 4x4 transposed convolution (``upsampled_flow6_to_5`` ...) and concatenated
with the up-convolved features (``deconv5`` ... ``deconv2``: 512, 256, 128, 64 channels)
and the contracting part's skip features of the same scale. ``width`` multiplies all the
channel counts (1 = published). Input side ``S`` must be a multiple of 64.

Flow is predicted in pixels *of the network input* divided by ``DIV_FLOW`` (20, as in the
original); ``predict_flow2`` is at S/4. The multi-scale endpoint-error loss weighs scales
2 ... 6 by ``MULTISCALE_WEIGHTS`` (0.005, 0.01, 0.02, 0.08, 0.32), the target flow
area-down-sampled to each scale (vectors not rescaled, as in the original training code),
over valid pixels only (the synthetic truth is undefined where a point is occluded).

State-dict layout (``--flownet-weights``, ``load_flownets_state``): the keys of
``FlowNetS.state_dict()``, named as in the widely used PyTorch port of the original
release (``conv1.0.weight``, ``conv1.0.bias``, ... ``conv6_1.0.bias``, ``deconv5.0.weight``
... ``deconv2.0.weight``, ``predict_flow6.weight`` ... ``predict_flow2.weight``,
``upsampled_flow6_to_5.weight`` ... ``upsampled_flow3_to_2.weight``), the convolutions
with biases, the transposed ones without; a file holding either that dict or
``{"state_dict": ...}`` (the port's checkpoint form). Shapes must match ``width``. The
``cpu`` and ``tiny`` profiles use FlowNetS-BN, whose contracting convolutions have no bias
and are followed by batch normalisation (``conv1.1.weight``, ``conv1.1.running_mean`` ...:
the port's ``flownets_bn`` layout).

FlowNet⁺ (``FlowNetPlus``): FlowNetS, then on ``predict_flow2`` (2 channels at S/4) three
3x3 convolutions of 32, 64 and 128 filters with ReLU and a 2x2 max-pool after the first two,
a fully connected layer of 128 with ReLU and one sigmoid output (normalised speed).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from hmbench.errors import HmbenchError
from hmbench_estimators.cnn.models import HIDDEN_UNITS, scaled_channels

DIV_FLOW = 20.0
#: Loss weights of predict_flow2 ... predict_flow6.
MULTISCALE_WEIGHTS = (0.005, 0.01, 0.02, 0.08, 0.32)
#: (name, kernel, stride, published channels) of the contracting part.
CONTRACTING = (("conv1", 7, 2, 64), ("conv2", 5, 2, 128), ("conv3", 5, 2, 256), ("conv3_1", 3, 1, 256),
               ("conv4", 3, 2, 512), ("conv4_1", 3, 1, 512), ("conv5", 3, 2, 512), ("conv5_1", 3, 1, 512),
               ("conv6", 3, 2, 1024), ("conv6_1", 3, 1, 1024))
HEAD_CHANNELS = (32, 64, 128)
INPUT_MULTIPLE = 64


def _conv(cin: int, cout: int, k: int, stride: int, batch_norm: bool) -> nn.Sequential:
    if batch_norm:  # FlowNetS-BN: no conv bias, BN after the convolution (keys convN.0, convN.1)
        return nn.Sequential(nn.Conv2d(cin, cout, k, stride, (k - 1) // 2, bias=False), nn.BatchNorm2d(cout),
                             nn.LeakyReLU(0.1, inplace=True))
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, (k - 1) // 2, bias=True), nn.LeakyReLU(0.1, inplace=True))


def _deconv(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.ConvTranspose2d(cin, cout, 4, 2, 1, bias=False), nn.LeakyReLU(0.1, inplace=True))


def flownet_input_px(size_px: int) -> int:
    """The FlowNetS input side for a profile's ``input_px``: rounded up to a multiple of 64."""
    return max(INPUT_MULTIPLE, -(-int(size_px) // INPUT_MULTIPLE) * INPUT_MULTIPLE)


class FlowNetS(nn.Module):
    """``(B, 6, S, S)`` float32 frames (first, second; value/255 - 0.5) -> multi-scale flow.

    ``forward`` returns in training mode the tuple ``(flow2, flow3, flow4, flow5, flow6)``,
    flow2 ``(B, 2, S/4, S/4)`` ... flow6 ``(B, 2, S/64, S/64)``; in evaluation mode flow2
    alone. Values: input-resolution pixels / ``DIV_FLOW``.

    ``batch_norm`` gives FlowNetS-BN (batch normalisation after each contracting
    convolution, as in the common PyTorch port's ``flownets_bn``): the same network, but it
    trains in the few thousand steps a CPU affords; the published one does not.
    """

    # Set in __init__ by name (``CONTRACTING``; the flow up-samplings), so that the state dict
    # keeps the published keys; declared here for the type checker.
    conv1: nn.Sequential
    conv2: nn.Sequential
    conv3: nn.Sequential
    conv3_1: nn.Sequential
    conv4: nn.Sequential
    conv4_1: nn.Sequential
    conv5: nn.Sequential
    conv5_1: nn.Sequential
    conv6: nn.Sequential
    conv6_1: nn.Sequential
    upsampled_flow6_to_5: nn.ConvTranspose2d
    upsampled_flow5_to_4: nn.ConvTranspose2d
    upsampled_flow4_to_3: nn.ConvTranspose2d
    upsampled_flow3_to_2: nn.ConvTranspose2d

    def __init__(self, width: float = 1.0, batch_norm: bool = False) -> None:
        super().__init__()
        self.width = float(width)
        self.batch_norm = bool(batch_norm)
        c = {name: scaled_channels(ch, width) for name, _, _, ch in CONTRACTING}
        cin = 6
        for name, k, stride, _ in CONTRACTING:
            setattr(self, name, _conv(cin, c[name], k, stride, batch_norm))
            cin = c[name]
        d5, d4, d3, d2 = (scaled_channels(v, width) for v in (512, 256, 128, 64))
        self.deconv5 = _deconv(c["conv6_1"], d5)
        self.deconv4 = _deconv(c["conv5_1"] + d5 + 2, d4)
        self.deconv3 = _deconv(c["conv4_1"] + d4 + 2, d3)
        self.deconv2 = _deconv(c["conv3_1"] + d3 + 2, d2)
        self.predict_flow6 = nn.Conv2d(c["conv6_1"], 2, 3, 1, 1)
        self.predict_flow5 = nn.Conv2d(c["conv5_1"] + d5 + 2, 2, 3, 1, 1)
        self.predict_flow4 = nn.Conv2d(c["conv4_1"] + d4 + 2, 2, 3, 1, 1)
        self.predict_flow3 = nn.Conv2d(c["conv3_1"] + d3 + 2, 2, 3, 1, 1)
        self.predict_flow2 = nn.Conv2d(c["conv2"] + d2 + 2, 2, 3, 1, 1)
        for scales in ("6_to_5", "5_to_4", "4_to_3", "3_to_2"):
            setattr(self, f"upsampled_flow{scales}", nn.ConvTranspose2d(2, 2, 4, 2, 1, bias=False))
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.kaiming_normal_(m.weight, 0.1)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, ...]:
        if x.shape[1] != 6 or x.shape[-1] % INPUT_MULTIPLE or x.shape[-2] % INPUT_MULTIPLE:
            raise ValueError(f"FlowNetS expects (B, 6, S, S) with S a multiple of {INPUT_MULTIPLE}, "
                             f"got {tuple(x.shape)}")
        c2 = self.conv2(self.conv1(x))
        c3 = self.conv3_1(self.conv3(c2))
        c4 = self.conv4_1(self.conv4(c3))
        c5 = self.conv5_1(self.conv5(c4))
        c6 = self.conv6_1(self.conv6(c5))
        f6 = self.predict_flow6(c6)
        cat5 = torch.cat((c5, self.deconv5(c6), self.upsampled_flow6_to_5(f6)), 1)
        f5 = self.predict_flow5(cat5)
        cat4 = torch.cat((c4, self.deconv4(cat5), self.upsampled_flow5_to_4(f5)), 1)
        f4 = self.predict_flow4(cat4)
        cat3 = torch.cat((c3, self.deconv3(cat4), self.upsampled_flow4_to_3(f4)), 1)
        f3 = self.predict_flow3(cat3)
        cat2 = torch.cat((c2, self.deconv2(cat3), self.upsampled_flow3_to_2(f3)), 1)
        f2 = self.predict_flow2(cat2)
        if self.training:
            return f2, f3, f4, f5, f6
        return f2


def multiscale_epe(predictions: Sequence[torch.Tensor], target_px: torch.Tensor, valid: torch.Tensor | None = None,
                   weights: Sequence[float] = MULTISCALE_WEIGHTS) -> torch.Tensor:
    """FlowNet's training loss: weighted sum over scales of the mean endpoint error.

    Args:
        predictions: flow2 ... flow6, each (B, 2, h, w), pixels / ``DIV_FLOW``.
        target_px: (B, 2, S, S) true flow in input-resolution pixels.
        valid: (B, S, S) bool, pixels with a defined target (None: all); the target is
            averaged over valid pixels only at each scale, and cells without any are left out.
    """
    mask = torch.ones_like(target_px[:, :1]) if valid is None else valid[:, None].to(target_px.dtype)
    target = torch.where(mask > 0, target_px, torch.zeros_like(target_px)) / DIV_FLOW
    loss = target.new_zeros(())
    for w, pred in zip(weights, predictions):
        rows, cols = pred.shape[-2:]
        m = F.adaptive_avg_pool2d(mask, (rows, cols))
        t = F.adaptive_avg_pool2d(target, (rows, cols)) / m.clamp_min(1e-6)
        epe = torch.linalg.vector_norm(pred - t, dim=1, keepdim=True)
        loss = loss + w * (epe * (m > 0)).sum() / (m > 0).sum().clamp_min(1)
    return loss


def upsampled_flow_px(flow2: torch.Tensor, size_px: int) -> torch.Tensor:
    """(B, 2, S/4, S/4) flow2 -> (B, 2, S, S) flow in input-resolution pixels (bilinear)."""
    return F.interpolate(flow2, size=(size_px, size_px), mode="bilinear", align_corners=False) * DIV_FLOW


def endpoint_error_px(flow2: torch.Tensor, target_px: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """(B,) mean endpoint error in input pixels of flow2 (up-sampled) against (B, 2, S, S) truth,
    over the (B, S, S) ``valid`` pixels (None: all)."""
    pred = upsampled_flow_px(flow2, target_px.shape[-1])
    err = torch.linalg.vector_norm(pred - target_px, dim=1)
    if valid is None:
        return err.flatten(1).mean(1)
    v = valid.to(err.dtype)
    return (err * v).flatten(1).sum(1) / v.flatten(1).sum(1).clamp_min(1)


class SpeedHead(nn.Module):
    """The layers FlowNet⁺ adds: ``(B, 2, s, s)`` flow2 -> ``(B,)`` normalised speed in [0, 1].

    ``s`` must be a multiple of 4 (the two max-pools).
    """

    def __init__(self, flow_px: int) -> None:
        super().__init__()
        a, b, c = HEAD_CHANNELS
        self.features = nn.Sequential(nn.Conv2d(2, a, 3, padding=1), nn.ReLU(inplace=True), nn.MaxPool2d(2),
                                      nn.Conv2d(a, b, 3, padding=1), nn.ReLU(inplace=True), nn.MaxPool2d(2),
                                      nn.Conv2d(b, c, 3, padding=1), nn.ReLU(inplace=True))
        cells = (flow_px // 4) ** 2
        self.regressor = nn.Sequential(nn.Flatten(), nn.Linear(c * cells, HIDDEN_UNITS), nn.ReLU(inplace=True),
                                       nn.Linear(HIDDEN_UNITS, 1), nn.Sigmoid())

    def forward(self, flow2: torch.Tensor) -> torch.Tensor:
        return self.regressor(self.features(flow2)).squeeze(1)


class FlowNetPlus(nn.Module):
    """FlowNet⁺: ``(B, 6, S, S)`` frames -> ``(B,)`` normalised speed in [0, 1].

    Inputs of another side are resized (bilinear) to ``net_px`` first (a multiple of 64).

    Attributes:
        flownet: the FlowNetS part (parameter names ``flownet.*``).
        head: the added layers (``head.*``).
    """

    def __init__(self, width: float = 1.0, net_px: int = 128, batch_norm: bool = False) -> None:
        super().__init__()
        if net_px % INPUT_MULTIPLE or net_px <= 0:
            raise ValueError(f"net_px must be a positive multiple of {INPUT_MULTIPLE}, got {net_px}")
        self.net_px = int(net_px)
        self.flownet = FlowNetS(width, batch_norm)
        self.head = SpeedHead(net_px // 4)

    def flow2(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 2, S/4, S/4) flow2 (pixels / DIV_FLOW) of the FlowNetS part, in any mode."""
        if x.shape[-1] != self.net_px or x.shape[-2] != self.net_px:
            x = F.interpolate(x, size=(self.net_px, self.net_px), mode="bilinear", align_corners=False)
        out = self.flownet(x)
        return out[0] if isinstance(out, tuple) else out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.flow2(x))


def load_flownets_state(path: Path, width: float, batch_norm: bool = False) -> dict[str, torch.Tensor]:
    """FlowNetS weights from a file in the documented layout (module docstring), checked.

    Accepts a plain state dict, ``{"state_dict": ...}`` or an hmbench checkpoint
    (``checkpoint.save_checkpoint`` of a pretraining). Read with ``weights_only=True``.

    Raises:
        HmbenchError: missing file, unreadable file, or keys/shapes that do not fit.
    """
    path = Path(path)
    if not path.is_file():
        raise HmbenchError(f"no FlowNetS weights file at {path}", hint="give the path of a state-dict file")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise HmbenchError(f"cannot read FlowNetS weights {path}: {type(exc).__name__}: {str(exc)[:200]}",
                           hint="save a plain state dict of tensors with torch.save") from None
    state = blob.get("state_dict", blob) if isinstance(blob, dict) else None
    if not isinstance(state, dict):
        raise HmbenchError(f"{path} holds no state dict", hint="torch.save(model.state_dict(), path)")
    state = {k.removeprefix("module."): v for k, v in state.items()}
    net = FlowNetS(width, batch_norm)
    try:
        net.load_state_dict(state)
    except RuntimeError as exc:
        kind = "FlowNetS-BN" if batch_norm else "FlowNetS"
        raise HmbenchError(f"FlowNetS weights {path} do not fit a {kind} of width {width:g}: "
                           f"{str(exc).splitlines()[0][:200]}",
                           hint="see hmbench_estimators.cnn.flownet for the key layout; width and batch "
                                "normalisation follow the profile (paper: width 1, no batch norm)") from None
    return net.state_dict()
