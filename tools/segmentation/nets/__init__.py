"""PyTorch definitions of the segmentation networks (training only: needs the ``train`` extra).

Nothing at service run time imports this package; the service runs the exported ONNX files.
Every network maps ``(N, 3, H, W)`` normalised RGB to ``(N, 13, H, W)`` logits at the input size.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

from torch import nn

from tools.segmentation.nets.ddrnet import DDRNet23Slim
from tools.segmentation.nets.denseaspp import DenseASPPMobileNetV2
from tools.segmentation.nets.erfnet import ERFNet

#: Architecture name (``tta train-segmenter --arch``) -> constructor taking the class count.
ARCHS: Final[dict[str, Callable[[int], nn.Module]]] = {
    "erfnet": ERFNet,
    "denseaspp_mbv2": DenseASPPMobileNetV2,
    "ddrnet23_slim": DDRNet23Slim,
}


def build(arch: str, n_classes: int) -> nn.Module:
    """A freshly initialised network; raises ``KeyError`` naming the known architectures."""
    if arch not in ARCHS:
        raise KeyError(f"unknown architecture {arch!r}; known: {', '.join(sorted(ARCHS))}")
    return ARCHS[arch](n_classes)
