"""The fast convolution kernels equal F.conv2d; the deployment allocator setting applies."""

import pytest
import torch
import torch.nn.functional as F

from riskcvar.deploy.runtime import keep_freed_memory
from riskcvar.models.layers import (
    _shifted_sum_flat,
    _shifted_sum_inplace,
    channel_matmul,
    conv2d,
    pointwise,
)


@pytest.mark.parametrize(("c_in", "c_out", "k"), [(5, 2, 1), (5, 2, 3), (3, 1, 5), (4, 9, 3)])
def test_conv2d_equals_f_conv2d(c_in, c_out, k):
    g = torch.Generator().manual_seed(c_in * k + c_out)
    x = torch.randn(2, c_in, 9, 12, generator=g)
    w = torch.randn(c_out, c_in, k, k, generator=g).requires_grad_()  # a parameter-like weight
    ref = F.conv2d(x, w, padding=k // 2)
    torch.testing.assert_close(conv2d(x, w), ref, atol=1e-5, rtol=1e-5)
    taps = w.permute(2, 3, 0, 1).reshape(k * k * c_out, c_in)
    for form in (_shifted_sum_flat, _shifted_sum_inplace):  # the ONNX and the eager form
        torch.testing.assert_close(form(x, taps, k, c_out), ref, atol=1e-5, rtol=1e-5)


def test_conv2d_gradients_equal_f_conv2d():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 4, 7, 8, generator=g, requires_grad=True)
    w = torch.randn(2, 4, 3, 3, generator=g, requires_grad=True)
    (conv2d(x, w) ** 2).sum().backward()
    gx, gw = x.grad.clone(), w.grad.clone()
    x.grad = w.grad = None
    (F.conv2d(x, w, padding=1) ** 2).sum().backward()
    torch.testing.assert_close(gx, x.grad, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(gw, w.grad, atol=1e-4, rtol=1e-4)


def test_pointwise_and_channel_matmul():
    g = torch.Generator().manual_seed(1)
    x = torch.randn(3, 6, 5, 4, generator=g)
    w, b = torch.randn(2, 6, 1, 1, generator=g), torch.randn(2, generator=g)
    torch.testing.assert_close(pointwise(x, w, b), F.conv2d(x, w, b), atol=1e-5, rtol=1e-5)
    m = torch.randn(2, 6, generator=g).requires_grad_()
    with torch.no_grad():
        torch.testing.assert_close(channel_matmul(m, x.flatten(2)), torch.matmul(m, x.flatten(2)))


def test_keep_freed_memory_on_glibc():
    import platform

    if platform.libc_ver()[0] != "glibc":
        pytest.skip("mallopt is glibc's")
    assert keep_freed_memory() is True
