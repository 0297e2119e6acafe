"""ERFNet (Romera et al., 2017, "ERFNet: Efficient Residual Factorized ConvNet for Real-time Semantic
Segmentation"), after the authors' reference ``erfnet.py``: factorised 3x1/1x3 residual blocks with
dilations 2-16, stride 8, two transposed-conv upsampling stages. 2.07 M parameters at 13 classes.

Dropout is lower than the paper's 0.3 (0.03 / 0.1): our training runs are a few epochs long.
H and W must be multiples of 8 (the downsamplers concatenate a strided conv with a max-pool).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class Downsampler(nn.Module):
    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out - c_in, 3, stride=2, padding=1, bias=True)
        self.pool = nn.MaxPool2d(2, stride=2)
        self.bn = nn.BatchNorm2d(c_out, eps=1e-3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(torch.cat([self.conv(x), self.pool(x)], 1)))


class NonBottleneck1D(nn.Module):
    def __init__(self, c: int, dropout: float, dilation: int) -> None:
        super().__init__()
        d = dilation
        self.conv3x1_1 = nn.Conv2d(c, c, (3, 1), padding=(1, 0))
        self.conv1x3_1 = nn.Conv2d(c, c, (1, 3), padding=(0, 1))
        self.bn1 = nn.BatchNorm2d(c, eps=1e-3)
        self.conv3x1_2 = nn.Conv2d(c, c, (3, 1), padding=(d, 0), dilation=(d, 1))
        self.conv1x3_2 = nn.Conv2d(c, c, (1, 3), padding=(0, d), dilation=(1, d))
        self.bn2 = nn.BatchNorm2d(c, eps=1e-3)
        self.drop = nn.Dropout2d(dropout) if dropout > 0 else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1x3_1(F.relu(self.conv3x1_1(x)))))
        y = self.drop(self.bn2(self.conv1x3_2(F.relu(self.conv3x1_2(y)))))
        return F.relu(y + x)


class Upsampler(nn.Module):
    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv = nn.ConvTranspose2d(c_in, c_out, 3, stride=2, padding=1, output_padding=1)
        self.bn = nn.BatchNorm2d(c_out, eps=1e-3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv(x)))


class ERFNet(nn.Module):
    def __init__(self, n_classes: int) -> None:
        super().__init__()
        enc: list[nn.Module] = [Downsampler(3, 16), Downsampler(16, 64)]
        enc += [NonBottleneck1D(64, 0.03, 1) for _ in range(5)]
        enc.append(Downsampler(64, 128))
        for _ in range(2):
            enc += [NonBottleneck1D(128, 0.1, d) for d in (2, 4, 8, 16)]
        self.encoder = nn.Sequential(*enc)
        self.decoder = nn.Sequential(
            Upsampler(128, 64), NonBottleneck1D(64, 0.0, 1), NonBottleneck1D(64, 0.0, 1),
            Upsampler(64, 16), NonBottleneck1D(16, 0.0, 1), NonBottleneck1D(16, 0.0, 1),
            nn.ConvTranspose2d(16, n_classes, 2, stride=2),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(x))
