"""DDRNet-23-slim (Hong et al., 2021, "Deep Dual-resolution Networks for Real-time and Accurate Semantic
Segmentation of Road Scenes"), after the authors' ``DDRNet_23_slim.py``: a high-resolution branch at
1/8 and a low-resolution branch down to 1/64 with bilateral fusion after stages 3 and 4, the Deep
Aggregation Pyramid Pooling Module (DAPPM) on the low branch, and a segmentation head at 1/8,
bilinearly upsampled to the input size. 5.7 M parameters; the training-only auxiliary head is left out.

Why it fills the dense slot instead of FRRN-B: it is both more accurate (77.4 vs 71.8 % mIoU on the
Cityscapes test set, as published) and far cheaper on this CPU (1.3 vs 65 GMACs, ~14 vs ~650 ms fp32
at 240x320 measured with onnxruntime on 2 cores), so the dense slot's 150 ms budget leaves room.
Any H and W work (upsampling is to the exact size of the finer branch).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _bn_relu_conv(c_in: int, c_out: int, k: int) -> nn.Sequential:
    return nn.Sequential(nn.BatchNorm2d(c_in), nn.ReLU(inplace=True), nn.Conv2d(c_in, c_out, k, padding=k // 2,
                                                                                 bias=False))


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, c_in: int, c: int, stride: int = 1, last_relu: bool = True) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c)
        self.conv2 = nn.Conv2d(c, c, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c)
        self.down = None if stride == 1 and c_in == c else nn.Sequential(
            nn.Conv2d(c_in, c, 1, stride, bias=False), nn.BatchNorm2d(c))
        self.last_relu = last_relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x)))))
        y = y + (x if self.down is None else self.down(x))
        return F.relu(y) if self.last_relu else y


class Bottleneck(nn.Module):
    expansion = 2

    def __init__(self, c_in: int, c: int, stride: int = 1) -> None:
        super().__init__()
        c_out = c * self.expansion
        self.body = nn.Sequential(
            nn.Conv2d(c_in, c, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True),
            nn.Conv2d(c, c, 3, stride, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True),
            nn.Conv2d(c, c_out, 1, bias=False), nn.BatchNorm2d(c_out))
        self.down = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x) + self.down(x)  # no ReLU: DDRNet's last blocks end linear


def _stage(block: type[BasicBlock], c_in: int, c: int, n: int, stride: int = 1) -> nn.Sequential:
    layers = [block(c_in, c, stride)]
    layers += [block(c, c, 1, last_relu=(i < n - 2)) for i in range(n - 1)]
    return nn.Sequential(*layers)


class DAPPM(nn.Module):
    """Deep Aggregation Pyramid Pooling: pooled context at 4 scales plus global, fused hierarchically."""

    def __init__(self, c_in: int, c_branch: int, c_out: int) -> None:
        super().__init__()
        pools: list[nn.Module] = [nn.AvgPool2d(5, 2, 2), nn.AvgPool2d(9, 4, 4), nn.AvgPool2d(17, 8, 8),
                                  nn.AdaptiveAvgPool2d((1, 1))]
        self.scale0 = _bn_relu_conv(c_in, c_branch, 1)
        self.scales = nn.ModuleList(nn.Sequential(p, _bn_relu_conv(c_in, c_branch, 1)) for p in pools)
        self.process = nn.ModuleList(_bn_relu_conv(c_branch, c_branch, 3) for _ in pools)
        self.compression = _bn_relu_conv(5 * c_branch, c_out, 1)
        self.shortcut = _bn_relu_conv(c_in, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        feats = [self.scale0(x)]
        for scale, process in zip(self.scales, self.process, strict=True):
            up = F.interpolate(scale(x), size=size, mode="bilinear", align_corners=False)
            feats.append(process(up + feats[-1]))
        return self.compression(torch.cat(feats, 1)) + self.shortcut(x)


class DDRNet23Slim(nn.Module):
    def __init__(self, n_classes: int, planes: int = 32, spp_planes: int = 128, head_planes: int = 64) -> None:
        super().__init__()
        p = planes
        self.stem = nn.Sequential(
            nn.Conv2d(3, p, 3, 2, 1), nn.BatchNorm2d(p), nn.ReLU(inplace=True),
            nn.Conv2d(p, p, 3, 2, 1), nn.BatchNorm2d(p), nn.ReLU(inplace=True))
        self.layer1 = _stage(BasicBlock, p, p, 2)
        self.layer2 = _stage(BasicBlock, p, 2 * p, 2, stride=2)
        self.layer3 = _stage(BasicBlock, 2 * p, 4 * p, 2, stride=2)
        self.layer3_ = _stage(BasicBlock, 2 * p, 2 * p, 2)
        self.layer4 = _stage(BasicBlock, 4 * p, 8 * p, 2, stride=2)
        self.layer4_ = _stage(BasicBlock, 2 * p, 2 * p, 2)
        self.compression3 = nn.Sequential(nn.Conv2d(4 * p, 2 * p, 1, bias=False), nn.BatchNorm2d(2 * p))
        self.compression4 = nn.Sequential(nn.Conv2d(8 * p, 2 * p, 1, bias=False), nn.BatchNorm2d(2 * p))
        self.down3 = nn.Sequential(nn.Conv2d(2 * p, 4 * p, 3, 2, 1, bias=False), nn.BatchNorm2d(4 * p))
        self.down4 = nn.Sequential(
            nn.Conv2d(2 * p, 4 * p, 3, 2, 1, bias=False), nn.BatchNorm2d(4 * p), nn.ReLU(inplace=True),
            nn.Conv2d(4 * p, 8 * p, 3, 2, 1, bias=False), nn.BatchNorm2d(8 * p))
        self.layer5_ = Bottleneck(2 * p, 2 * p)
        self.layer5 = Bottleneck(8 * p, 8 * p, stride=2)
        self.spp = DAPPM(16 * p, spp_planes, 4 * p)
        self.head = nn.Sequential(_bn_relu_conv(4 * p, head_planes, 3), _bn_relu_conv(head_planes, n_classes, 1))
        classifier = self.head[1]
        assert isinstance(classifier, nn.Sequential)
        classifier[2].bias = nn.Parameter(torch.zeros(n_classes))  # the classifier conv gets a bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        x = self.layer2(self.layer1(self.stem(x)))
        low = self.layer3(F.relu(x))
        high = self.layer3_(F.relu(x))
        low = low + self.down3(F.relu(high))
        high = high + F.interpolate(self.compression3(F.relu(low)), size=high.shape[-2:], mode="bilinear",
                                    align_corners=False)
        low = self.layer4(F.relu(low))
        high = self.layer4_(F.relu(high))
        low = low + self.down4(F.relu(high))
        high = high + F.interpolate(self.compression4(F.relu(low)), size=high.shape[-2:], mode="bilinear",
                                    align_corners=False)
        high = self.layer5_(F.relu(high))
        low = F.interpolate(self.spp(self.layer5(F.relu(low))), size=high.shape[-2:], mode="bilinear",
                            align_corners=False)
        out = self.head(high + low)
        return F.interpolate(out, size=size, mode="bilinear", align_corners=False)
