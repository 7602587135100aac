"""The verifier CNN of Fig. 3: a backbone, a feature pyramid, and heads.

Backbone features at strides 8, 16 and 32; lateral 1x1 convs; top-down bilinear
upsampling and addition; a 3x3 smoothing conv; a head of 4 convs on the finest
level (stride 8), pooled, then three outputs: the class (layer 0..L-1, or L =
not the pad), the rotation (which quad corner is the tag's corner 0), and the
8 corner offsets. About 300 k parameters (1.2 MB): well under 1 ms per candidate on one
CPU core through ONNX Runtime (``nestedtag bench`` measures it).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["VerifierNet"]


def _conv(cin, cout, stride=1):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class VerifierNet(nn.Module):
    def __init__(self, n_layers: int = 3, width: int = 16, fpn: int = 32) -> None:
        super().__init__()
        self.n_layers = n_layers
        w = width
        self.stem = nn.Sequential(_conv(1, w), _conv(w, w, 2), _conv(w, 2 * w, 2))  # stride 4
        self.c3 = nn.Sequential(_conv(2 * w, 3 * w, 2), _conv(3 * w, 3 * w))  # stride 8
        self.c4 = nn.Sequential(_conv(3 * w, 4 * w, 2), _conv(4 * w, 4 * w))  # stride 16
        self.c5 = nn.Sequential(_conv(4 * w, 6 * w, 2), _conv(6 * w, 6 * w))  # stride 32
        self.lat3, self.lat4, self.lat5 = (nn.Conv2d(c, fpn, 1) for c in (3 * w, 4 * w, 6 * w))
        self.smooth = nn.Conv2d(fpn, fpn, 3, 1, 1)
        self.head = nn.Sequential(*[nn.Sequential(nn.Conv2d(fpn, fpn, 3, 1, 1), nn.ReLU(inplace=True))
                                    for _ in range(4)])  # "Heads", x4
        self.cls = nn.Linear(fpn, n_layers + 1)
        self.rot = nn.Linear(fpn, 4)
        self.off = nn.Linear(fpn, 8)

    def forward(self, x: torch.Tensor):
        """x: (B, 1, 48, 48) normalised patches -> (class logits, rotation logits, offsets (B, 8))."""
        c3 = self.c3(self.stem(x))
        c4 = self.c4(c3)
        c5 = self.c5(c4)
        p5 = self.lat5(c5)
        p4 = self.lat4(c4) + F.interpolate(p5, size=c4.shape[-2:], mode="bilinear", align_corners=False)
        p3 = self.lat3(c3) + F.interpolate(p4, size=c3.shape[-2:], mode="bilinear", align_corners=False)
        h = self.head(self.smooth(p3))
        h = h.mean(dim=(2, 3))
        return self.cls(h), self.rot(h), self.off(h)
