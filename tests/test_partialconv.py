"""PartialConv2d against the formula, hole invariance, empty windows, reduced precision."""

import pytest
import torch
import torch.nn.functional as F

from riskcvar.models.partialconv import (
    PartialConv2d,
    UpConcatPartialConv2d,
    add_pixel_shuffled,
    add_upsampled,
    window_sum,
    zero_holes,
)
from tests.helpers.pconv_reference import reference


def test_hand_computed_values():
    """3x3 ones kernel, bias 0.5, on a 3x3 image 1..9 with the centre row unknown."""
    pc = PartialConv2d(1, 1, 3)
    with torch.no_grad():
        pc.weight.fill_(1.0)
        pc.bias.fill_(0.5)
    x = torch.arange(1.0, 10.0).view(1, 1, 3, 3)
    mask = torch.tensor([[1.0, 1, 1], [0, 0, 0], [1, 1, 1]]).view(1, 1, 3, 3)
    out, new_mask = pc(x, mask)
    # centre: known 1,2,3,7,8,9 (sum 30) of 9 -> 30 * 9/6 + 0.5
    assert out[0, 0, 1, 1].item() == pytest.approx(30 * 9 / 6 + 0.5)
    # corner (0, 0): window holds 1, 2 known (4, 5 unknown, 5 padding) -> 3 * 9/2 + 0.5
    assert out[0, 0, 0, 0].item() == pytest.approx(3 * 9 / 2 + 0.5)
    # (1, 0): 1, 2, 7, 8 known -> 18 * 9/4 + 0.5
    assert out[0, 0, 1, 0].item() == pytest.approx(18 * 9 / 4 + 0.5)
    assert torch.equal(new_mask, torch.ones(1, 1, 3, 3))


@pytest.mark.parametrize(("k", "stride"), [(1, 1), (3, 1), (5, 2), (7, 2), (3, 2)])
def test_equals_formula_random(k, stride):
    g = torch.Generator().manual_seed(k * 10 + stride)
    pc = PartialConv2d(3, 4, k, stride=stride)
    with torch.no_grad():
        pc.weight.normal_(generator=g)
        pc.bias.normal_(generator=g)
    x = torch.randn(2, 3, 11, 13, generator=g)
    mask = (torch.rand(2, 1, 11, 13, generator=g) > 0.6).float()
    out, new_mask = pc(x, mask)
    ref, ref_mask = reference(x, mask.expand_as(x), pc.weight, pc.bias, stride, k // 2)
    assert torch.allclose(out, ref, atol=1e-5)
    assert torch.equal(new_mask, ref_mask)


def test_values_in_holes_do_not_matter():
    g = torch.Generator().manual_seed(1)
    pc = PartialConv2d(2, 3, 5, stride=2)
    x = torch.randn(1, 2, 16, 16, generator=g)
    mask = (torch.rand(1, 1, 16, 16, generator=g) > 0.5).float()
    y = x.clone()
    holes = (mask == 0).expand_as(x)
    y[holes] = torch.randn(int(holes.sum()), generator=g) * 1e6
    y[0, 0][mask[0, 0] == 0] = float("nan")  # even NaN / inf in a hole stays out
    y[0, 1][mask[0, 0] == 0] = float("inf")
    a, ma = pc(x, mask)
    b, mb = pc(y, mask)
    assert torch.equal(a, b) and torch.equal(ma, mb)


def test_empty_windows_give_zero_and_mask_zero():
    pc = PartialConv2d(1, 2, 3)
    with torch.no_grad():
        pc.bias.fill_(3.0)  # the bias must not leak into empty windows
    x = torch.randn(1, 1, 5, 5)
    mask = torch.ones(1, 1, 5, 5)
    mask[0, 0, :3, :3] = 0  # (0,0) and (1,1) see only holes and padding
    out, new_mask = pc(x, mask)
    for r, c in [(0, 0), (0, 1), (1, 0), (1, 1)]:
        assert new_mask[0, 0, r, c] == 0
        assert torch.all(out[0, :, r, c] == 0)
    assert new_mask[0, 0, 2, 2] == 1 and torch.all(out[0, :, 2, 2] != 0)
    empty, m0 = pc(x, torch.zeros(1, 1, 5, 5))
    assert torch.all(empty == 0) and torch.all(m0 == 0)


def test_no_stale_mask_between_calls():
    pc = PartialConv2d(1, 1, 3)
    x = torch.randn(1, 1, 6, 6)
    m1, m2 = torch.ones(1, 1, 6, 6), torch.ones(1, 1, 6, 6)
    m2[..., :3] = 0
    pc(x, m1)
    out2, _ = pc(x, m2)
    ref, _ = reference(x, m2, pc.weight, pc.bias, 1, 1)
    assert torch.allclose(out2, ref, atol=1e-6)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_no_nan_under_autocast(dtype):
    pc = PartialConv2d(4, 8, 7, stride=2)
    x = torch.randn(2, 4, 32, 32)
    mask = torch.zeros(2, 1, 32, 32)
    mask[:, :, 10, 10] = 1  # one known pixel: ratios up to 49, empty windows everywhere else
    with torch.autocast("cpu", dtype=dtype):
        out, new_mask = pc(x, mask)
    assert new_mask.dtype == torch.float32
    assert torch.isfinite(out).all()
    ref, ref_mask = pc(x, mask)
    assert torch.equal(new_mask, ref_mask)
    assert torch.allclose(out.float(), ref, rtol=0.05, atol=0.05 * ref.abs().max().item())


@pytest.mark.parametrize("k", [1, 3, 5, 7])
@pytest.mark.parametrize("c_out", [4, 9])  # phase convolution + shuffle | transposed convolution
def test_up_concat_equals_partial_conv_of_concatenation(k, c_out):
    """The fused layer equals Liu et al.'s formula on cat(up2(deep), skip) with the
    concatenation's multi-channel mask."""
    g = torch.Generator().manual_seed(k)
    layer = UpConcatPartialConv2d(3, 2, c_out, k)
    with torch.no_grad():
        layer.weight.normal_(generator=g)
        layer.bias.normal_(generator=g)
    m_deep = (torch.rand(2, 1, 5, 6, generator=g) > 0.3).float()
    m_skip = (torch.rand(2, 1, 10, 12, generator=g) > 0.5).float()
    deep = torch.randn(2, 3, 5, 6, generator=g) * m_deep
    skip = torch.randn(2, 2, 10, 12, generator=g) * m_skip
    out, new_mask = layer(deep, m_deep, skip, m_skip)
    up = F.interpolate(deep, scale_factor=2.0, mode="nearest")
    m_up = F.interpolate(m_deep, scale_factor=2.0, mode="nearest")
    x = torch.cat([up, skip], 1)
    full_mask = torch.cat([m_up.expand(-1, 3, -1, -1), m_skip.expand(-1, 2, -1, -1)], 1)
    ref, ref_mask = reference(x, full_mask, layer.weight, layer.bias, 1, k // 2)
    assert torch.allclose(out, ref, atol=1e-4)
    assert torch.equal(new_mask, ref_mask)


def test_bad_input_is_an_error():
    with pytest.raises(ValueError, match="odd kernel"):
        PartialConv2d(1, 1, 4)
    pc = PartialConv2d(2, 1, 3)
    with pytest.raises(ValueError, match="mask"):
        pc(torch.zeros(1, 2, 4, 4), torch.ones(1, 2, 4, 4))
    with pytest.raises(ValueError, match="differ"):
        pc(torch.zeros(1, 2, 4, 4), torch.ones(1, 1, 5, 4))


@pytest.mark.parametrize(("k", "stride"), [(1, 1), (1, 2), (3, 1), (3, 2), (5, 2), (7, 2)])
@pytest.mark.parametrize(("h", "w"), [(11, 13), (16, 16)])
def test_window_sum_equals_a_box_convolution(k, stride, h, w):
    g = torch.Generator().manual_seed(k + stride)
    mask = (torch.rand(2, 1, h, w, generator=g) > 0.4).float() * 3.0  # integer counts
    ref = F.conv2d(mask, torch.ones(1, 1, k, k), stride=stride, padding=k // 2)  # exact sums
    assert torch.equal(window_sum(mask, k, stride), ref)


def test_zero_holes_removes_nan_and_inf_in_holes_only():
    x = torch.tensor([[1.5, float("nan"), float("inf"), -2.0], [float("-inf"), 3.0, 4.0, 5.0]])
    known = torch.tensor([[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 1.0, 0.0]])
    expect = torch.tensor([[1.5, 0.0, 0.0, -2.0], [0.0, 3.0, 4.0, 0.0]])
    out = zero_holes(x.view(1, 1, 2, 4), known.view(1, 1, 2, 4)).flatten(0, 2)
    assert torch.equal(out, expect)
    y = x.clone().view(1, 1, 2, 4)
    assert zero_holes(y, known.view(1, 1, 2, 4), inplace=True) is y


def test_affine_folds_into_the_partial_convolution():
    """``affine=(scale, shift)`` is ``scale * pconv(x) + shift`` on known pixels, 0 elsewhere."""
    g = torch.Generator().manual_seed(5)
    pc = PartialConv2d(3, 4, 3, stride=2)
    with torch.no_grad():
        pc.bias.normal_(generator=g)
    x = torch.randn(1, 3, 12, 12, generator=g)
    mask = torch.zeros(1, 1, 12, 12)
    mask[..., :6, :7] = 1.0
    scale, shift = torch.rand(4, generator=g) + 0.5, torch.randn(4, generator=g)
    plain, m = pc(x, mask)
    folded, m2 = pc(x, mask, affine=(scale, shift))
    expect = (plain * scale.view(1, -1, 1, 1) + shift.view(1, -1, 1, 1)) * m
    assert torch.equal(m, m2)
    assert torch.allclose(folded, expect, atol=1e-5)
    assert torch.all(folded[..., 5:, 5:] == 0)


def test_upsampling_additions():
    g = torch.Generator().manual_seed(2)
    x = torch.randn(2, 3, 8, 10, generator=g)
    phases = torch.randn(2, 12, 4, 5, generator=g)
    low = torch.randn(2, 3, 4, 5, generator=g)
    assert torch.equal(add_pixel_shuffled(x, phases), x + F.pixel_shuffle(phases, 2))
    up = F.interpolate(low, scale_factor=2.0, mode="nearest")
    assert torch.equal(add_upsampled(x, low), x + up)
