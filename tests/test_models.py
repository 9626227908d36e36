"""Costmap networks: shapes, hole invariance, gradients, heads, precision, configs, weights."""

import math

import pytest
import torch
from hydra import compose, initialize_config_dir

from riskcvar.channels import FEATURE_CHANNELS, N_FEATURES
from riskcvar.conf_schemas import compose_yaml
from riskcvar.config import CONF_DIR, to_dataclass
from riskcvar.losses import CVaRLoss, GaussianNLLLoss, L1Loss
from riskcvar.models import (
    FeatureNorm,
    InputNormConfig,
    LinkNetConfig,
    LinkNetVoxel,
    ModelConfig,
    PConvUNetConfig,
    VoxelNorm,
    build_model,
    n_parameters,
)
from riskcvar.models.layers import PointwiseConv2d
from riskcvar.models.linknet import vgg19_features
from riskcvar.risk import gaussian_cvar, gaussian_var
from tests.helpers.pconv_reference import reference
from tests.helpers.tiny_models import TINY_LINKNET, TINY_UNET, VOXELS, inputs, tiny

CONF = CONF_DIR
LOSSES = {"cvar": CVaRLoss(), "point": L1Loss(), "gaussian": GaussianNLLLoss()}


@pytest.mark.parametrize(("h", "w"), [(160, 160), (37, 37), (37, 50), (400, 400)])
def test_unet_any_size_round_trips(h, w):
    model = tiny().eval()
    with torch.no_grad():
        out = model(*inputs(1, h, w))
    assert set(out) == {"var", "cvar_excess"}
    assert all(v.shape == (1, 1, h, w) for v in out.values())
    assert (out["cvar_excess"] >= 0).all()


@pytest.mark.parametrize(("h", "hv"), [(160, 80), (400, 80), (100, 40), (38, 19)])
def test_linknet_output_on_costmap_grid(h, hv):
    """0.25 m (factor 2), 0.1 m (factor 5), 0.2 m (2.5) and an odd voxel grid."""
    model = tiny("linknet_voxel").eval()
    with torch.no_grad():
        out = model(*inputs(1, h, h, hv, hv))
    assert all(v.shape == (1, 1, h, h) for v in out.values())


def reference_unet(net, features, mask, alpha):
    """The U-Net written the plain way: upsample, concatenate, and Liu et al.'s formula with
    the concatenation's full multi-channel mask; no zeroing of holes anywhere."""
    h_in, w_in = features.shape[-2:]
    mult = 2**net.cfg.depth
    pad = (0, (-w_in) % mult, 0, (-h_in) % mult)
    x = torch.nn.functional.pad(torch.cat([net.norm(features), alpha], 1), pad)
    m = torch.nn.functional.pad(mask, pad).expand_as(x)

    def block(b, x, m):
        pc = b.pconv
        y, new = reference(x, m, pc.weight, pc.bias, pc.stride, pc.kernel_size // 2)
        y = b.bn(y) if b.bn is not None else y
        y = b.act(y) if b.act is not None else y
        return y, new.expand(-1, y.shape[1], -1, -1)

    skips = [(x, m)]
    for b in net.encoder:
        x, m = block(b, x, m)
        skips.append((x, m))
    skips.pop()
    up = torch.nn.functional.interpolate
    for b in net.decoder:
        s, ms = skips.pop()
        x = torch.cat([up(x, scale_factor=2.0), s], 1)
        m = torch.cat([up(m, scale_factor=2.0), ms], 1)
        x, m = block(b, x, m)
    return x[..., :h_in, :w_in]


@pytest.mark.parametrize("train", [False, True])
@pytest.mark.parametrize("sizes", [{}, {"final_kernel": 1}, {"decoder_kernels": [1, 3]}])
def test_unet_equals_the_plain_formulation(train, sizes):
    """Fused upsample-concat layers, fractional masks, zeroed holes and (eval) batch norm
    folded into the convolutions change nothing."""
    net = tiny(**sizes).backbone.train(train)
    g = torch.Generator().manual_seed(3)
    for mod in net.modules():  # non-trivial batch norms: their shift must not leak into holes
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.normal_(generator=g)
            mod.running_var.uniform_(0.5, 2.0, generator=g)
            mod.bias.data.normal_(generator=g)
    f, m, a, _ = inputs(2, 37, 45)
    m[:, :, 5:25, 5:30] = 0
    with torch.no_grad():
        out = net(f, m, a)  # in train mode: batch statistics (the reference sees the same)
        assert torch.allclose(out, reference_unet(net, f, m, a), atol=1e-4)


@pytest.mark.parametrize("train", [False, True])
def test_unet_ignores_values_in_holes(train):
    model = tiny().train(train)
    f, m, a, _ = inputs(2, 40, 40)
    g = f.clone()
    g[(m == 0).expand_as(f)] = 1e4
    g[:, 0][m[:, 0] == 0] = float("nan")  # NaN in a hole stays out too
    a2 = torch.where(m > 0, a, torch.full_like(a, 0.9))  # alpha shares the known mask
    with torch.no_grad():
        o1, o2 = model(f, m, a), model(g, m, a2)
    for k in o1:
        assert torch.equal(o1[k], o2[k])


def test_per_pixel_alpha_reaches_the_output():
    """Swapping alpha between two cells of one voxel keeps every voxel average; the outputs at
    those cells still change (alpha enters at full resolution)."""
    for backbone in ("pconv_unet", "linknet_voxel"):
        model = tiny(backbone).eval()
        f, m, a, v = inputs(1, 32, 32, 16, 16)
        m.fill_(1.0)
        a.fill_(0.5)
        a[0, 0, 10, 10], a[0, 0, 10, 11] = 0.1, 0.9
        b = a.clone()
        b[0, 0, 10, 10], b[0, 0, 10, 11] = 0.9, 0.1
        with torch.no_grad():
            va, vb = model(f, m, a, v)["var"], model(f, m, b, v)["var"]
        assert (va[0, 0, 10, 10:12] - vb[0, 0, 10, 10:12]).abs().min() > 0, backbone


@pytest.mark.parametrize("backbone", ["pconv_unet", "linknet_voxel"])
@pytest.mark.parametrize("head", ["cvar", "point", "gaussian"])
def test_every_parameter_gets_a_gradient(backbone, head):
    """The training step the framework will run: loss with the shifted-alpha forward."""
    model = tiny(backbone, head).train()
    f, m, a, v = inputs(2, 32, 32, 16, 16)
    r = torch.rand(2, 1, 32, 32)
    out = model(f, m, a, v)
    terms = LOSSES[head](out, r, a, m, shifted=lambda d: model(f, m, (a + d).clamp(max=1.0), v))
    terms["loss"].backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
@pytest.mark.parametrize("backbone", ["pconv_unet", "linknet_voxel"])
def test_no_nan_under_autocast(dtype, backbone):
    model = tiny(backbone).train()
    f, m, a, v = inputs(2, 32, 32, 16, 16)
    m[:, :, :, :20] = 0  # large holes: many empty windows
    with torch.autocast("cpu", dtype=dtype):
        out = model(f, m, a, v)
        loss = CVaRLoss()(out, torch.rand(2, 1, 32, 32), a, m)["loss"]
    assert out["var"].dtype == torch.float32  # heads and losses run in fp32
    loss.backward()
    assert all(torch.isfinite(o).all() for o in out.values())
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_heads_var_cvar():
    f, m, a, _ = inputs(1, 16, 16)
    with torch.no_grad():
        cv = tiny(head="cvar").eval()
        out = cv(f, m, a)
        var, cvar = cv.var_cvar(f, m, a)
        assert torch.equal(var, out["var"]) and torch.equal(cvar, out["var"] + out["cvar_excess"])
        assert (cvar >= var).all()

        pt = tiny(head="point").eval()
        var, cvar = pt.var_cvar(f, m, a)
        assert torch.equal(var, pt(f, m, a)["pred"]) and torch.equal(var, cvar)

        ga = tiny(head="gaussian").eval()
        out = ga(f, m, a)
        var, cvar = ga.var_cvar(f, m, a)
        sigma = torch.exp(0.5 * out["log_var"].clamp(-12.0, 4.0))
        assert torch.allclose(var, gaussian_var(out["mu"], sigma, a))
        assert torch.allclose(cvar, gaussian_cvar(out["mu"], sigma, a))
        # at alpha = 0.9 the CVaR multiplier is 1.7550 (DESIGN.md)
        a9 = torch.full_like(a, 0.9)
        _, c9 = ga.head.var_cvar(out, a9)
        assert torch.allclose(c9, out["mu"] + 1.7550 * sigma, atol=1e-3 * sigma.max().item())


def test_support_projects_var_and_cvar_onto_the_cost_range():
    f, m, a, _ = inputs(1, 16, 16)
    with torch.no_grad():
        raw_var, raw_cvar = tiny(head="cvar").var_cvar(f, m, a)
        var, cvar = tiny(head="cvar", support=[0.0, 1.0]).var_cvar(f, m, a)
    assert raw_var.min() < 0 or raw_cvar.max() > 1  # the tiny random model leaves the range
    torch.testing.assert_close(var, raw_var.clamp(0, 1))
    torch.testing.assert_close(cvar, raw_cvar.clamp(0, 1))
    assert (cvar >= var).all()
    with pytest.raises(ValueError, match="support"):
        tiny(support=[1.0, 0.0])


def test_feature_and_voxel_norm_known_values():
    x = torch.zeros(1, N_FEATURES, 1, 1)
    x[0, FEATURE_CHANNELS.index("elevation")] = -1.5
    x[0, FEATURE_CHANNELS.index("n_points")] = math.e - 1
    x[0, FEATURE_CHANNELS.index("hbin_2")] = -3.0  # a negative count is clamped to 0
    x[0, FEATURE_CHANNELS.index("distance")] = 10.0
    x[0, FEATURE_CHANNELS.index("known")] = 1.0
    y = FeatureNorm(InputNormConfig(elevation_scale=0.5, distance_scale=20.0))(x).flatten()
    expect = {"elevation": -3.0, "n_points": 1.0, "hbin_2": 0.0, "distance": 0.5, "known": 1.0}
    for name, value in expect.items():
        assert y[FEATURE_CHANNELS.index(name)].item() == pytest.approx(value)
    v = torch.full((1, VOXELS.n_channels, 1, 1), 255.0)
    z = VoxelNorm(VOXELS, InputNormConfig(intensity_scale=255.0))(v).flatten()
    assert torch.allclose(z[: VOXELS.n_layers], torch.ones(VOXELS.n_layers))
    assert torch.allclose(z[VOXELS.n_layers :], torch.full((VOXELS.n_layers,), math.log(256.0)))


def test_decoder_kernels_per_level():
    cfg = PConvUNetConfig(depth=4, widths=[4], kernels=[3], final_kernel=1, decoder_kernels=[1, 3])
    assert cfg.decoder_level_kernels() == [1, 1, 3, 3]
    net = tiny(depth=4, widths=[4], kernels=[3], final_kernel=1, decoder_kernels=[1, 3]).backbone
    assert [b.pconv.kernel_size for b in net.decoder] == [3, 3, 1, 1]  # deepest first
    assert PConvUNetConfig(
        depth=3, decoder_kernel=5, widths=[4], kernels=[3]
    ).decoder_level_kernels() == [3, 5, 5]
    with pytest.raises(ValueError, match="decoder_kernels"):
        PConvUNetConfig(depth=2, widths=[4], kernels=[3], decoder_kernels=[1, 3])


@pytest.mark.parametrize(("h", "w"), [(32, 32), (37, 50)])
def test_half_resolution_output(h, w):
    """output_stride 2: the last layer works at half resolution; the output, upsampled to the
    grid, is constant on 2x2 cells, still blind to the holes' values, and trains."""
    model = tiny(final_kernel=1, output_stride=2).train()
    assert len(model.backbone.decoder) == TINY_UNET.depth - 1
    f, m, a, _ = inputs(2, h, w)
    out = model(f, m, a)
    assert all(v.shape == (2, 1, h, w) for v in out.values())
    var = out["var"][..., : h // 2 * 2, : w // 2 * 2]
    assert torch.equal(var, var[..., ::2, ::2].repeat_interleave(2, -2).repeat_interleave(2, -1))
    g = f.clone()
    g[(m == 0).expand_as(f)] = float("nan")
    with torch.no_grad():
        model.eval()
        assert torch.equal(model(f, m, a)["var"], model(g, m, a)["var"])
    model.train()
    CVaRLoss()(model(f, m, a), torch.rand(2, 1, h, w), a, m)["loss"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())
    with pytest.raises(ValueError, match="output_stride"):
        PConvUNetConfig(depth=1, widths=[4], kernels=[3], output_stride=2)


def test_configs_build_with_the_documented_sizes():
    sizes = {}
    with initialize_config_dir(config_dir=str(CONF / "model"), version_base="1.3"):
        for name in ("pconv_unet", "pconv_unet_paper", "linknet_voxel", "linknet_voxel_paper"):
            cfg = to_dataclass(ModelConfig, compose(config_name=name))
            with torch.device("meta"):  # no memory, no init cost for the paper-sized ones
                sizes[name] = n_parameters(build_model(cfg))
    assert sizes["pconv_unet"] < 1e6 < 3e7 < sizes["pconv_unet_paper"] < 4e7
    assert sizes["linknet_voxel"] < 2e6 < 1.5e7 < sizes["linknet_voxel_paper"]


FAST_UNETS = {"ablation/pconv_unet_fast": 63_232, "pconv_unet_lite": 20_928,
              "ablation/pconv_unet_min": 10_688, "ablation/pconv_unet_lite5": 48_768,
              "ablation/pconv_unet_half": 20_722}  # fmt: skip


@pytest.mark.parametrize(("name", "n_params"), FAST_UNETS.items())
def test_fast_unet_candidates_build(name, n_params):
    """The speed candidates compose with their defaults, build, and run on an odd grid."""
    cfg = to_dataclass(ModelConfig, compose_yaml(CONF / "model" / f"{name}.yaml"))
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    assert n_parameters(model) == n_params
    with torch.no_grad():
        var, cvar = model.var_cvar(*inputs(1, 37, 45)[:3])
    assert var.shape == (1, 1, 37, 45) and (cvar >= var).all()


def test_vgg19_layout_matches_torchvision_keys():
    with torch.device("meta"):
        plain = vgg19_features(3).state_dict()
        bn = vgg19_features(3, batch_norm=True).state_dict()
    convs = [0, 2, 5, 7, 10, 12, 14, 16, 19, 21, 23, 25, 28, 30, 32, 34]
    assert set(plain) == {f"{i}.{p}" for i in convs for p in ("weight", "bias")}
    assert plain["0.weight"].shape == (64, 3, 3, 3) and plain["34.weight"].shape == (512, 512, 3, 3)
    assert "1.running_mean" in bn and bn["49.weight"].shape == (512, 512, 3, 3)


def test_load_vgg19_weights(tmp_path):
    width = TINY_LINKNET.width_mult
    torch.manual_seed(1)
    rgb = vgg19_features(3, width, batch_norm=True)
    state = {f"features.{k}": v for k, v in rgb.state_dict().items()}
    state["classifier.0.weight"] = torch.zeros(2, 2)  # other keys are ignored
    path = tmp_path / "vgg19_bn.pth"
    torch.save(state, path)
    cfg = ModelConfig(
        backbone="linknet_voxel", linknet_voxel=LinkNetConfig(width, pretrained=str(path))
    )
    model = build_model(cfg, voxels=VOXELS)
    feats = model.backbone.features
    assert torch.equal(feats[3].weight, rgb[3].weight)
    c_in = VOXELS.n_channels + 1
    w0 = rgb[0].weight.mean(1, keepdim=True).expand(-1, c_in, -1, -1) * 3 / c_in
    assert torch.allclose(feats[0].weight, w0)

    no_bn = LinkNetVoxel(2, LinkNetConfig(width, batch_norm=False), voxels=VOXELS)
    with pytest.raises(ValueError, match="vgg19_bn"):
        no_bn.load_vgg19(path)
    wider = LinkNetVoxel(2, LinkNetConfig(2 * width), voxels=VOXELS)
    with pytest.raises(ValueError, match="width_mult"):
        wider.load_vgg19(path)
    with pytest.raises(FileNotFoundError, match=r"missing\.pth"):
        wider.load_vgg19(tmp_path / "missing.pth")


def test_bad_config_and_input_are_errors():
    with pytest.raises(ValueError, match="backbone"):
        build_model(ModelConfig(backbone="resnet"))
    with pytest.raises(ValueError, match="head"):
        build_model(ModelConfig(head="quantile"))
    with pytest.raises(ValueError, match="widths"):
        PConvUNetConfig(depth=2, widths=[4, 8, 16])
    model = tiny()
    f, m, a, _ = inputs(1, 16, 16)
    with pytest.raises(ValueError, match="features"):
        model(f[:, :9], m, a)
    with pytest.raises(ValueError, match="alpha"):
        model(f, m, a[..., :8])
    with pytest.raises(ValueError, match="voxel"):
        tiny("linknet_voxel")(f, m, a)


def test_xavier_initialisation():
    net = tiny().backbone
    w = net.encoder[1].pconv.weight  # (8, 4, 3, 3)
    fan_in, fan_out = w.shape[1] * 9, w.shape[0] * 9
    bound = math.sqrt(6.0 / (fan_in + fan_out))
    assert w.abs().max() <= bound and w.abs().max() > 0.8 * bound
    assert net.encoder[1].pconv.bias.abs().sum() == 0


def test_pointwise_conv_equals_conv2d():
    layer = PointwiseConv2d(5, 3)
    x = torch.randn(2, 5, 7, 9)
    ref = torch.nn.functional.conv2d(x, layer.weight, layer.bias)
    assert torch.allclose(layer(x), ref, atol=1e-5)
