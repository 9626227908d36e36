"""ONNX (onnxruntime) and TorchScript give the eager model's VaR / CVaR."""

import numpy as np
import pytest
import torch

from riskcvar.models.onnx import (
    example_inputs,
    export_onnx,
    export_torchscript,
    finite_holes,
    onnx_parity,
    onnx_session,
    run_onnx,
)
from tests.helpers.tiny_models import tiny

CASES = [("pconv_unet", (37, 48), None), ("linknet_voxel", (40, 40), (8, 8))]


@pytest.mark.parametrize(("backbone", "shape", "voxel_shape"), CASES)
def test_onnx_parity(tmp_path, backbone, shape, voxel_shape):
    model = tiny(backbone).train()  # export switches to eval and back
    inputs = example_inputs(model, shape, voxel_shape, batch=2)
    path = export_onnx(model, tmp_path / "model.onnx", inputs)
    assert model.training
    assert onnx_parity(model, path, inputs) < 1e-4
    # the batch axis is dynamic
    other = example_inputs(model, shape, voxel_shape, batch=3, seed=1)
    assert onnx_parity(model, path, other) < 1e-4
    var, cvar = run_onnx(onnx_session(path), other)
    assert var.shape == (3, 1, *shape) and (cvar >= var - 1e-6).all()


@pytest.mark.parametrize(
    "sizes",
    [{"final_kernel": 1, "decoder_kernels": [1, 3]}, {"final_kernel": 1, "output_stride": 2}],
)
def test_onnx_parity_fast_unet_layers(tmp_path, sizes):
    """1x1 decoders and the 1x1 last layer take other arithmetic in ONNX than in eager."""
    model = tiny(**sizes).eval()
    inputs = example_inputs(model, (37, 48), batch=2)
    path = export_onnx(model, tmp_path / "model.onnx", inputs)
    assert onnx_parity(model, path, inputs) < 1e-4


def test_onnx_parity_handcrafted_inputs(tmp_path):
    """A model that reads the handcrafted mu and sigma takes 12 feature channels."""
    model = tiny(handcrafted_inputs=True).eval()
    inputs = example_inputs(model, (37, 48), batch=2)
    assert inputs[0].shape[1] == 12
    path = export_onnx(model, tmp_path / "model.onnx", inputs)
    assert onnx_parity(model, path, inputs) < 1e-4
    with pytest.raises(ValueError, match=r"expected \(B, 12, H, W\)"):
        model(inputs[0][:, :10], *inputs[1:])


def test_onnx_parity_handcrafted_components(tmp_path):
    """... and with the five handcrafted component costs, 17."""
    model = tiny(handcrafted_inputs=True, handcrafted_components=True).eval()
    inputs = example_inputs(model, (37, 48), batch=2)
    assert inputs[0].shape[1] == 17
    path = export_onnx(model, tmp_path / "model.onnx", inputs)
    assert onnx_parity(model, path, inputs) < 1e-4
    with pytest.raises(ValueError, match="handcrafted_components needs handcrafted_inputs"):
        tiny(handcrafted_components=True)


def test_onnx_parity_with_the_atom_snap(tmp_path):
    model = tiny(support=(0.0, 1.0), atom_snap=0.06)
    inputs = example_inputs(model, (37, 48), batch=2)
    path = export_onnx(model, tmp_path / "snap.onnx", inputs)
    assert onnx_parity(model, path, inputs) < 1e-4
    var, cvar = run_onnx(onnx_session(path), [x.numpy() for x in inputs])
    free = var[inputs[1].numpy() > 0.5]
    assert not ((free > 0) & (free <= 0.06)).any() and not ((free < 1) & (free >= 0.94)).any()
    assert (cvar >= var).all()


def test_gaussian_head_exports_its_maps(tmp_path):
    model = tiny(head="gaussian")
    inputs = example_inputs(model, (32, 32))
    with pytest.raises(ValueError, match="inverse normal CDF"):
        export_onnx(model, tmp_path / "g.onnx", inputs)
    path = export_onnx(model, tmp_path / "g.onnx", inputs, outputs="maps")
    assert [o.name for o in onnx_session(path).get_outputs()] == ["mu", "log_var"]
    assert onnx_parity(model, path, inputs, outputs="maps") < 1e-4


@pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated")
@pytest.mark.parametrize("head", ["cvar", "gaussian"])
def test_torchscript_parity(tmp_path, head):
    model = tiny(head=head).eval()
    inputs = example_inputs(model, (32, 40))
    traced = torch.jit.load(str(export_torchscript(model, tmp_path / "m.pt", inputs)))
    with torch.no_grad():
        for a, b in zip(traced(*inputs), model.var_cvar(*inputs), strict=True):
            assert torch.allclose(a, b, atol=1e-5)


def test_onnx_reads_nan_and_holes_as_eager_does(tmp_path):
    """The exported graph has no NaN scrub (it cost 2 ms); run_onnx supplies it: NaN and
    infinities in holes, and NaN in known cells, give the eager outputs."""
    model = tiny().eval()
    f, m, a = example_inputs(model, (32, 32))
    g = f.clone()
    hole = (m == 0).expand_as(f)
    g[hole] = torch.where(torch.rand_like(g[hole]) < 0.5, float("nan"), float("inf"))
    r, c = (m[0, 0] == 1).nonzero()[0].tolist()
    g[0, 2, r, c] = float("nan")  # a known cell
    path = export_onnx(model, tmp_path / "m.onnx", (f, m, a))
    session = onnx_session(path)
    with torch.no_grad():
        want = model.var_cvar(g, m, a)
    got = run_onnx(session, (g, m, a))
    assert all(np.isfinite(x).all() for x in got)
    for w, o in zip(want, got, strict=True):
        np.testing.assert_allclose(o, w.numpy(), atol=1e-4)
    clean = f.numpy()
    assert finite_holes(clean, m.numpy()) is clean  # all finite: no copy
