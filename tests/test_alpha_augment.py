"""Alpha images and joint augmentation."""

import pytest
import torch

from riskcvar.alpha import constant_alpha, radial_alpha, random_alpha
from riskcvar.data.augment import AugmentConfig, affine_matrix, random_affine, warp


def test_random_alpha_is_uniform_and_smooth():
    g = torch.Generator().manual_seed(0)
    a = random_alpha(3, 40, 48, generator=g)
    assert a.shape == (3, 1, 40, 48)
    n = 40 * 48
    expected = (torch.arange(n, dtype=torch.float32) + 0.5) / n
    for img in a:
        torch.testing.assert_close(torch.sort(img.flatten()).values, expected)
    # smooth: neighbours differ far less than for i.i.d. uniform noise (mean |diff| = 1/3)
    assert (a[..., 1:] - a[..., :-1]).abs().mean() < 0.1
    with pytest.raises(ValueError):
        random_alpha(1, 8, 8, scale_px=(0.5, 2.0))


def test_constant_and_radial_alpha():
    assert constant_alpha(2, 4, 5, 0.3).unique().tolist() == pytest.approx([0.3])
    with pytest.raises(ValueError, match="alpha"):
        constant_alpha(1, 4, 4, 1.5)
    r = radial_alpha(1, 64, 64)[0, 0]
    assert r[31:33, 31:33].min() > 0.95  # 1 at the robot
    assert r[32, 0] < 0.05 and r[0, 32] < 0.05 and r[0, 0] == 0  # 0 at the edge
    assert (r[32, 32:].diff() <= 0).all()  # falls with distance


def _params(b, **kw):
    base = dict(rotation_deg=0.0, shear_deg=0.0, scale=1.0, flip=False, tx=0.0, ty=0.0)
    base.update(kw)
    return {k: torch.full((b,), v)
            for k, v in base.items()}  # fmt: skip


def test_identity_and_exact_quarter_turn():
    x = torch.rand(2, 3, 8, 8)
    out = warp(affine_matrix(**_params(2)), {"x": x})["x"]
    torch.testing.assert_close(out, x)
    rot = warp(affine_matrix(**_params(2, rotation_deg=90.0)), {"x": x})["x"]
    matches = [torch.equal(rot, torch.rot90(x, k, dims=(2, 3))) for k in (1, -1)]
    assert any(matches)


def test_mask_stays_honest_under_translation():
    b = 1
    feats, mask = torch.ones(b, 2, 10, 10), torch.ones(b, 1, 10, 10)
    out = warp(affine_matrix(**_params(b, tx=0.4)), {"f": feats, "m": mask})
    # a shift of 0.4 in normalised units (2 cells of 10) brings unknown cells in from outside
    assert out["m"][0, 0, :, -2:].sum() == 0 and out["f"][0, :, :, -2:].sum() == 0
    assert out["m"][0, 0, :, :-2].min() == 1


def test_voxel_grid_moves_with_the_costmap():
    # a block at the same metric place in a 16 x 16 map and its 8 x 8 voxel grid
    cost, vox = torch.zeros(1, 1, 16, 16), torch.zeros(1, 1, 8, 8)
    cost[..., 2:6, 10:14] = 1.0
    vox[..., 1:3, 5:7] = 1.0
    theta = random_affine(
        AugmentConfig(translate=0.0, shear_deg=0.0, scale_min=1.0, scale_max=1.0),
        1,
        torch.Generator().manual_seed(3),
    )
    out = warp(theta, {"c": cost, "v": vox})
    up = torch.nn.functional.interpolate(out["v"], scale_factor=2, mode="nearest")
    overlap = (up * out["c"]).sum() / out["c"].sum()
    assert overlap > 0.6


def test_warp_rejects_bad_shapes():
    with pytest.raises(ValueError, match="expected"):
        warp(affine_matrix(**_params(2)), {"x": torch.zeros(3, 1, 4, 4)})


def test_validation_alphas_are_evaluation_alphas():
    from riskcvar.alpha import EVAL_ALPHAS, validation_alphas

    assert validation_alphas(EVAL_ALPHAS) == (0.1, 0.5, 0.9)
    # other evaluation alphas: validation follows them (its risk reference is theirs)
    assert validation_alphas((0.25, 0.75)) == (0.25, 0.75)
    assert set(validation_alphas((0.05, 0.45, 0.55, 0.95))) <= {0.05, 0.45, 0.55, 0.95}
