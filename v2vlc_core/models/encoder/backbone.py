"""2-D BEV backbone (PointPillars / SECOND style) and the shrink header.

BaseBEVBackbone: block i = conv3x3 with stride ``layer_strides[i]`` then ``layer_nums[i]``
conv3x3 stride 1 (each conv + BN + ReLU); each block's output is upsampled by a transposed conv
(kernel = stride = ``upsample_strides[i]``) to ``num_upsample_filters[i]`` channels at the first
block's stride, and the upsampled maps are concatenated. The shrink header (conv3x3 with stride
``shrink_stride`` -> ``shrink_channels``, BN, ReLU) gives the tensor the paper's CAVs share.
Paper scale: 64 x 200 x 704 -> 384 x 100 x 352 -> shared 256 x 50 x 176.
"""

from __future__ import annotations

import torch
from torch import nn


def _conv_bn_relu(cin: int, cout: int, stride: int = 1) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
            nn.BatchNorm2d(cout, eps=1e-3, momentum=0.01), nn.ReLU(inplace=True)]


class BaseBEVBackbone(nn.Module):
    """Multi-scale conv blocks + upsampling + concat: (A, Cin, H, W) -> (A, sum(up filters), H/s0, W/s0)."""

    def __init__(self, in_channels: int, layer_nums, layer_strides, num_filters,
                 upsample_strides, num_upsample_filters):
        super().__init__()
        self.blocks = nn.ModuleList()
        self.deblocks = nn.ModuleList()
        cin = in_channels
        for n, s, f, us, uf in zip(layer_nums, layer_strides, num_filters, upsample_strides,
                                   num_upsample_filters):
            layers = _conv_bn_relu(cin, f, s)
            for _ in range(n):
                layers += _conv_bn_relu(f, f)
            self.blocks.append(nn.Sequential(*layers))
            self.deblocks.append(nn.Sequential(
                nn.ConvTranspose2d(f, uf, us, stride=us, bias=False),
                nn.BatchNorm2d(uf, eps=1e-3, momentum=0.01), nn.ReLU(inplace=True)))
            cin = f
        self.out_channels = int(sum(num_upsample_filters))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        ups = []
        for block, deblock in zip(self.blocks, self.deblocks):
            x = block(x)
            ups.append(deblock(x))
        return torch.cat(ups, dim=1) if len(ups) > 1 else ups[0]


class ShrinkHeader(nn.Module):
    """conv3x3 stride s + BN + ReLU: the shared tensor (non-negative after the ReLU)."""

    def __init__(self, in_channels: int, out_channels: int, stride: int):
        super().__init__()
        self.net = nn.Sequential(*_conv_bn_relu(in_channels, out_channels, stride))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)
