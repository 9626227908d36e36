"""Liu et al.'s partial convolution written out from the formula, for the tests to compare to."""

import torch
import torch.nn.functional as F


def reference(x, mask_full, weight, bias, stride, pad):
    """Liu et al.'s formula with a full (B, C_in, H, W) mask, window by window (unfold)."""
    k = weight.shape[-1]
    cols = F.unfold(x * mask_full, k, padding=pad, stride=stride)  # (B, C*k*k, L)
    mcols = F.unfold(mask_full, k, padding=pad, stride=stride)
    conv = torch.einsum("ok,bkl->bol", weight.reshape(weight.shape[0], -1), cols)
    sum_m = mcols.sum(1, keepdim=True)
    sum_1 = mcols.shape[1]
    out = torch.where(sum_m > 0, conv * sum_1 / sum_m.clamp(min=1e-9) + bias.view(1, -1, 1), 0.0)
    h = (x.shape[2] + 2 * pad - k) // stride + 1
    w = (x.shape[3] + 2 * pad - k) // stride + 1
    return out.view(x.shape[0], -1, h, w), (sum_m > 0).float().view(x.shape[0], 1, h, w)
