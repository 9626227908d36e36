"""Small layers shared by the backbones."""

from __future__ import annotations

import torch
from torch import Tensor, nn


class PointwiseConv2d(nn.Conv2d):
    """A 1x1 convolution computed as a matrix product over the channels.

    Same parameters and result as ``nn.Conv2d(c_in, c_out, 1)``; on CPU oneDNN's NCHW 1x1
    kernels are several times slower than the product for few channels at a large grid
    (17 -> 16 channels at 400 x 400: ~5 ms against ~1.8 ms on two cores).
    """

    def __init__(self, in_channels: int, out_channels: int, bias: bool = True) -> None:
        super().__init__(in_channels, out_channels, 1, bias=bias)

    def forward(self, x: Tensor) -> Tensor:
        w = self.weight.view(self.out_channels, self.in_channels).to(x.dtype)
        y = torch.matmul(w, x.flatten(2))
        if self.bias is not None:
            y = y + self.bias.to(y.dtype).view(1, -1, 1)
        return y.unflatten(2, x.shape[2:])
