"""DenseASPP (Yang et al., CVPR 2018) on a light MobileNetV2-style backbone, after the "small backbone"
variant in the authors' repository: MobileNetV2 features at a reduced output stride (the later
stages run dilated instead of striding), then the densely connected atrous pyramid and a 1x1
classifier, bilinearly upsampled to the input size.

Departures from the authors' variant, all for the sparse slot's budget on 2 CPU cores (15 ms at
240x320): width multiplier 0.5 (theirs 1.0; the full width measures ~33 ms fp32), head widths 64/32
(theirs 128/64), and output stride 16 by default (theirs 8) with the pyramid's dilations halved
(2, 3, 6, 9, 12 instead of 3, 6, 12, 18, 24), so that they cover the same image distances. Untrained
and int8 at 240x320 the stride-16 network runs in ~7 ms, the stride-8 one in ~12 ms
(``output_stride=8`` builds it).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# (expansion t, channels c, repeats n, stride s) of MobileNetV2, before the width multiplier.
MBV2_STAGES = ((1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1), (6, 160, 3, 2),
               (6, 320, 1, 1))
DILATIONS_OS8 = (3, 6, 12, 18, 24)


def _ch(c: float) -> int:
    return max(8, int(c + 4) // 8 * 8)


def conv_bn_relu(c_in: int, c_out: int, k: int, stride: int = 1, dilation: int = 1, groups: int = 1) -> nn.Sequential:
    pad = dilation * (k - 1) // 2
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, stride, pad, dilation, groups, bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU6(inplace=True))


class InvertedResidual(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int, t: int, dilation: int) -> None:
        super().__init__()
        hidden = c_in * t
        layers: list[nn.Module] = [] if t == 1 else [conv_bn_relu(c_in, hidden, 1)]
        layers += [conv_bn_relu(hidden, hidden, 3, stride, dilation, groups=hidden),
                   nn.Conv2d(hidden, c_out, 1, bias=False), nn.BatchNorm2d(c_out)]
        self.block = nn.Sequential(*layers)
        self.residual = stride == 1 and c_in == c_out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.block(x)
        return x + y if self.residual else y


class MobileNetV2Dilated(nn.Module):
    """MobileNetV2 features at ``output_stride`` (8 or 16): stages beyond it dilate instead of striding."""

    def __init__(self, width: float = 0.5, output_stride: int = 16) -> None:
        super().__init__()
        if output_stride not in (8, 16):
            raise ValueError(f"output_stride must be 8 or 16, got {output_stride}")
        c = _ch(32 * width)
        layers: list[nn.Module] = [conv_bn_relu(3, c, 3, stride=2)]
        stride, dilation = 2, 1
        for t, ch, n, s in MBV2_STAGES:
            c_out = _ch(ch * width)
            for i in range(n):
                step = s if i == 0 else 1
                if step == 2 and stride >= output_stride:  # beyond the output stride: dilate instead
                    dilation, step = dilation * 2, 1
                elif step == 2:
                    stride *= 2
                layers.append(InvertedResidual(c, c_out, step, t, dilation))
                c = c_out
        self.features = nn.Sequential(*layers)
        self.out_channels = c

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)


def dilations(output_stride: int) -> tuple[int, ...]:
    """The pyramid's dilations at ``output_stride``: the authors' stride-8 set, scaled to the same image distances."""
    return tuple(max(1, int(d * 8 / output_stride + 0.5)) for d in DILATIONS_OS8)


class _AtrousLayer(nn.Sequential):
    def __init__(self, c_in: int, c_mid: int, c_out: int, dilation: int, dropout: float) -> None:
        super().__init__(nn.BatchNorm2d(c_in), nn.ReLU(inplace=True), nn.Conv2d(c_in, c_mid, 1),
                         nn.BatchNorm2d(c_mid), nn.ReLU(inplace=True),
                         nn.Conv2d(c_mid, c_out, 3, padding=dilation, dilation=dilation),
                         nn.Dropout2d(dropout))


class DenseASPPMobileNetV2(nn.Module):
    def __init__(self, n_classes: int, width: float = 0.5, d_feature0: int = 64, d_feature1: int = 32,
                 output_stride: int = 16) -> None:
        super().__init__()
        self.backbone = MobileNetV2Dilated(width, output_stride)
        c = self.backbone.out_channels
        self.aspp = nn.ModuleList()
        for d in dilations(output_stride):
            self.aspp.append(_AtrousLayer(c, d_feature0, d_feature1, d, 0.1))
            c += d_feature1
        self.classifier = nn.Sequential(nn.Dropout2d(0.1), nn.Conv2d(c, n_classes, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        f = self.backbone(x)
        for layer in self.aspp:
            f = torch.cat([f, layer(f)], 1)
        return F.interpolate(self.classifier(f), size=size, mode="bilinear", align_corners=False)
